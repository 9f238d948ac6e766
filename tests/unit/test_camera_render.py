"""Camera and renderer against analytic answers (issue 3 acceptance: analytic rendering)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from perception.camera import CameraConfig, camera_pose
from perception.render import Renderer
from sitl.frames import euler_to_quat
from perception.camera import CameraPose
from sitl.world import Cylinders, Scene, StaticSpheres, generate_scene
from sitl.world.scene import ObstacleSnapshot

def brute_depth(cam: CameraConfig, snap: ObstacleSnapshot, pose: CameraPose) -> np.ndarray:
    """Unclipped z-depth (H, W), inf where nothing is hit (sky)."""
    d = pose.r_ned_from_cam @ cam.rays_cam()  # (3, P), camera-z = 1
    o = pose.pos_ned_m
    best = np.full(d.shape[1], np.inf)
    alt = -o[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        best = np.where(d[2] > 0, alt / d[2], np.inf)
    for c, r in zip(snap.sphere_centers_ned_m, snap.sphere_radii_m):
        oc = o - c
        a = (d * d).sum(axis=0)
        b = oc @ d
        cc = oc @ oc - r * r
        disc = b * b - a * cc
        with np.errstate(invalid="ignore"):
            t0 = (-b - np.sqrt(disc)) / a
            t1 = (-b + np.sqrt(disc)) / a
        t = np.where(t0 > 0, t0, np.where(t1 > 0, 0.0, np.inf))
        best = np.where((disc >= 0) & (t < best), t, best)
    for cxy, r, h in zip(snap.cylinder_centers_xy_m, snap.cylinder_radii_m, snap.cylinder_heights_m):
        ox, oy = o[0] - cxy[0], o[1] - cxy[1]
        a = d[0] ** 2 + d[1] ** 2
        b = ox * d[0] + oy * d[1]
        cc = ox * ox + oy * oy - r * r
        disc = b * b - a * cc
        with np.errstate(invalid="ignore", divide="ignore"):
            t0 = (-b - np.sqrt(disc)) / a
            alt0 = alt - t0 * d[2]
            side = (disc >= 0) & (t0 > 0) & (alt0 >= 0) & (alt0 <= h) & (cc > 0)
            tc = (alt - h) / d[2]
            cap = (tc > 0) & ((ox + tc * d[0]) ** 2 + (oy + tc * d[1]) ** 2 <= r * r)
        t = np.where(side, t0, np.inf)
        t = np.where(cap & (tc < t), tc, t)
        if cc <= 0 and 0 <= alt <= h:
            t = np.zeros_like(t)
        best = np.minimum(best, t)
    return best.reshape(cam.height_px, cam.width_px)


# Odd sizes put a pixel centre exactly on the optical axis.
CAM = CameraConfig(321, 241)
LEVEL = (1.0, 0.0, 0.0, 0.0)
ALT_M = 5.0


def _camera_at(x_m: float) -> tuple[float, float, float]:
    """Vehicle CG such that the optical centre is at (x_m, 0, -ALT_M)."""
    return (x_m - CAM.mount_offset_frd_m[0], 0.0, -ALT_M)


def test_that_the_default_camera_is_dodgedrone_320x240_70deg_vertical():
    c = CameraConfig()
    assert (c.width_px, c.height_px, c.vfov_deg) == (320, 240, 70.0)
    assert c.fy_px == pytest.approx(120 / math.tan(math.radians(35)))
    assert c.hfov_deg == pytest.approx(math.degrees(2 * math.atan(160 / c.fx_px)))
    np.testing.assert_allclose(c.intrinsics, [[c.fx_px, 0, 160], [0, c.fy_px, 120], [0, 0, 1]])
    with pytest.raises(ValueError, match="depth range"):
        CameraConfig(depth_min_m=5.0, depth_max_m=1.0)


def test_that_the_camera_pose_follows_the_nose_mount_and_attitude():
    q = euler_to_quat(0.0, 0.0, math.pi / 2)  # facing east
    pose = camera_pose(CameraConfig(), (1.0, 2.0, -3.0), q)
    np.testing.assert_allclose(pose.pos_ned_m, [1.0, 2.1, -3.0], atol=1e-12)
    np.testing.assert_allclose(pose.r_ned_from_cam @ [0, 0, 1], [0, 1, 0], atol=1e-12)  # optical axis east
    np.testing.assert_allclose(pose.r_ned_from_cam @ [0, 1, 0], [0, 0, 1], atol=1e-12)  # image down = down


@pytest.mark.parametrize("d_m, r_m", [(5.0, 1.0), (12.0, 0.4), (3.0, 1.5)])
def test_that_a_sphere_on_the_axis_has_depth_d_minus_r_and_the_pinhole_radius(d_m, r_m):
    scene = Scene(kind="t", static=StaticSpheres([[10.0 + d_m, 0.0, -ALT_M]], [r_m]))
    f = Renderer(CAM).render(scene, _camera_at(10.0), LEVEL, 0.0)
    cy, cx = CAM.height_px // 2, CAM.width_px // 2
    assert f.depth_m[cy, cx] == pytest.approx(d_m - r_m, abs=1e-3)
    radius_px = CAM.fx_px * math.tan(math.asin(r_m / d_m))
    hit = f.object_id == 0
    assert abs(hit[cy].sum() / 2 - radius_px) <= 1.0
    assert abs(hit[:, cx].sum() / 2 - radius_px) <= 1.0
    assert abs(math.sqrt(hit.sum() / math.pi) - radius_px) <= 1.0


def test_that_a_tall_trunk_has_depth_d_minus_r_its_width_and_its_top_edge():
    d_m, r_m, h_m = 8.0, 0.4, 7.0
    scene = Scene(kind="t", cylinders=Cylinders([[10.0 + d_m, 0.0]], [r_m], [h_m]))
    f = Renderer(CAM).render(scene, _camera_at(10.0), LEVEL, 0.0)
    cy, cx = CAM.height_px // 2, CAM.width_px // 2
    assert f.depth_m[cy, cx] == pytest.approx(d_m - r_m, abs=1e-3)
    hit = f.object_id == 0
    assert abs(hit[cy].sum() / 2 - CAM.fx_px * math.tan(math.asin(r_m / d_m))) <= 1.0
    # Centre column: the front generator line hits altitude h at image height f·(h − alt)/(d − r).
    above = hit[:cy, cx].sum()
    assert abs(above + 0.5 - CAM.fy_px * (h_m - ALT_M) / (d_m - r_m)) <= 1.0


def test_that_a_short_trunk_below_the_camera_shows_its_top_cap():
    d_m, r_m, h_m = 6.0, 1.0, 2.0
    scene = Scene(kind="t", cylinders=Cylinders([[10.0 + d_m, 0.0]], [r_m], [h_m]))
    f = Renderer(CAM).render(scene, _camera_at(10.0), LEVEL, 0.0)
    cx = CAM.width_px // 2
    rays = CAM.rays_cam()
    # Along the centre column, below the horizon: cap where the ray reaches altitude h inside the
    # disc, otherwise the front face or the ground. Check the cap depth analytically.
    for v in range(CAM.height_px // 2 + 1, CAM.height_px):
        y = rays[1, v * CAM.width_px + cx]
        t_cap = (ALT_M - h_m) / y
        if d_m - r_m + 0.05 < t_cap < d_m + r_m - 0.05:
            assert f.object_id[v, cx] == 0
            assert f.depth_m[v, cx] == pytest.approx(t_cap, abs=1e-3)


@pytest.mark.parametrize("pitch_deg", [10.0, 25.0])
def test_that_the_ground_plane_depth_and_horizon_match_height_and_pitch(pitch_deg):
    th = math.radians(pitch_deg)
    q = euler_to_quat(0.0, -th, 0.0)  # nose down
    cam = CameraConfig(321, 241, mount_offset_frd_m=(0.0, 0.0, 0.0), depth_max_m=1000.0)
    f = Renderer(cam).render(Scene(kind="t"), (0.0, 0.0, -ALT_M), q, 0.0)
    cy, cx = cam.height_px // 2, cam.width_px // 2
    assert f.depth_m[cy, cx] == pytest.approx(ALT_M / math.sin(th), abs=1e-3)
    # Every ground pixel: z-depth = H / (y cos θ + sin θ), y the normalised image row coordinate.
    y = (np.arange(cam.height_px) + 0.5 - cam.cy_px) / cam.fy_px
    down = y * math.cos(th) + math.sin(th)
    for v in (cy + 40, cy + 100, cy - 20):
        assert f.depth_m[v, 7] == pytest.approx(ALT_M / down[v], rel=1e-5)
    # Horizon f·tan θ above the centre; the first row reading less than the clip range is the
    # first whose ground hit lies within it.
    ground_rows = np.flatnonzero(f.depth_m[:, cx] < cam.depth_max_m)
    horizon_v = cam.cy_px - cam.fy_px * math.tan(th)
    first_in_range = np.flatnonzero((down > 0) & (ALT_M / np.where(down > 0, down, 1) < cam.depth_max_m))[0]
    assert ground_rows[0] == first_in_range
    assert horizon_v - 0.5 <= ground_rows[0] <= horizon_v + 3
    assert np.all(f.depth_m[: ground_rows[0] - 1] == np.float32(cam.depth_max_m))  # sky reads max


def test_that_depth_is_clipped_to_the_stated_range():
    scene = Scene(kind="t", static=StaticSpheres([[10.07, 0.0, -ALT_M], [40.0, 5.0, -ALT_M]], [0.02, 1.0]))
    f = Renderer(CAM).render(scene, _camera_at(10.0), LEVEL, 0.0)
    assert f.depth_m.min() == np.float32(CAM.depth_min_m)
    assert f.depth_m.max() == np.float32(CAM.depth_max_m)
    assert not np.any(f.object_id == 1)  # beyond the clip range: culled


@pytest.mark.parametrize("kind", ["static", "forest", "mixed"])
def test_that_rendering_matches_a_brute_force_float64_ray_cast(kind):
    cam = CameraConfig(80, 60)
    scene = generate_scene(kind, 5)
    rend = Renderer(cam)
    rng = np.random.default_rng(2)
    for _ in range(12):
        pos = (rng.uniform(0, 60), rng.uniform(-9, 9), -rng.uniform(0.5, 9.5))
        q = euler_to_quat(rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-math.pi, math.pi))
        pose = camera_pose(cam, pos, q)
        snap = scene.obstacles_at(2.5)
        got = rend.render_snapshot(snap, pose).depth_m
        want = np.clip(brute_depth(cam, snap, pose), cam.depth_min_m, cam.depth_max_m)
        # Pixels exactly on a silhouette may round either way in float32; allow a handful.
        assert np.count_nonzero(np.abs(got - want) > 1e-3) <= 2


def test_that_the_same_seed_and_trajectory_give_bit_identical_frames():
    traj = [((x, 0.3 * x - 5, -2.0 - 0.05 * x), euler_to_quat(0.02 * x, -0.05, 0.01 * x), 0.1 * x) for x in range(0, 60, 6)]
    runs = []
    for _ in range(2):
        scene, rend = generate_scene("mixed", 31), Renderer()
        runs.append([rend.render(scene, p, q, t) for p, q, t in traj])
    for a, b in zip(*runs):
        assert np.array_equal(a.depth_m, b.depth_m) and np.array_equal(a.gray, b.gray)
        assert a.gray.dtype == np.float32 and a.depth_m.shape == (240, 320)


def test_that_ego_motion_changes_the_texture_everywhere_it_should():
    scene = generate_scene("static", 3)
    rend = Renderer()
    a = rend.render(scene, (10.0, 0.0, -3.0), LEVEL, 0.0).gray
    b = rend.render(scene, (10.05, 0.0, -3.0), LEVEL, 0.0).gray
    ground = rend.render(scene, (10.0, 0.0, -3.0), LEVEL, 0.0).object_id[-40:] == -1
    # Moving 5 cm changes the log intensity of most near-ground pixels (textured ground).
    changed = np.abs(np.log(b[-40:] + 1) - np.log(a[-40:] + 1)) > 1e-3
    assert changed[ground].mean() > 0.5
    assert 0 <= a.min() and a.max() <= 255


def test_that_depth_points_back_project_onto_the_sphere_and_cube_keys_thin_them_to_one_per_cube():
    from perception.camera import DEFAULT_CAMERA, depth_points_ned
    from perception.cubes import cube_centres, cube_keys

    c, r = np.array([9.0, 1.5, -2.5]), 1.2
    scene = Scene(kind="static", static=StaticSpheres(c[None], np.array([r])))
    pos, q = np.array([0.0, 0.0, -3.0]), np.array([1.0, 0.0, 0.0, 0.0])
    depth = Renderer(DEFAULT_CAMERA).render(scene, pos, q, 0.0).depth_m
    pts = depth_points_ned(DEFAULT_CAMERA, depth, pos, q, stride_px=4)
    on_sphere = np.abs(np.linalg.norm(pts.T - c, axis=1) - r) < 1e-4
    assert on_sphere.sum() > 100 and np.all(on_sphere | (np.abs(pts[2]) < 1e-4))  # the sphere, or the floor
    cell = 0.3  # cubes larger than the points' spacing at stride 4, so that they thin the cloud
    keys = cube_keys(pts, cell)
    centres = cube_centres(keys, cell, 3)
    assert len(keys) < pts.shape[1] and np.all(np.diff(keys) > 0)  # thinned, sorted, unique
    # every point lies in the cube of some centre, and every cube holds a point (negative z included)
    d = np.abs(pts.T[:, None, :] - centres.T[None, :, :]).max(axis=2)
    assert np.all(d.min(axis=1) <= cell / 2 + 1e-9) and np.all(d.min(axis=0) <= cell / 2 + 1e-9)
    flat = np.array([[-3.05, -3.01, 2.0], [0.04, 0.06, 0.0]])  # 2-D: the first two share a cube
    assert cube_centres(cube_keys(flat, 0.1), 0.1, 2) == pytest.approx(np.array([[-3.05, 2.05], [0.05, 0.05]]))
    with pytest.raises(ValueError, match="depth image must be 240×320"):
        depth_points_ned(DEFAULT_CAMERA, np.zeros((10, 10)), pos, q)


def test_that_strided_rays_are_the_full_rays_of_every_strided_pixel():
    cam = CameraConfig()
    full = cam.rays_cam().reshape(3, cam.height_px, cam.width_px)
    np.testing.assert_array_equal(cam.rays_cam(3), full[:, ::3, ::3].reshape(3, -1))


def test_that_cube_memory_keeps_each_cube_with_its_last_sighting_for_memory_s():
    """CubeMemory.add against a dict of key -> last time seen: after every frame the keys are
    the sorted union of those seen within memory_s, each with its latest time, and a cube not
    seen again is forgotten once memory_s has passed (frames 0.1 s apart, seeded keys)."""
    from perception.cubes import CubeMemory

    rng = np.random.default_rng(3)
    mem, ref = CubeMemory(0.35), {}
    for k in range(40):
        t = 0.1 * k
        keys = np.unique(rng.integers(0, 200, rng.integers(0, 30)))
        for key in keys.tolist():
            ref[key] = t
        ref = {key: s for key, s in ref.items() if s >= t - 0.35 - 1e-9}
        out = mem.add(t, keys)
        np.testing.assert_array_equal(out, sorted(ref))
        np.testing.assert_array_equal(mem.seen_s, [ref[key] for key in sorted(ref)])
    assert CubeMemory(0.0).add(1.0, np.array([3, 5])).tolist() == [3, 5]  # no memory: the frame's own
