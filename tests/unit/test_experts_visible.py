"""The view-limited expert (policy.experts.visible): which obstacles the camera sees, and that a
decision made on them differs from the privileged one exactly when an unseen obstacle matters."""
from __future__ import annotations

import math

import numpy as np
import pytest

from perception.camera import DEFAULT_CAMERA
from policy.experts import make_policy
from policy.experts.common import ObstacleModel
from policy.experts.visible import ViewLimited, visible_masks
from policy.interface import Observation
from sitl.msgs import VehicleState
from sitl.frames import quat_to_rotmat
from sitl.world import ConstantVelocitySpheres, Cylinders, Scene, StaticSpheres

POS = np.array([10.0, 0.0, -3.0])
LEVEL = (1.0, 0.0, 0.0, 0.0)
YAW_90 = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))  # nose to +y (east)
# half-angles of the default camera: 35° vertical, atan(tan 35° · 320/240) = 43.03° horizontal
HALF_H = math.degrees(math.atan(math.tan(math.radians(35.0)) * 4 / 3))


def _at(azimuth_deg: float, elevation_deg: float, dist_m: float) -> list[float]:
    """A point seen from the camera (0.1 m ahead of POS) at this azimuth (right +) and elevation (up +)."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    cam = POS + np.array([0.1, 0.0, 0.0])
    return (cam + dist_m * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), -math.sin(e)])).tolist()


def _model(scene: Scene) -> ObstacleModel:
    pol = make_policy("sps", preset="student_xy")
    pol.reset(scene, 5.0)
    return pol.model


def test_that_a_sphere_is_seen_exactly_when_its_disc_overlaps_the_frustum_within_range():
    cases = [  # (centre, radius, seen): radii chosen so each case is >= 1° from its boundary
        (_at(0, 0, 10), 0.5, True),  # straight ahead
        (_at(180, 0, 5), 0.5, False),  # behind
        (_at(HALF_H + 3, 0, 10), 0.3, False),  # 3° outside the side edge, angular radius 1.7°
        (_at(HALF_H + 3, 0, 10), 1.0, True),  # same centre, angular radius 5.7° reaches in
        (_at(0, 37, 10), 0.2, False),  # 2° above the top edge, angular radius 1.1°
        (_at(0, 37, 10), 0.6, True),  # angular radius 3.4°
        (_at(0, 0, 21.0), 0.5, False),  # surface at 20.5 m, past depth_max 20 m
        (_at(0, 0, 20.4), 0.5, True),  # surface at 19.9 m
        ((POS + [0.5, 3.0, 0.0]).tolist(), 3.5, True),  # the camera is inside it
    ]
    centres = np.array([c for c, _, _ in cases])
    radii = np.array([r for _, r, _ in cases])
    order = np.argsort(centres[:, 0], kind="stable")  # the model keeps them sorted by x
    model = _model(Scene(kind="static", static=StaticSpheres(centres, radii)))
    static, trunks, moving = visible_masks(model, POS, LEVEL, 0.0, DEFAULT_CAMERA)
    assert trunks.size == 0 and moving.size == 0
    expected = np.array([s for _, _, s in cases])[order]
    np.testing.assert_array_equal(static, expected)


def test_that_the_view_turns_with_the_vehicle_and_covers_trunks_and_moving_spheres():
    # x-sorted, the model's order: 90° to the right, then straight ahead
    trunks = Cylinders(np.array([[10.0, 10.0], [20.0, 0.0]]), np.array([0.3, 0.3]), np.array([12.0, 12.0]))
    # 15 m behind, flying +x at 3 m/s: at t = 0 out of view, at t = 8 s 9 m ahead
    cv = ConstantVelocitySpheres(np.array([[-5.0, 0.0, -3.0]]), np.array([[3.0, 0.0, 0.0]]), np.array([0.5]))
    model = _model(Scene(kind="mixed", cylinders=trunks, constant_velocity=cv))
    _, seen_trunks, seen_moving = visible_masks(model, POS, LEVEL, 0.0)
    np.testing.assert_array_equal(seen_trunks, [False, True])  # 90° to the right; ahead
    np.testing.assert_array_equal(seen_moving, [False])
    _, _, seen_moving = visible_masks(model, POS, LEVEL, 8.0)
    np.testing.assert_array_equal(seen_moving, [True])
    _, seen_trunks, _ = visible_masks(model, POS, YAW_90, 0.0)
    np.testing.assert_array_equal(seen_trunks, [True, False])  # the nose now points at the first
    r = quat_to_rotmat(YAW_90)
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)


def _obs(t_s: float = 5.0) -> Observation:
    st = VehicleState(int(t_s * 1e6), tuple(POS), (5.0, 0.0, 0.0), LEVEL, (0.0, 0.0, 0.0))
    return Observation(t_s, t_s, st, 5.0, 60.0, 3.0)


def test_that_the_view_limited_expert_decides_as_the_full_one_on_what_it_sees_and_ignores_the_rest():
    ahead = [18.0, 0.0, -3.0]  # 8 m ahead on the line: both must dodge it
    beside = [10.0, 1.6, -3.0]  # level with the vehicle, 1.6 m to the right: outside the view
    full, view = make_policy("sps", preset="student_xy"), make_policy("sps", preset="student_xy", view="camera")
    assert isinstance(view, ViewLimited) and view.name == "sps_view"
    scene = Scene(kind="static", static=StaticSpheres(np.array([ahead, beside]), np.array([0.8, 0.8])))
    only_ahead = Scene(kind="static", static=StaticSpheres(np.array([ahead]), np.array([0.8])))
    for pol in (full, view):
        pol.reset(scene, 5.0)
    ref = make_policy("sps", preset="student_xy")
    ref.reset(only_ahead, 5.0)
    cmd_full, cmd_view, cmd_ref = full.act(_obs()), view.act(_obs()), ref.act(_obs())
    # the view-limited decision is the full expert's decision in the scene without the unseen sphere
    np.testing.assert_allclose(cmd_view.vel_ned_m_s[:2], cmd_ref.vel_ned_m_s[:2], atol=1e-12)
    assert view.last.clearance_m[view.last.index] == pytest.approx(ref.last.clearance_m[ref.last.index], abs=1e-12)
    # the sphere beside blocks the right-hand dodges for the full expert only
    assert cmd_ref.vel_ned_m_s[1] > 0.5 and cmd_full.vel_ned_m_s[1] < -0.5
    # the full model is untouched: the next reset starts from every obstacle again
    assert len(view._full.sr) == 2 and len(view.inner.model.sr) == 1


def test_that_a_view_needs_a_candidate_expert_and_a_known_view():
    with pytest.raises(ValueError, match="unknown view 'lidar'"):
        make_policy("sps", view="lidar")
    with pytest.raises(ValueError, match="needs a candidate expert"):
        make_policy("straight", view="camera")


def test_that_a_view_with_memory_keeps_what_it_saw_for_that_long_and_then_forgets_it():
    # The sphere beside the vehicle is in view when the nose points at it (yaw 90°) at t = 5 s,
    # then out of view with the nose ahead. With 1 s of memory the expert still dodges away from
    # it at 5.9 s (as the full expert does) and has forgotten it at 6.1 s (as the memoryless one).
    ahead = [18.0, 0.0, -3.0]
    beside = [10.0, 1.6, -3.0]
    scene = Scene(kind="static", static=StaticSpheres(np.array([ahead, beside]), np.array([0.8, 0.8])))
    mem = make_policy("sps", preset="student_xy", view="camera", view_memory_s=1.0)
    mem.reset(scene, 5.0)
    st = VehicleState(5_000_000, tuple(POS), (5.0, 0.0, 0.0), YAW_90, (0.0, 0.0, 0.0))
    mem.act(Observation(5.0, 5.0, st, 5.0, 60.0, 3.0))
    assert len(mem.inner.model.sr) == 1 and mem.inner.model.sc[0, 1] == pytest.approx(1.6)  # only the one beside
    assert mem.act(_obs(5.9)).vel_ned_m_s[1] < -0.5 and len(mem.inner.model.sr) == 2  # remembered
    assert mem.act(_obs(6.1)).vel_ned_m_s[1] > 0.5 and len(mem.inner.model.sr) == 1  # forgotten
    with pytest.raises(ValueError, match="view_memory_s needs a view"):
        make_policy("sps", view_memory_s=1.0)
    with pytest.raises(ValueError, match="view_memory_s must be >= 0"):
        make_policy("sps", view="camera", view_memory_s=-1.0)


def test_that_point_obstacles_are_kept_in_x_order_whatever_order_they_come_in():
    scene = Scene(kind="static", static=StaticSpheres(np.array([[20.0, 0.0, -3.0]]), np.array([1.0])))
    full = ObstacleModel(scene, make_policy("sps").feas)
    pts = np.array([[5.0, 1.0, -3.0], [2.0, -1.0, -3.0], [5.0, 0.0, -2.0], [9.0, 0.5, -3.0]])
    m = full.with_points(pts, 0.1)
    assert m.sx.tolist() == [2.0, 5.0, 5.0, 9.0] and m.sc[:, 1].tolist() == [-1.0, 1.0, 0.0, 0.5]  # stable
    assert np.all(m.sr == 0.1) and m.sr_max == 0.1 and len(m.cr) == 0 and len(m.dr) == 0
    ordered = full.with_points(m.sc, 0.1)
    assert np.array_equal(ordered.sc, m.sc) and ordered.sc.flags.c_contiguous
