"""Scenes: generation, seeds, files, dynamic motion and clearance queries (issue 3)."""
from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from sitl.world import (GOAL_BOX, SPLITS, START_BOX, TEST_SEEDS, TRAIN_SEEDS, VAL_SEEDS, CourseBox,
                        Cylinders, Scene, SceneFileError, StaticSpheres, generate_scene, load_scene,
                        save_scene, scene_from_json, scene_from_spec, scene_to_json, seeds_for_split,
                        split_of_seed)
from sitl.world.scene import ConstantVelocitySpheres


def _box_dist(p: np.ndarray, box: tuple[float, ...]) -> float:
    """Distance from an NED point to an (x, y, altitude) box, 0 inside."""
    q = (p[0], p[1], -p[2])
    lo, hi = (box[0], box[2], box[4]), (box[1], box[3], box[5])
    return math.sqrt(sum(max(l - v, 0.0, v - h) ** 2 for v, l, h in zip(q, lo, hi)))


@pytest.mark.parametrize("kind", ["static", "mixed", "forest"])
def test_that_generation_is_deterministic_and_seed_dependent(kind):
    a, b, c = generate_scene(kind, 11), generate_scene(kind, 11), generate_scene(kind, 12)
    assert a == b
    assert a != c


def test_that_static_counts_follow_the_medium_densities():
    s = generate_scene("static", 3)
    # 132 + 252 + 84 = 468 drawn, minus the few touching the start/goal boxes.
    assert 430 <= len(s.static.radii_m) <= 468
    assert np.all((s.static.radii_m >= 0.05) & (s.static.radii_m <= 1.5))
    c = s.static.centers_ned_m
    assert np.all((c[:, 0] >= 0) & (c[:, 0] <= 60) & (np.abs(c[:, 1]) <= 10) & (c[:, 2] <= 0) & (c[:, 2] >= -10))
    assert not s.has_dynamic and len(s.cylinders.radii_m) == 0


def test_that_mixed_contains_the_static_scene_of_the_same_seed_plus_dynamic_groups():
    st, mx = generate_scene("static", 5), generate_scene("mixed", 5)
    assert mx.static == st.static
    assert 70 <= len(mx.constant_velocity.radii_m) <= 88
    assert 30 <= len(mx.random_acceleration.radii_m) <= 44
    assert np.all(np.abs(mx.constant_velocity.vel_ned_m_s) <= 1.0)
    assert np.all(np.abs(mx.random_acceleration.acc_ned_m_s2) <= 5.0)


@pytest.mark.parametrize("kind", ["static", "mixed", "forest"])
def test_that_start_and_goal_boxes_are_clear(kind):
    s = generate_scene(kind, 21)
    snap = s.obstacles_at(0.0)
    for c, r in zip(snap.sphere_centers_ned_m, snap.sphere_radii_m):
        assert _box_dist(c, START_BOX) > r and _box_dist(c, GOAL_BOX) > r
    for cxy, r in zip(snap.cylinder_centers_xy_m, snap.cylinder_radii_m):
        for box in (START_BOX, GOAL_BOX):
            dx = max(box[0] - cxy[0], 0.0, cxy[0] - box[1])
            dy = max(box[2] - cxy[1], 0.0, cxy[1] - box[3])
            assert math.hypot(dx, dy) > r


def test_that_forest_trunks_have_the_documented_density_size_and_spacing():
    s = generate_scene("forest", 4)
    c, r = s.cylinders.centers_xy_m, s.cylinders.radii_m
    assert 95 <= len(r) <= 120  # 0.1 / m² over 60 m × 20 m, minus the clear boxes
    assert np.all((r >= 0.15) & (r <= 0.4)) and np.all(s.cylinders.heights_m >= 12)
    gaps = np.hypot(*(c[:, None, :] - c[None, :, :]).transpose(2, 0, 1)) - r[:, None] - r[None, :]
    np.fill_diagonal(gaps, np.inf)
    assert gaps.min() >= 1.2 - 1e-9


def test_that_seed_splits_are_disjoint_and_named():
    assert set(TRAIN_SEEDS).isdisjoint(range(VAL_SEEDS.start, VAL_SEEDS.stop))
    assert TRAIN_SEEDS.stop <= VAL_SEEDS.start and VAL_SEEDS.stop <= TEST_SEEDS.start
    assert split_of_seed(5) == "train" and split_of_seed(TEST_SEEDS.start + 3) == "test"
    assert list(seeds_for_split("test", 3, 2)) == [TEST_SEEDS.start + 2, TEST_SEEDS.start + 3, TEST_SEEDS.start + 4]
    with pytest.raises(ValueError, match="unknown seed split"):
        seeds_for_split("holdout", 3)
    with pytest.raises(ValueError, match="outside every split"):
        split_of_seed(-1)
    assert set(SPLITS) == {"train", "val", "test"}


