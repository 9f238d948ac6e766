"""The frame history of a student with memory (policy.history): one rule in training and in flight."""
from __future__ import annotations

import numpy as np
import pytest

from policy.history import FrameHistory, lag_indices

S = 4


def _frame(k: int) -> tuple[np.ndarray, np.ndarray]:
    """A (3, S, S) depth and BEM whose every pixel holds the frame number (channels equal)."""
    return np.full((3, S, S), float(k), np.float32), np.full((3, S, S), float(k % 2), np.float32)


def _times_us(ks) -> list[int]:
    return [round(k * 1e6 / 30) for k in ks]  # the 30 Hz grid on an integer microsecond clock


def test_that_without_a_history_the_frame_is_passed_through():
    h = FrameHistory()
    d, b = _frame(7)
    out = h.stack(0, d, b)
    assert out[0] is d and out[1] is b
    assert np.array_equal(lag_indices(np.arange(5) / 30, 1, 0.0), np.arange(5)[:, None])


def test_that_the_channels_hold_the_frame_now_and_half_a_second_and_a_second_ago():
    # 30 Hz, step 0.5 s: channel 1 is 15 frames back, channel 2 is 30; before the flight has
    # lasted that long, its first frame. Frame 40 is dropped (as on a lossy bus): then the
    # newest frame before the lagged instant stands in.
    ks = [k for k in range(70) if k != 40]
    h = FrameHistory(3, 0.5)
    got = {}
    for k, t in zip(ks, _times_us(ks)):
        d, _ = h.stack(t, *_frame(k))
        got[k] = [int(d[c, 0, 0]) for c in range(3)]
        assert np.all(d[:, 1:, :] == d[:, :1, :1])  # whole planes are copied
    assert got[0] == [0, 0, 0] and got[10] == [10, 0, 0] and got[20] == [20, 5, 0]
    assert got[45] == [45, 30, 15] and got[55] == [55, 39, 25] and got[69] == [69, 54, 39]
    assert len(h._kept) <= 32  # only what the longest lag needs is kept
    # the dataset's rule on the same instants (seconds) picks the same frames
    rows = lag_indices(np.array(_times_us(ks)) * 1e-6, 3, 0.5)
    for i, k in enumerate(ks):
        assert [ks[j] for j in rows[i]] == got[k], k


def test_that_a_reset_starts_a_new_flight_and_bad_input_is_refused():
    h = FrameHistory(3, 0.5)
    for k in range(40):
        h.stack(_times_us([k])[0], *_frame(k))
    with pytest.raises(ValueError, match="not after the last one"):
        h.stack(0, *_frame(0))
    h.reset()
    d, _ = h.stack(0, *_frame(100))
    assert [int(d[c, 0, 0]) for c in range(3)] == [100, 100, 100]
    with pytest.raises(ValueError, match="history_frames"):
        FrameHistory(2, 0.5)
    with pytest.raises(ValueError, match="history_step_s"):
        FrameHistory(3, 0.0)
    with pytest.raises(ValueError, match="increase"):
        lag_indices(np.array([0.0, 0.1, 0.1]), 3, 0.5)
    assert lag_indices(np.array([0.0, 0.1, 0.1]), 1, 0.0).ravel().tolist() == [0, 1, 2]  # no history: no check
    with pytest.raises(ValueError, match="3, S, S"):
        FrameHistory(3, 0.5).stack(0, np.zeros((S, S), np.float32), np.zeros((S, S), np.float32))
    # a step of whole frames plus the tolerance puts the cut-off on a frame: refused, not guessed
    with pytest.raises(ValueError, match="cut-off on a sample"):
        lag_indices(np.array(_times_us(range(60))) * 1e-6, 3, 10 / 30 + 1e-3)


def test_that_a_gap_longer_than_the_history_starts_it_again():
    h = FrameHistory(3, 0.5)
    for k in range(40):
        h.stack(_times_us([k])[0], *_frame(k))
    d, _ = h.stack(_times_us([80])[0], *_frame(80))  # 40 frames (1.33 s) missed: older than the history
    assert [int(d[c, 0, 0]) for c in range(3)] == [80, 80, 80]
    d, _ = h.stack(_times_us([100])[0], *_frame(100))  # 20 frames missed: within the history
    assert [int(d[c, 0, 0]) for c in range(3)] == [100, 80, 80]


