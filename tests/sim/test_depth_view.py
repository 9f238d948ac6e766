"""The expert on the depth frame (policy.experts.visible, ``view="depth"``): its obstacles are
the rendered depth image's points, remembered for ``view_memory_s``, and the depth-only frames
it is given are the full sensor head's depth."""
from __future__ import annotations

import math

import numpy as np
import pytest

from perception.sensor_head import SensorHead, SensorHeadConfig
from policy.experts import make_policy
from policy.experts.visible import DepthView
from policy.frames import SensorFrames
from policy.interface import Observation, Outcome
from policy.runner import FlightConfig, fly
from sitl.msgs import VehicleState
from sitl.world import Scene, StaticSpheres

POS = (10.0, 0.0, -3.0)
LEVEL = (1.0, 0.0, 0.0, 0.0)
YAW_90 = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))  # nose to +y (east)
AHEAD, BESIDE, R = [18.0, 0.0, -3.0], [10.0, 1.6, -3.0], 0.8


def _state(t_s: float, q=LEVEL, pos=POS) -> VehicleState:
    return VehicleState(int(round(t_s * 1e6)), tuple(pos), (5.0, 0.0, 0.0), q, (0.0, 0.0, 0.0))


def _obs(scene: Scene, t_s: float, q=LEVEL) -> Observation:
    st = _state(t_s, q)
    frame = SensorHead(SensorHeadConfig()).reset(scene, st)  # that instant's depth
    return Observation(t_s, t_s, st, 5.0, 60.0, 3.0, frame)


def test_that_the_depth_views_cubes_hold_the_seen_side_of_the_sphere_and_become_its_obstacles():
    scene = Scene(kind="static", static=StaticSpheres(np.array([AHEAD]), np.array([R])))
    pol = make_policy("sps", preset="student_xy", view="depth")
    assert isinstance(pol, DepthView) and pol.name == "sps_depth" and pol.frames_depth_only
    pol.reset(scene, 5.0)
    obs = _obs(scene, 5.0)
    centres = pol.cubes(obs.t_s, obs.frame.depth_m, POS, LEVEL)
    half_diag = pol.cell_m * math.sqrt(3.0) / 2.0
    dist = np.linalg.norm(centres - AHEAD, axis=1)
    assert len(centres) > 50  # a sphere 8 m ahead fills a few hundred 0.1 m cubes
    assert np.all(np.abs(dist - R) <= half_diag + 1e-6)  # each cube holds a point of the surface
    # only the side facing the camera is seen: no cube on the far half of the sphere
    assert np.all(centres[:, 0] < AHEAD[0] + half_diag)
    pol.act(obs)
    m = pol.inner.model
    assert len(m.sr) == len(centres) and np.allclose(m.sr, half_diag) and len(m.cr) == len(m.dr) == 0
    assert np.all(np.diff(m.sx) >= 0)  # x-sorted for the kernels' binary search


def test_that_the_depth_view_remembers_what_it_saw_for_view_memory_s_and_dodges_by_it():
    # As the camera view's memory test (tests/unit/test_experts_visible.py), from rendered depth:
    # the sphere beside is seen with the nose on it at t = 5 s, then out of view with the nose ahead.
    scene = Scene(kind="static", static=StaticSpheres(np.array([AHEAD, BESIDE]), np.array([R, R])))
    mem = make_policy("sps", preset="student_xy", view="depth", view_memory_s=1.0)
    mem.reset(scene, 5.0)

    def near_beside() -> int:
        c = mem.inner.model.sc
        return int(np.count_nonzero(np.linalg.norm(c - BESIDE, axis=1) < R + 0.1))

    mem.act(_obs(scene, 5.0, YAW_90))
    assert near_beside() > 50
    assert mem.act(_obs(scene, 5.9)).vel_ned_m_s[1] < -0.5 and near_beside() > 50  # remembered: dodges left
    assert mem.act(_obs(scene, 6.1)).vel_ned_m_s[1] > 0.5 and near_beside() == 0  # forgotten: dodges right
    none = make_policy("sps", preset="student_xy", view="depth")
    none.reset(scene, 5.0)
    none.act(_obs(scene, 5.0, YAW_90))
    assert none.act(_obs(scene, 5.1)).vel_ned_m_s[1] > 0.5  # no memory: right, into the sphere it saw
    with pytest.raises(ValueError, match="needs perception frames"):
        mem.act(Observation(6.2, 6.2, _state(6.2), 5.0, 60.0, 3.0, None))
    with pytest.raises(ValueError, match="unknown view 'lidar'; known: camera, depth"):
        make_policy("sps", view="lidar")


def test_that_the_depth_view_dodges_a_sphere_on_the_line_in_flight():
    scene = Scene(kind="static", static=StaticSpheres(np.array([[30.0, 0.0, -3.0]]), np.array([1.0])))
    pol = make_policy("sps", preset="student_xy", view="depth", view_memory_s=1.0)
    res = fly(pol, scene, FlightConfig(speed_m_s=5.0), frame_source=SensorFrames(scene, SensorHeadConfig(), depth_only=True))
    assert res.outcome is Outcome.SUCCESS, (res.outcome, res.final_x_m)
    near = res.record[(res.record.x_m > 29.0) & (res.record.x_m < 31.0)]
    assert len(near) and np.all(np.abs(near.y_m) > 1.0 + 0.15)  # beside the sphere, not through it


class _Sim:
    def __init__(self) -> None:
        self.state = _state(0.0, pos=(0.0, 0.0, -3.0))

    def vehicle_state(self) -> VehicleState:
        return self.state


def test_that_depth_only_frames_carry_the_full_sensor_heads_depth_from_one_render_per_window():
    scene = Scene(kind="static", static=StaticSpheres(np.array([[12.0, 0.5, -3.0], [9.0, -2.0, -2.5]]),
                                                      np.array([1.0, 0.7])))
    sim = _Sim()
    full, depth = SensorFrames(scene, SensorHeadConfig()), SensorFrames(scene, SensorHeadConfig(), depth_only=True)
    for k in range(8):  # 5 m/s along x with a yaw swing, 30 Hz
        t = k / 30.0
        yaw = 0.2 * math.sin(3.0 * t)
        sim.state = VehicleState(int(round(t * 1e6)), (5.0 * t, 0.0, -3.0), (5.0, 0.0, 0.0),
                                 (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)), (0.0, 0.0, 0.6 * math.cos(3.0 * t)))
        a, b = full(sim), depth(sim)
        np.testing.assert_array_equal(a.depth_m, b.depth_m)
        if k:
            assert b.n_subframes == 1 and a.n_subframes > 1
