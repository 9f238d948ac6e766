"""Event synthesis, BEM and network input (issue 3 acceptance: events)."""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from perception.bem import bem_from_counts, bem_from_events, network_input
from perception.camera import CameraConfig
from perception.events import EVENT_DTYPE, EventConfig, EventSimulator, log_intensity, reference_step, to_tonic
from perception.sensor_head import SensorHead, SensorHeadConfig
from perception.subframes import SubframeConfig, flow_bound_px_s, interpolate_pose, subframe_count
from sitl.frames import euler_to_quat
from sitl.msgs import VehicleState
from sitl.world import generate_scene

C = 0.2


def _ramp_events(k: int, n_frames: int, c: float = C, t_end_us: float = 1e6, l0: float = -1.0) -> np.ndarray:
    sim = EventSimulator(EventConfig(c, c), 1, 1)
    rise = (k + 0.5) * c
    ts = np.linspace(0.0, t_end_us, n_frames + 1)
    sim.reset_log(np.array([[l0]]), 0.0)
    out = [sim.step_log(np.array([[l0 + rise * t / t_end_us]]), t) for t in ts[1:]]
    return np.concatenate(out)


@pytest.mark.parametrize("k", [0, 1, 5, 12])
@pytest.mark.parametrize("n_frames", [1, 7, 50])
def test_that_a_ramp_of_k_and_a_half_thresholds_gives_k_events_at_the_analytic_times(k, n_frames):
    ev = _ramp_events(k, n_frames)
    slope_per_us = (k + 0.5) * C / 1e6
    assert len(ev) == k
    assert np.all(ev["p"] == 1)
    np.testing.assert_allclose(ev["t"], [j * C / slope_per_us for j in range(1, k + 1)], rtol=0, atol=1.0)


def test_that_a_falling_ramp_gives_negative_events_through_gray_frames():
    sim = EventSimulator(EventConfig(0.3, 0.25), 1, 1)
    i0 = 200.0
    l0 = math.log(1e-3 + i0 / 255)
    sim.reset(np.array([[i0]]), 0.0)
    lt = l0 - 3.5 * 0.25  # falls by 3.5 C-
    ev = sim.step(np.array([[255 * (math.exp(lt) - 1e-3)]]), 1000.0)
    assert list(ev["p"]) == [-1, -1, -1]
    np.testing.assert_allclose(ev["t"], [1000.0 * j / 3.5 for j in (1, 2, 3)], atol=1e-6)


def _random_video(rng, n, h, w):
    return [rng.uniform(0, 255, (h, w)) for _ in range(n)]


def test_that_splitting_the_signal_into_more_frames_changes_nothing():
    rng = np.random.default_rng(4)
    h, w = 10, 12
    logs = [log_intensity(f) for f in _random_video(rng, 12, h, w)]
    ts = np.arange(12) * 1000.0
    coarse = EventSimulator(EventConfig(0.15, 0.25), h, w)
    fine = EventSimulator(EventConfig(0.15, 0.25), h, w)
    coarse.reset_log(logs[0], 0.0)
    fine.reset_log(logs[0], 0.0)
    ev_c, ev_f = [], []
    for i in range(1, 12):
        ev_c.append(coarse.step_log(logs[i], ts[i]))
        for s in (0.25, 0.5, 0.8, 1.0):  # virtual frames on the linear segment
            ev_f.append(fine.step_log(logs[i - 1] + s * (logs[i] - logs[i - 1]), ts[i - 1] + s * 1000.0))
    a, b = np.concatenate(ev_c), np.concatenate(ev_f)
    key = lambda e: np.lexsort((e["t"], e["x"], e["y"]))  # noqa: E731
    a, b = a[key(a)], b[key(b)]
    assert len(a) == len(b) > 1000
    assert np.array_equal(a["x"], b["x"]) and np.array_equal(a["y"], b["y"]) and np.array_equal(a["p"], b["p"])
    np.testing.assert_allclose(a["t"], b["t"], rtol=0, atol=1e-6)


