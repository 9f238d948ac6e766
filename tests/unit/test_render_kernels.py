"""The numba kernels against the numpy reference implementations (issue 3: speed, kept exact)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from perception.camera import CameraConfig, camera_pose
from perception.event_kernels import sort_events
from perception.events import EVENT_DTYPE, EventConfig, EventSimulator, log_intensity
from perception.render import Renderer
from sitl.frames import euler_to_quat
from sitl.world import Scene, StaticSpheres, generate_scene


@pytest.mark.parametrize("kind", ["static", "forest", "mixed"])
def test_that_the_numba_renderer_matches_the_numpy_reference(kind):
    # Fixture
    cam = CameraConfig(120, 90)
    scene = generate_scene(kind, 11)
    fast, ref = Renderer(cam), Renderer(cam, backend="numpy")
    rng = np.random.default_rng(3)
    n_flip = 0
    for _ in range(10):
        pos = (rng.uniform(0, 60), rng.uniform(-9, 9), -rng.uniform(0.3, 9.5))
        q = euler_to_quat(rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(-math.pi, math.pi))
        # Test
        a, b = fast.render(scene, pos, q, 1.5), ref.render(scene, pos, q, 1.5)
        # Assert: the same object everywhere but a few grazing silhouette pixels, the same
        # depth and gray to float32 rounding elsewhere.
        same = a.object_id == b.object_id
        n_flip += int((~same).sum())
        assert np.abs(a.depth_m - b.depth_m)[same].max() <= 1e-4
        assert np.abs(a.gray - b.gray)[same].max() <= 0.05
    assert n_flip <= 10


def test_that_rendering_into_a_kept_buffer_gives_the_same_frame():
    scene = generate_scene("static", 4)
    r = Renderer(CameraConfig(64, 48))
    buf = r.new_frame()
    for x in (5.0, 9.0):
        fresh = r.render(scene, (x, 0.5, -2.0), (1, 0, 0, 0), 0.0)
        kept = r.render(scene, (x, 0.5, -2.0), (1, 0, 0, 0), 0.0, out=buf)
        assert kept is buf
        assert np.array_equal(fresh.depth_m, kept.depth_m) and np.array_equal(fresh.gray, kept.gray)
        assert np.array_equal(fresh.object_id, kept.object_id)
    with pytest.raises(ValueError, match="out frame shape"):
        Renderer(CameraConfig(32, 24)).render(scene, (5, 0, -2), (1, 0, 0, 0), 0.0, out=buf)
    with pytest.raises(ValueError, match="backend"):
        Renderer(backend="opengl")


def test_that_a_camera_inside_a_sphere_or_beside_it_is_handled_like_the_reference():
    cam = CameraConfig(81, 61)
    scene = Scene(kind="t", static=StaticSpheres([[10.0, 0.0, -3.0], [10.3, 1.2, -3.0], [10.0, -0.4, -3.0]],
                                                 [0.5, 1.0, 0.2]))
    for pos in [(9.9, 0.0, -3.0), (9.9, 0.6, -3.0), (9.0, 0.0, -3.0)]:
        pose = camera_pose(cam, pos, (1, 0, 0, 0))
        snap = scene.obstacles_at(0.0)
        a = Renderer(cam).render_snapshot(snap, pose)
        b = Renderer(cam, backend="numpy").render_snapshot(snap, pose)
        assert np.count_nonzero(a.object_id != b.object_id) <= 3
        assert np.count_nonzero(np.abs(a.depth_m - b.depth_m) > 1e-3) <= 3


@pytest.mark.parametrize("cfg", [EventConfig(0.15, 0.25), EventConfig(0.2, 0.3, threshold_sigma=0.03, refractory_us=400.0, seed=7)])
def test_that_the_numba_event_kernel_matches_the_numpy_reference_event_for_event(cfg):
    rng = np.random.default_rng(9)
    h, w = 14, 17
    frames = [rng.uniform(0, 255, (h, w)) for _ in range(20)]
    a, b = EventSimulator(cfg, h, w), EventSimulator(cfg, h, w, backend="numpy")
    g = EventSimulator(cfg, h, w)  # numba, from gray frames (libm logarithm)
    for sim in (a, b, g):
        sim.reset(frames[0], 0.0)
    total = 0
    for i, f in enumerate(frames[1:], 1):
        lg = log_intensity(f)
        ea, eb, eg = a.step_log(lg, 500.0 * i), b.step_log(lg, 500.0 * i), g.step(f, 500.0 * i)
        assert ea.tobytes() == eb.tobytes()  # same log frames: bit for bit
        assert np.array_equal(a.ref, b.ref)
        # gray frames: the same events; only the last bit of a logarithm may differ
        assert np.array_equal(eg[["x", "y", "p"]], ea[["x", "y", "p"]])
        np.testing.assert_allclose(eg["t"], ea["t"], rtol=0, atol=1e-6)
        np.testing.assert_allclose(g.ref, a.ref, rtol=0, atol=1e-12)
        total += len(ea)
    assert total > 500
    na = a.pop_net_counts()
    assert np.array_equal(na, b.pop_net_counts()) and np.array_equal(na, g.pop_net_counts())


def test_that_the_time_sort_is_a_stable_sort_by_time():
    rng = np.random.default_rng(4)
    n = 5000
    ev = np.empty(n, EVENT_DTYPE)
    ev["t"] = 100.0 + np.round(rng.uniform(0, 50, n), 1)  # many exact ties
    ev["t"][::97] = 100.0  # events at the step's edges
    ev["t"][::89] = 150.0
    ev["x"], ev["y"] = np.arange(n) % 300, np.arange(n) // 300
    ev["p"] = rng.choice(np.array([-1, 1], np.int8), n)
    got = sort_events(ev, 100.0, 50.0)
    assert got.tobytes() == ev[np.argsort(ev["t"], kind="stable")].tobytes()


@pytest.mark.parametrize("cfg", [EventConfig(), EventConfig(0.15, 0.25, threshold_sigma=0.03, seed=3)])
def test_that_the_one_level_shortcut_of_the_count_path_counts_exactly(cfg):
    # Sub-level steps of a smooth signal: most fired pixels cross exactly one level, which the
    # count path decides in the intensity domain (no logarithm); big jumps and near-threshold
    # values take the exact log-domain count. Both must give the reference's counts and levels.
    rng = np.random.default_rng(6)
    h, w = 30, 40
    phase = rng.uniform(0, 2 * np.pi, (h, w))
    amp = rng.uniform(0.05, 1.2, (h, w))  # up to ~6 levels per swing
    frames = [(120.0 * np.exp(amp * np.sin(phase + 0.35 * i))).astype(np.float32) for i in range(80)]
    frames[40] = frames[40] * np.float32(3.0)  # one big jump: several levels at once
    fast, ref = EventSimulator(cfg, h, w), EventSimulator(cfg, h, w, backend="numpy")
    fast.reset(frames[0], 0.0)
    ref.reset(frames[0], 0.0)
    fired = 0
    for i, f in enumerate(frames[1:], 1):
        fast.step(f, 10.0 * i, events=False)
        ref.step(f, 10.0 * i, events=False)
        fired += fast.fired
        assert np.array_equal(fast.net_counts, ref.net_counts), i
        np.testing.assert_allclose(fast.ref, ref.ref, rtol=0, atol=1e-12)
    assert fired > 20 * h * w  # the shortcut was exercised on many pixels


def test_that_the_gray_count_path_gives_the_counts_of_the_log_event_path():
    # A slowly drifting textured video: most pixels stay inside their thresholds.
    rng = np.random.default_rng(2)
    h, w = 40, 50
    base = rng.uniform(20, 230, (h, w)).astype(np.float32)
    fast, ref = EventSimulator(EventConfig(), h, w), EventSimulator(EventConfig(), h, w, backend="numpy")
    fast.reset(base, 0.0)
    ref.reset(base, 0.0)
    for i in range(1, 30):
        frame = (base * (1.0 + 0.4 * np.sin(0.3 * i + np.arange(w) / 7.0))).astype(np.float32)
        assert fast.step(frame, 100.0 * i, events=False) is None
        ref.step(frame, 100.0 * i, events=False)
        assert 0 <= fast.fired < h * w
    assert np.array_equal(fast.pop_net_counts(), ref.pop_net_counts())
    np.testing.assert_allclose(fast.ref, ref.ref, rtol=0, atol=1e-12)
    # Switching to the event path afterwards uses the last gray frame as its previous frame.
    np.testing.assert_allclose(fast.last_log, log_intensity(frame).reshape(-1), rtol=0, atol=1e-12)