@pytest.mark.parametrize("kind", ["static", "mixed", "forest"])
def test_that_a_scene_file_round_trips_exactly(kind, tmp_path):
    s = generate_scene(kind, 8)
    path = tmp_path / "s.json"
    save_scene(s, path)
    back = load_scene(path)
    assert back == s
    assert json.loads(path.read_text())["schema_version"] == 1
    np.testing.assert_array_equal(back.obstacles_at(7.31).sphere_centers_ned_m,
                                  s.obstacles_at(7.31).sphere_centers_ned_m)
    assert [p.name for p in tmp_path.iterdir()] == ["s.json"]  # no temporary left behind


def _doc() -> dict:
    return json.loads(scene_to_json(generate_scene("mixed", 2)))


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d["static"]["spheres"][3].__setitem__("radius_m", -1.0), r"static\.spheres\[3\]\.radius_m must be > 0"),
    (lambda d: d["static"]["spheres"][0].pop("center_ned_m"), r"static\.spheres\[0\]\.center_ned_m is missing"),
    (lambda d: d["static"]["spheres"][1].__setitem__("center_ned_m", [1, 2]), r"static\.spheres\[1\]\.center_ned_m must be a list of 3"),
    (lambda d: d.__setitem__("schema_version", 7), r"schema_version is 7"),
    (lambda d: d["cylinders"].append({"center_xy_m": [1, 2], "radius_m": 0.2, "height_m": 0}), r"cylinders\[0\]\.height_m must be > 0"),
    (lambda d: d["random_acceleration"]["spheres"][2]["acc_ned_m_s2"].pop(), r"random_acceleration\.spheres\[2\]\.acc_ned_m_s2 must have knot_count"),
    (lambda d: d["constant_velocity"]["spheres"][0].__setitem__("vel_ned_m_s", [0, "a", 0]), r"constant_velocity\.spheres\[0\]\.vel_ned_m_s\[1\] must be a finite number"),
    (lambda d: d["course"].__setitem__("x_max_m", -10.0), r"course"),
])
def test_that_a_bad_scene_file_names_the_field(mutate, message, tmp_path):
    doc = _doc()
    mutate(doc)
    path = tmp_path / "x.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(SceneFileError, match=r"scene file .*x\.json: " + message):
        load_scene(path)


def test_that_non_json_and_nan_are_rejected():
    with pytest.raises(SceneFileError, match="not valid JSON"):
        scene_from_json("{oops", "bad.json")
    doc = _doc()
    doc["static"]["spheres"][0]["radius_m"] = float("nan")
    with pytest.raises(SceneFileError, match=r"static\.spheres\[0\]\.radius_m must be a finite number"):
        scene_from_json(json.dumps(doc))
    assert isinstance(SceneFileError("x"), ValueError)