@pytest.mark.parametrize("cfg", [
    EventConfig(0.15, 0.25),
    EventConfig(0.2, 0.3, threshold_sigma=0.03, refractory_us=400.0, seed=7),
])
def test_that_the_vectorised_simulator_matches_the_scalar_loop_event_for_event(cfg):
    rng = np.random.default_rng(5)
    h, w = 9, 11
    frames = _random_video(rng, 25, h, w)
    sim = EventSimulator(cfg, h, w)
    sim.reset(frames[0], 0.0)
    ref, last, last_ev = sim.ref.copy(), sim.last_log.copy(), np.full(h * w, -np.inf)
    total = 0
    for i, f in enumerate(frames[1:], 1):
        t0, t1 = (i - 1) * 700.0, i * 700.0
        lg = log_intensity(f)
        got = sim.step_log(lg, t1)  # the exact path (gray frames: test_render_kernels.py)
        want = reference_step(ref, last, last_ev, sim.c_pos, sim.c_neg, lg, t0, t1, cfg.refractory_us)
        last = lg.reshape(-1).copy()
        assert [(int(e["x"]), int(e["y"]), float(e["t"]), int(e["p"])) for e in got] == want
        assert np.array_equal(sim.ref, ref)
        total += len(want)
    assert total > 500


def test_that_events_are_a_standard_structured_array():
    sim = EventSimulator(EventConfig(), 4, 5)
    sim.reset(np.full((4, 5), 50.0), 0.0)
    frame = np.full((4, 5), 50.0)
    frame[2, 3] = 120.0
    ev = sim.step(frame, 10.0)
    assert ev.dtype == EVENT_DTYPE and ev.dtype.names == ("x", "y", "t", "p")
    assert set(zip(ev["x"], ev["y"])) == {(3, 2)} and np.all(np.diff(ev["t"]) >= 0)
    tn = to_tonic(ev)
    assert tn["p"].tolist() == [1] * len(ev) and tn["t"].dtype == np.int64
    with pytest.raises(ValueError, match="not after the previous frame"):
        sim.step(frame, 10.0)
    with pytest.raises(ValueError, match="frame shape"):
        sim.step(np.zeros((3, 3)), 20.0)


def test_that_threshold_mismatch_is_a_fixed_seeded_pattern():
    a = EventSimulator(EventConfig(threshold_sigma=0.05, seed=3), 20, 20)
    b = EventSimulator(EventConfig(threshold_sigma=0.05, seed=3), 20, 20)
    c = EventSimulator(EventConfig(threshold_sigma=0.05, seed=4), 20, 20)
    assert np.array_equal(a.c_pos, b.c_pos) and not np.array_equal(a.c_pos, c.c_pos)
    assert a.c_pos.min() >= 0.01 and abs(a.c_pos.mean() - 0.2) < 0.02


def test_that_plus_then_minus_inside_one_window_gives_bem_zero():
    sim = EventSimulator(EventConfig(C, C), 1, 2)
    sim.reset_log(np.array([[0.0, 0.0]]), 0.0)
    e1 = sim.step_log(np.array([[1.5 * C, 1.5 * C]]), 100.0)  # +1 on both pixels
    e2 = sim.step_log(np.array([[-0.1 * C, 1.5 * C]]), 200.0)  # pixel 0 falls back: -1
    ev = np.concatenate([e1, e2])
    assert ev[ev["x"] == 0]["p"].tolist() == [1, -1]
    assert bem_from_events(ev, 1, 2).tolist() == [[0, 1]]
    assert bem_from_counts(sim.pop_net_counts()).tolist() == [[0, 1]]
    # Window (100, 200]: only the -1 of pixel 0.
    assert bem_from_events(ev, 1, 2, t_start_us=100.0, t_end_us=200.0).tolist() == [[1, 0]]


def test_that_refractory_dropped_events_still_move_the_reference():
    sim = EventSimulator(EventConfig(C, C, refractory_us=1e9), 1, 1)
    sim.reset_log(np.array([[0.0]]), 0.0)
    ev = sim.step_log(np.array([[2.5 * C]]), 1000.0)  # two crossings, the second is refractory
    assert len(ev) == 1 and ev["t"][0] == pytest.approx(400.0)
    assert sim.ref[0] == pytest.approx(2 * C)  # moved past the dropped crossing
    ev = sim.step_log(np.array([[3.2 * C]]), 2000.0)  # crosses 3C: dropped again, ref follows
    assert len(ev) == 0 and sim.ref[0] == pytest.approx(3 * C)
    assert sim.pop_net_counts().tolist() == [[1]]  # BEM counts emitted events only