def test_that_training_samples_take_their_earlier_frames_from_their_own_flight():
    torch = pytest.importorskip("torch")
    from policy.train import InMemorySamples

    def shard(first: int, n: int) -> dict:
        k = np.arange(n)
        return {"depth": (first + k)[:, None, None].repeat(S, 1).repeat(S, 2).astype(np.float16),
                "bem": np.zeros((n, S, S), np.uint8), "state": np.zeros((n, 10), np.float32),
                "label": np.zeros((n, 2), np.float32), "obstacles": np.zeros((n, 8, 5), np.float32),
                "meta": np.column_stack([k / 30, k * 0.1, 0 * k, 5 + 0 * k]).astype(np.float32)}

    data = InMemorySamples({"a": shard(0, 40), "b": shard(1000, 40)}, 10, 3, 0.5)
    d, *_ = data.batch(np.array([0, 20, 39, 40, 55, 79]), None, torch.device("cpu"))
    assert d.shape == (6, 3, S, S)
    assert d[:, :, 0, 0].tolist() == [[0, 0, 0], [20, 5, 0], [39, 24, 9], [1000, 1000, 1000],
                                      [1015, 1000, 1000], [1039, 1024, 1009]]
    one = InMemorySamples({"a": shard(0, 40)}, 10)
    d1, *_ = one.batch(np.array([20]), None, torch.device("cpu"))
    assert d1.shape == (1, 3, S, S) and d1[0, :, 0, 0].tolist() == [20, 20, 20]


def test_that_an_exported_model_carries_its_history_to_the_runtime(tmp_path):
    import json

    import onnx

    from policy.export import export_onnx
    from policy.model import StudentConfig, StudentNet
    from policy.runtime import ModelFileError, OnnxPolicyRuntime

    cfg = StudentConfig(variant="depth_only", image_size_px=32, history_frames=3, history_step_s=0.5)
    rt = OnnxPolicyRuntime(export_onnx(StudentNet(cfg), tmp_path / "h.onnx"))
    h = rt.new_history()
    assert (rt.history_frames, rt.history_step_s, h.frames, h.step_s) == (3, 0.5, 3, 0.5)
    d = np.zeros((3, 32, 32), np.float32)
    for k in range(3):
        dd, bb = h.stack(_times_us([k])[0], d + k, d)
        assert rt.predict(dd, bb, np.zeros(rt.state_dim, np.float32)).shape == (2,)
    plain = OnnxPolicyRuntime(export_onnx(StudentNet(StudentConfig(variant="depth_only", image_size_px=32)), tmp_path / "p.onnx"))
    assert (plain.history_frames, plain.new_history().frames) == (1, 1)
    # a model file whose metadata asks for an impossible history is refused, naming it
    m = onnx.load(str(tmp_path / "h.onnx"))
    for p in m.metadata_props:
        if p.key == "fusionfly.preprocessing":
            p.value = json.dumps({**json.loads(p.value), "history_frames": 2})
    onnx.save(m, str(tmp_path / "bad.onnx"))
    with pytest.raises(ModelFileError, match="frame history"):
        OnnxPolicyRuntime(tmp_path / "bad.onnx")


def test_that_the_runner_student_flies_on_stacked_frames(tmp_path):
    # StudentPolicy (the in-process runner's and DAgger's student) stacks its frames with the
    # model's history and starts a new history at each flight's reset
    from types import SimpleNamespace

    from perception.camera import DEFAULT_CAMERA
    from policy.export import export_onnx
    from policy.interface import Observation
    from policy.model import StudentConfig, StudentNet
    from policy.runtime import OnnxPolicyRuntime
    from policy.student import StudentPolicy
    from sitl.msgs import VehicleState

    cfg = StudentConfig(variant="depth_only", image_size_px=32, history_frames=3, history_step_s=0.5)
    pol = StudentPolicy(OnnxPolicyRuntime(export_onnx(StudentNet(cfg), tmp_path / "h.onnx")))
    seen = []
    real = pol.runtime.velocity_command
    pol.runtime.velocity_command = lambda d, b, st, v: (seen.append(d[:, 0, 0].tolist()), real(d, b, st, v))[1]
    st = VehicleState(0, (0.0, 0.0, -3.0), (5.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for flight in range(2):
        pol.reset(None, 5.0)
        for k in range(20):
            t_us = _times_us([k])[0]
            frame = SimpleNamespace(t_us=t_us, net_depth=np.full((3, 32, 32), k / 64 + flight / 2, np.float32),
                                    net_bem=np.zeros((3, 32, 32), np.float32),
                                    depth_m=np.zeros((DEFAULT_CAMERA.height_px, DEFAULT_CAMERA.width_px), np.float32))
            obs = Observation(t_us * 1e-6, t_us * 1e-6, st, 5.0, 60.0, 3.0, frame=frame)
            assert np.isfinite(pol.act(obs).vel_ned_m_s[:2]).all()
    want = lambda k, f: [a / 64 + f / 2 for a in (k, max(k - 15, 0), max(k - 30, 0))]  # noqa: E731
    assert seen[0] == want(0, 0) and seen[19] == want(19, 0)
    assert seen[20] == want(0, 1) and seen[39] == want(19, 1)  # the second flight starts afresh