def test_that_a_failed_save_leaves_the_existing_file_intact(tmp_path, monkeypatch):
    path = tmp_path / "s.json"
    save_scene(generate_scene("static", 1), path)
    before = path.read_bytes()

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        save_scene(generate_scene("static", 2), path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["s.json"]


def test_that_scene_specs_parse_and_bad_specs_explain(tmp_path):
    assert scene_from_spec("static:17") == generate_scene("static", 17)
    path = tmp_path / "f.json"
    save_scene(generate_scene("forest", 3), path)
    assert scene_from_spec(str(path)) == generate_scene("forest", 3)
    for bad in ("static:", "static", "static:-1", "Static:3", ""):
        with pytest.raises(ValueError, match="scene spec"):
            scene_from_spec(bad)
    with pytest.raises(ValueError, match="unknown scene kind 'lake'"):
        scene_from_spec("lake:3")
    with pytest.raises(SceneFileError, match="cannot be read"):
        scene_from_spec(str(tmp_path / "missing.json"))


def test_that_dynamic_obstacles_are_a_drift_free_function_of_time():
    a, b = generate_scene("mixed", 6), generate_scene("mixed", 6)
    times = [0.0, 3.7, 19.99, 20.0, 33.3, 1234.5]
    for t in times:
        np.testing.assert_array_equal(a.obstacles_at(t).sphere_centers_ned_m, b.obstacles_at(t).sphere_centers_ned_m)
    # Evaluating out of order changes nothing.
    late = a.obstacles_at(1234.5).sphere_centers_ned_m.copy()
    a.obstacles_at(0.1)
    np.testing.assert_array_equal(a.obstacles_at(1234.5).sphere_centers_ned_m, late)
    np.testing.assert_allclose(a.obstacles_at(0.0).sphere_centers_ned_m[len(a.static.radii_m):],
                               np.concatenate([a.constant_velocity.centers0_ned_m, a.random_acceleration.centers0_ned_m]),
                               rtol=0, atol=1e-12)  # the box fold costs a few ulp
    for grp in (a.constant_velocity, a.random_acceleration):
        for t in np.linspace(0, 60, 241):
            c = grp.centers_at(t)
            assert np.all(c >= grp.box_min_ned_m - 1e-9) and np.all(c <= grp.box_max_ned_m + 1e-9)
        step = np.abs(grp.centers_at(10.001) - grp.centers_at(10.0)).max()
        assert step < 0.05  # continuous: at most a few cm per ms


def test_that_the_moving_spheres_at_many_times_equal_each_time_asked_alone():
    """Scene.dynamic_centers_at (the experts' prediction lattice, one call) against obstacles_at
    time by time, bit for bit: inside the random-acceleration horizon, past it (time ping-pongs
    back along the stored trajectory) and exactly on knot boundaries."""
    scene = generate_scene("mixed", 6)
    horizon = scene.random_acceleration.horizon_s
    times = np.concatenate([np.arange(0, 400) * 0.1, [horizon, horizon + 0.05, 2 * horizon, 2 * horizon + 1e-9, 1234.5]])
    many = scene.dynamic_centers_at(times)
    n_static = len(scene.static.radii_m)
    assert many.shape == (len(times), scene.n_spheres - n_static, 3)
    for t, row in zip(times.tolist(), many):
        np.testing.assert_array_equal(row, scene.obstacles_at(t).sphere_centers_ned_m[n_static:])
    assert np.ptp(many[:, :, 0], axis=0).min() > 0.1  # every sphere really moves over the 40 s
    static = generate_scene("static", 6)
    assert static.dynamic_centers_at(times).shape == (len(times), 0, 3)


def test_that_constant_velocity_reflects_elastically_at_the_box():
    g = ConstantVelocitySpheres([[1.0, 0.0, -5.0]], [[1.0, 0.5, 0.0]], [0.5],
                                box_min_ned_m=[0.0, -10.0, -10.0], box_max_ned_m=[2.0, 10.0, 0.0])
    np.testing.assert_allclose(g.centers_at(0.5)[0], [1.5, 0.25, -5.0], atol=1e-12)
    np.testing.assert_allclose(g.centers_at(1.5)[0], [1.5, 0.75, -5.0], atol=1e-12)  # bounced off x = 2
    np.testing.assert_allclose(g.centers_at(3.5)[0], [0.5, 1.75, -5.0], atol=1e-12)  # and off x = 0


def _brute_clearance(scene: Scene, p: np.ndarray, t: float, rv: float) -> float:
    snap = scene.obstacles_at(t)
    best = math.inf
    for c, r in zip(snap.sphere_centers_ned_m, snap.sphere_radii_m):
        best = min(best, math.dist(p, c) - r)
    alt = -p[2]
    for cxy, r, h in zip(snap.cylinder_centers_xy_m, snap.cylinder_radii_m, snap.cylinder_heights_m):
        dr = math.hypot(p[0] - cxy[0], p[1] - cxy[1]) - r
        if 0 <= alt <= h:
            d = dr if dr > 0 else max(dr, -alt, alt - h)
        else:
            dh = -alt if alt < 0 else alt - h
            d = math.hypot(max(dr, 0.0), dh)
        best = min(best, d)
    c = scene.course
    best = min(best, alt, p[0] - c.x_min_m, c.x_max_m - p[0], p[1] - c.y_min_m, c.y_max_m - p[1], c.alt_max_m - alt)
    return best - rv


@pytest.mark.parametrize("kind", ["mixed", "forest"])
def test_that_clearance_matches_brute_force(kind):
    s = generate_scene(kind, 9)
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-6, 66, 300), rng.uniform(-11, 11, 300), -rng.uniform(-1, 11, 300)])
    got = s.clearance_many(pts, 4.2, 0.15)
    want = [_brute_clearance(s, p, 4.2, 0.15) for p in pts]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    assert s.clearance(pts[0], 4.2, 0.15) == pytest.approx(want[0], abs=1e-9)
    assert list(s.collides_many(pts, 4.2, 0.15)) == [w < 0 for w in want]


def test_that_clearance_sees_ground_bounds_and_a_known_sphere():
    s = Scene(kind="handmade", static=StaticSpheres([[10.0, 0.0, -3.0]], [1.0]),
              cylinders=Cylinders([[30.0, 0.0]], [0.5], [4.0]))
    assert s.clearance([10.0, 0.0, -5.5], 0.0, 0.2) == pytest.approx(1.3)  # sphere below
    assert s.clearance([20.0, 0.0, -0.1], 0.0, 0.2) == pytest.approx(-0.1)  # ground
    assert s.collides([20.0, 0.0, -0.1], 0.0, 0.2)
    assert s.clearance([20.0, 9.5, -5.0], 0.0, 0.2) == pytest.approx(0.3)  # course wall y = 10
    assert s.clearance([20.0, 9.5, -5.0], 0.0, 0.2, include_bounds=False) == pytest.approx(4.8)  # ground
    assert s.clearance([30.0, 0.0, -6.0], 0.0, 0.0, include_bounds=False) == pytest.approx(2.0)  # above the trunk
    with pytest.raises(ValueError, match="pos_ned_m must have shape"):
        s.clearance_many(np.zeros((3, 2)), 0.0, 0.1)
    with pytest.raises(ValueError, match=r"static\.radii_m must be > 0"):
        StaticSpheres([[0.0, 0.0, 0.0]], [0.0])
    assert CourseBox().goal_x_m == 60.0