def test_that_the_count_only_path_gives_the_same_bem_as_the_events():
    rng = np.random.default_rng(8)
    frames = _random_video(rng, 10, 8, 8)
    a, b = EventSimulator(EventConfig(0.2, 0.3), 8, 8), EventSimulator(EventConfig(0.2, 0.3), 8, 8)
    a.reset(frames[0], 0.0)
    b.reset(frames[0], 0.0)
    evs = [a.step(f, 10.0 * i) for i, f in enumerate(frames[1:], 1)]
    for i, f in enumerate(frames[1:], 1):
        assert b.step(f, 10.0 * i, events=False) is None
    assert np.array_equal(bem_from_events(np.concatenate(evs), 8, 8), bem_from_counts(b.pop_net_counts()))


def test_that_network_input_is_3x224x224_normalised_by_the_clip_range():
    depth = np.full((240, 320), 10.0, np.float32)
    depth[:, :10] = 0.1
    depth[:, -10:] = 50.0
    bem = np.zeros((240, 320), np.uint8)
    bem[100:140, 150:170] = 1
    d, b = network_input(depth, bem)
    assert d.shape == b.shape == (3, 224, 224) and d.dtype == b.dtype == np.float32
    assert d[0, 112, 112] == pytest.approx((10.0 - 0.1) / 19.9, abs=1e-6)
    assert d[1, 5, 0] == pytest.approx(0.0, abs=1e-6) and d[2, 5, -1] == pytest.approx(1.0, abs=1e-6)
    assert np.array_equal(d[0], d[1]) and np.array_equal(b[0], b[2])
    assert set(np.unique(b).tolist()) == {0.0, 1.0}
    assert abs(b[0].mean() - bem.mean()) < 0.002
    with pytest.raises(ValueError, match="2-D images"):
        network_input(np.zeros((2, 2, 2)), bem)


def test_that_network_input_reads_nan_as_far_and_clips_infinities_and_keeps_the_callers_depth():
    depth = np.full((240, 320), 5.0, np.float32)
    depth[:120, :160], depth[:120, 160:], depth[120:, :160] = np.nan, np.inf, -np.inf
    kept = depth.copy()
    d, _ = network_input(depth, np.zeros((240, 320), np.uint8), depth_min_m=0.1, depth_max_m=20.0, size_px=32)
    assert np.all(d[:, :16, :16] == 1.0) and np.all(d[:, :16, 16:] == 1.0)  # NaN and +inf: as far as the clip
    assert np.allclose(d[:, 16:, :16], 0.0, atol=1e-6)  # -inf: the near bound
    assert np.allclose(d[:, 16:, 16:], (5.0 - 0.1) / 19.9, atol=1e-6)
    assert np.array_equal(depth, kept, equal_nan=True)


def test_that_subframes_bound_the_pixel_motion():
    cam = CameraConfig()
    # Pure pan at 1 rad/s: the image centre moves f px/s, the corners more; the bound covers it.
    flow = flow_bound_px_s(cam, (0, 0, 0), (0, 1.0, 0), min_depth_m=5.0)
    assert flow >= cam.fx_px
    cfg = SubframeConfig(max_px_per_subframe=2.0, max_count=1000)
    n = subframe_count(cfg, flow, 1 / 30)
    assert n * 2.0 >= flow / 30 and (n - 1) * 2.0 < flow / 30
    assert subframe_count(SubframeConfig(mode="fixed", fixed_count=5), flow, 1 / 30) == 5
    # the cap is per control window (1/30 s) of span: 4 per window, 120 over 1 s, 2 over 1/60 s
    assert subframe_count(SubframeConfig(max_count=4), 1e6, 1 / 30) == 4
    assert subframe_count(SubframeConfig(max_count=4), 1e6, 1.0) == 120
    assert subframe_count(SubframeConfig(max_count=4), 1e6, 1 / 60) == 2
    assert subframe_count(SubframeConfig(max_count=4), 1e6, 1e-4) == 1  # min_count
    # Forward flight at 10 m/s towards a wall at 5 m: corner flow = f·ρ·v/Z.
    rho = math.hypot(cam.cx_px, cam.cy_px) / cam.fx_px
    flow = flow_bound_px_s(cam, (0, 0, 10.0), (0, 0, 0), depth_m=np.full((240, 320), 5.0))
    assert flow == pytest.approx(cam.fx_px * rho * 10 / 5, rel=0.02)
    with pytest.raises(ValueError, match="subframe mode"):
        SubframeConfig(mode="sometimes")


