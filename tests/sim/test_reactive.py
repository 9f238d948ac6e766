"""policy.reactive: the depth-only planner's free distances from an analytic depth image, and a flight."""
from __future__ import annotations

import math

import numpy as np
import pytest

from perception.camera import DEFAULT_CAMERA
from policy.experts import make_policy
from policy.features import COURSE_HALF_WIDTH_M
from policy.interface import Observation, Outcome
from policy.reactive import DepthReactive, ReactiveConfig
from policy.runner import FlightConfig, fly
from policy.sweep import FlightSpec, run_flight
from sitl.world import Scene, StaticSpheres

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])  # hovering, nose along +x


def test_that_a_wall_ahead_gives_each_heading_the_distance_at_which_its_corridor_touches_it():
    pol, cam = DepthReactive(), DEFAULT_CAMERA
    d_cam = 6.0  # z-depth of a wall facing the camera: the same in every pixel
    depth = np.full((cam.height_px, cam.width_px), d_cam, np.float32)
    free = pol.free_distance(depth, np.array([0.0, 0.0, -3.0]), LEVEL)
    wall_x = cam.mount_offset_frd_m[0] + d_cam  # from the CG
    r, psi = pol.cfg.corridor_m, np.linspace(-pol.cfg.half_angle_rad, pol.cfg.half_angle_rad, pol.cfg.n_headings)
    # a disc of radius r moving along ψ touches the plane x = wall_x when its centre is at x = wall_x − r
    assert free == pytest.approx((wall_x - r) / np.cos(psi), abs=0.02)


def test_that_with_nothing_in_view_the_side_walls_bound_the_free_distance():
    pol, cam = DepthReactive(), DEFAULT_CAMERA
    depth = np.full((cam.height_px, cam.width_px), cam.depth_max_m, np.float32)  # the clip distance: free
    y = 4.0
    free = pol.free_distance(depth, np.array([0.0, y, -3.0]), LEVEL)
    psi = np.linspace(-pol.cfg.half_angle_rad, pol.cfg.half_angle_rad, pol.cfg.n_headings)
    m = pol.cfg.wall_margin_m
    want = np.where(psi > 0, (COURSE_HALF_WIDTH_M - m - y) / np.sin(np.where(psi > 0, psi, 1.0)),
                    np.where(psi < 0, (COURSE_HALF_WIDTH_M - m + y) / np.sin(np.where(psi < 0, -psi, 1.0)), np.inf))
    assert free == pytest.approx(np.minimum(want, cam.depth_max_m), rel=1e-9)
    assert free[-1] == pytest.approx((COURSE_HALF_WIDTH_M - m - y) / math.sin(pol.cfg.half_angle_rad))


def test_that_remembered_points_stay_where_they_were_seen_as_the_vehicle_flies_on_and_are_forgotten_after_memory_s():
    pol, cam = DepthReactive(ReactiveConfig(memory_s=1.0)), DEFAULT_CAMERA
    wall = np.full((cam.height_px, cam.width_px), 6.0, np.float32)  # a wall 6 m ahead, seen at t = 0
    empty = np.full((cam.height_px, cam.width_px), cam.depth_max_m, np.float32)  # nothing in view
    r, psi = pol.cfg.corridor_m, np.linspace(-pol.cfg.half_angle_rad, pol.cfg.half_angle_rad, pol.cfg.n_headings)
    wall_x = cam.mount_offset_frd_m[0] + 6.0
    p0, p2 = np.array([0.0, 0.0, -3.0]), np.array([2.0, 0.0, -3.0])
    pol.remember(0.0, pol.level_points(wall, p0, LEVEL))
    xy = pol.remember(0.5, pol.level_points(empty, p2, LEVEL))  # 2 m on, the wall out of the (empty) frame
    # the wall stays at x = wall_x in NED: from 2 m on, each corridor touches it 2 m sooner along x;
    # tolerance: the 0.1 m thinning lattice moves a point by up to 0.05·√2 m
    assert pol.free_from_points(xy, p2) == pytest.approx((wall_x - 2.0 - r) / np.cos(psi), abs=0.08)
    one_frame = pol.free_distance(empty, p2, LEVEL)  # without memory: only the side walls
    assert np.all(one_frame > pol.free_from_points(xy, p2) + 1.0)
    xy = pol.remember(1.2, pol.level_points(empty, p2, LEVEL))  # 1.2 s after the wall frame: forgotten
    assert pol.free_from_points(xy, p2) == pytest.approx(one_frame)
    with pytest.raises(ValueError, match="memory_s must be >= 0"):
        ReactiveConfig(memory_s=-1.0)


def test_that_the_reactive_planner_dodges_a_sphere_on_the_line_from_the_depth_frames_alone():
    from perception.sensor_head import SensorHeadConfig
    from policy.frames import SensorFrames
    from sitl.world import scene_from_spec

    r = run_flight(FlightSpec("reactive", "static:0", 5.0))  # a seeded course, through policy.sweep (frames on)
    seeded = scene_from_spec("static:0")
    direct = fly(make_policy("reactive"), seeded, FlightConfig(speed_m_s=5.0),
                 frame_source=SensorFrames(seeded, SensorHeadConfig(), depth_only=True))
    # the sweep builds the same policy and depth-only frames: the same flight to the last digit
    assert (r["outcome"], r["final_x_m"], r["n_decisions"]) == (direct.outcome.value, direct.final_x_m, len(direct.record))
    assert r["n_decisions"] > 30
    if r["outcome"] == "collision":
        assert r["min_clearance_m"] <= 0.0
    scene = Scene(kind="static", static=StaticSpheres(np.array([[30.0, 0.0, -3.0]]), np.array([1.0])))

    res = fly(make_policy("reactive"), scene, FlightConfig(speed_m_s=5.0), frame_source=SensorFrames(scene, SensorHeadConfig()))
    assert res.outcome is Outcome.SUCCESS, (res.outcome, res.final_x_m)
    assert res.min_clearance_m > 0.0
    near = res.record[(res.record.x_m > 28.0) & (res.record.x_m < 32.0)]
    assert np.all(np.abs(near.y_m) > 1.0 + 0.15)  # passed beside the sphere, not through it
    speeds = np.hypot(res.record.cmd_vx_m_s, res.record.cmd_vy_m_s)
    assert np.allclose(speeds, 5.0, atol=1e-6)  # v_set along the heading, altitude held


def test_that_bad_inputs_and_options_are_refused():
    pol = DepthReactive()
    with pytest.raises(ValueError, match="depth image must be 240×320"):
        pol.free_distance(np.zeros((96, 96)), np.zeros(3), LEVEL)
    with pytest.raises(ValueError, match="needs perception frames"):
        pol.act(Observation(0.0, 0.0, None, 5.0, 60.0, 3.0, None))
    with pytest.raises(ValueError, match="ReactiveConfig has no option 'bogus'"):
        make_policy("reactive", bogus=1)
    with pytest.raises(ValueError, match="n_headings must be >= 2"):
        ReactiveConfig(n_headings=1)