def test_that_pose_interpolation_is_exact_for_constant_velocity():
    q0, q1 = euler_to_quat(0, 0, 0.0), euler_to_quat(0, 0, 0.4)
    p, q = interpolate_pose((0, 0, -2), (3, 0, 0), q0, (0.3, 0, -2), (3, 0, 0), q1, 0.1, 0.5)
    np.testing.assert_allclose(p, [0.15, 0, -2], atol=1e-12)
    np.testing.assert_allclose(q, euler_to_quat(0, 0, 0.2), atol=1e-12)


def test_that_the_sensor_head_is_deterministic_and_windows_events():
    scene = generate_scene("static", 2)
    q = euler_to_quat(0, 0, 0)
    cfg = SensorHeadConfig(camera=CameraConfig(96, 72), subframes=SubframeConfig(max_px_per_subframe=2.0))

    def state(t_us):
        return VehicleState(t_us=t_us, pos_ned_m=(2.0 + 10 * t_us * 1e-6, 4.0, -3.0), vel_ned_m_s=(10.0, 0, 0),
                            q_frd_to_ned=q, rates_frd_rad_s=(0, 0, 0))

    outs = []
    for _ in range(2):
        head = SensorHead(cfg)
        head.reset(scene, state(0))
        outs.append([head.window(scene, state(k * 33_333), keep_events=True) for k in range(1, 4)])
    for a, b in zip(*outs):
        assert np.array_equal(a.bem, b.bem) and np.array_equal(a.net_depth, b.net_depth)
        assert a.n_subframes >= 2 and a.net_bem.shape == (3, 224, 224)
        assert np.array_equal(a.bem, bem_from_events(a.events, 72, 96))
        assert a.bem.any()


def test_that_render_threads_give_the_same_frames_and_events_as_one_thread():
    # the pool threads and the calling thread share the sub-frames by demand; the event model
    # consumes the sub-frames in order, so any thread count must give bit-identical windows (and
    # spans of 1 and of many sub-frames, the window's own frame a fresh array that later
    # windows leave alone: the comparison runs after all three)
    scene = generate_scene("mixed", 3)
    q0, q1 = euler_to_quat(0, 0, 0.0), euler_to_quat(0, 0, 0.3)

    def state(t_us, q):
        return VehicleState(t_us=t_us, pos_ned_m=(2.0 + 12 * t_us * 1e-6, 1.0, -3.0), vel_ned_m_s=(12.0, 0, 0),
                            q_frd_to_ned=q, rates_frd_rad_s=(0, 0, 0))

    outs = []
    for threads in (1, 2, 3):
        head = SensorHead(SensorHeadConfig(camera=CameraConfig(96, 72), render_threads=threads))
        head.reset(scene, state(0, q0))
        seq = [head.window(scene, state(33_333, q1), keep_events=True, n_subframes=11)]
        head.advance(scene, state(50_000, q0), keep_events=True, n_subframes=5)
        seq.append(head.window(scene, state(66_667, q1), keep_events=True))
        seq.append(head.window(scene, state(100_000, q1), keep_events=True, n_subframes=1))
        head.close()
        outs.append(seq)
    for other in outs[1:]:
        for a, b in zip(outs[0], other):
            assert a.n_subframes == b.n_subframes
            for name in ("bem", "net_depth", "net_bem", "gray", "depth_m", "events"):
                assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert outs[0][0].n_subframes == 11 and outs[0][1].n_subframes >= 6 and outs[0][0].bem.any()
    with pytest.raises(ValueError, match="render_threads"):
        SensorHeadConfig(render_threads=0)


def test_that_advancing_through_intermediate_states_gives_the_window_of_the_whole_span():
    # Constant velocity: the Hermite sub-frame poses are exact, so rendering the span to an
    # intermediate state first (advance) and the rest at the control instant (window) renders
    # the same sub-frame instants as one window over the whole span: same BEM, same events.
    scene = generate_scene("static", 2)
    q = euler_to_quat(0, 0, 0)
    cfg = SensorHeadConfig(camera=CameraConfig(96, 72))

    def state(t_us):
        return VehicleState(t_us=t_us, pos_ned_m=(2.0 + 10 * t_us * 1e-6, 4.0, -3.0), vel_ned_m_s=(10.0, 0, 0),
                            q_frd_to_ned=q, rates_frd_rad_s=(0, 0, 0))

    whole, split = SensorHead(cfg), SensorHead(cfg)
    for h in (whole, split):
        h.reset(scene, state(0))
    a = whole.window(scene, state(40_000), keep_events=True, n_subframes=8)
    assert split.advance(scene, state(20_000), keep_events=True, n_subframes=4) == 4
    b = split.window(scene, state(40_000), keep_events=True, n_subframes=4)
    assert a.n_subframes == b.n_subframes == 8
    assert a.bem.any() and np.array_equal(a.bem, b.bem)
    assert np.array_equal(a.events[["x", "y", "p"]], b.events[["x", "y", "p"]])
    np.testing.assert_allclose(a.events["t"], b.events["t"], rtol=0, atol=1e-6)
    # and advance() itself: pending sub-frames are counted into the next window
    h = SensorHead(cfg)
    h.reset(scene, state(0))
    n1 = h.advance(scene, state(10_000))
    out = h.window(scene, state(33_333))
    assert n1 >= 1 and out.n_subframes > n1


def test_that_a_state_too_close_to_the_last_rendered_one_is_skipped_by_advance():
    scene = generate_scene("static", 2)
    head = SensorHead(SensorHeadConfig(camera=CameraConfig(96, 72)))
    q = euler_to_quat(0, 0, 0)

    def state(t_us, v):
        return VehicleState(t_us=t_us, pos_ned_m=(2.0 + v * t_us * 1e-6, 4.0, -3.0), vel_ned_m_s=(v, 0, 0),
                            q_frd_to_ned=q, rates_frd_rad_s=(0, 0, 0))

    head.reset(scene, state(0, 0.01))
    assert not head.due(state(1_000, 0.01)) and head.advance(scene, state(1_000, 0.01)) == 0  # 10 µm of motion
    out = head.window(scene, state(33_333, 0.01))  # the window still ends at the control instant
    assert out.n_subframes == 1 and out.t_us == 33_333
    head.reset(scene, state(0, 15.0))
    assert head.due(state(10_000, 15.0)) and head.advance(scene, state(10_000, 15.0)) >= 1


def test_that_the_frame_share_keeps_its_slots_and_raises_a_render_threads_error():
    from perception.sensor_head import _FrameShare

    share = _FrameShare(6, 3)
    assert [share.take(wait=False) for _ in range(4)] == [0, 1, 2, None]  # 3 slots: frames 0-2 in flight
    share.put(1, "f1")
    assert share.ready(1) and not share.ready(0)
    share.consumed(0)  # frame 0's slot is free again: frame 3 may render into it
    assert share.take(wait=False) == 3 and share.take(wait=False) is None
    share.fail(1, ValueError("boom"))
    assert share.take(wait=True) is None  # a failed span takes no more frames
    with pytest.raises(RuntimeError, match="sub-frame 1") as err:
        share.wait_for(2)
    assert isinstance(err.value.__cause__, ValueError)
    share.stop()
    assert share.take(wait=True) is None  # stopped: a waiting render thread is let go


def test_that_a_failing_render_thread_fails_the_window_instead_of_hanging_it():
    # the calling thread's first render waits until a pool thread has failed, so the error is
    # certain to reach a frame the event model needs; the head must raise it and join the pool
    scene = generate_scene("static", 3)
    head = SensorHead(SensorHeadConfig(camera=CameraConfig(96, 72), render_threads=2))
    st = lambda t_us: VehicleState(t_us=t_us, pos_ned_m=(2.0 + 5 * t_us * 1e-6, 0.0, -2.0), vel_ned_m_s=(5.0, 0, 0),
                                   q_frd_to_ned=(1.0, 0, 0, 0), rates_frd_rad_s=(0, 0, 0))
    head.reset(scene, st(0))
    render, failed = head.renderer.render, threading.Event()

    def flaky(*a, **k):
        if threading.current_thread() is threading.main_thread():
            assert failed.wait(10.0), "no pool thread rendered"
            return render(*a, **k)
        failed.set()
        raise MemoryError("render thread out of memory")

    head.renderer.render = flaky
    with pytest.raises(RuntimeError, match="render thread failed") as err:
        head.window(scene, st(33_333), n_subframes=8)
    assert isinstance(err.value.__cause__, MemoryError)
    head.close()
