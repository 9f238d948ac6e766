"""The perception process's derived settings: sub-frame cap and render threads per pacing mode."""
from __future__ import annotations

import pytest

from perception.__main__ import REALTIME_MAX_SUBFRAMES, PerceptionConfig
from perception.subframes import SubframeConfig, subframe_count


def test_that_free_running_caps_the_sub_frames_and_lockstep_keeps_the_training_cap():
    lock, free = PerceptionConfig(lockstep=True), PerceptionConfig(lockstep=False)
    assert lock.head_subframes.max_count == SubframeConfig().max_count == 48
    assert free.head_subframes.max_count == REALTIME_MAX_SUBFRAMES < 48
    assert PerceptionConfig(lockstep=True, max_subframes=5).head_subframes.max_count == 5
    # the cap is what a fast window gets: a flow of 1e5 px/s over one 1/30 s window
    assert subframe_count(free.head_subframes, 1e5, 1 / 30) == REALTIME_MAX_SUBFRAMES
    assert subframe_count(lock.head_subframes, 1e5, 1 / 30) == 48
    assert (lock.threads, free.threads, PerceptionConfig(render_threads=3).threads) == (2, 1, 3)
    assert PerceptionConfig().render_holdoff_ms == 6.0  # free-running default (its comment: measured)
    for bad in (dict(max_subframes=-1), dict(render_threads=-1), dict(render_holdoff_ms=-1.0),
                dict(render_holdoff_ms=40.0)):  # 40 ms: longer than the 1/30 s frame period
        with pytest.raises(ValueError, match=next(iter(bad))):
            PerceptionConfig(**bad)


def test_that_free_running_renders_one_sub_frame_per_span_and_lockstep_plans_them():
    assert PerceptionConfig(lockstep=True).span_n is None  # planned: the training frames
    assert PerceptionConfig(lockstep=False).span_n == 1
    assert PerceptionConfig(lockstep=False, span_subframes=-1).span_n is None
    assert PerceptionConfig(lockstep=True, span_subframes=3).span_n == 3
    with pytest.raises(ValueError, match="span_subframes"):
        PerceptionConfig(span_subframes=-2)


class _Head:
    """Records what the loop asks of the sensor head; every state is due for rendering."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, int, object]] = []

    def _out(self):
        from types import SimpleNamespace

        import numpy as np

        return SimpleNamespace(net_depth=np.zeros((3, 8, 8), np.float32), net_bem=np.zeros((3, 8, 8), np.float32),
                               n_subframes=1)

    def reset(self, scene, st):
        self.calls.append(("reset", st.t_us, None))
        return self._out()

    def window(self, scene, st, n_subframes=None):
        self.calls.append(("window", st.t_us, n_subframes))
        return self._out()

    def advance(self, scene, st, n_subframes=None):
        self.calls.append(("advance", st.t_us, n_subframes))

    def due(self, st) -> bool:
        return True


@pytest.mark.parametrize("lockstep,holdoff_ms", [(False, 0.0), (False, 6.0), (True, 6.0)],
                         ids=["free-running", "free-running-holdoff", "lockstep"])
def test_that_the_loop_renders_states_ahead_but_leaves_the_one_before_each_control_instant(lockstep, holdoff_ms):
    import threading

    from perception.__main__ import _run
    from sitl.msgs import VehicleState

    # 300 Hz states (the SITL's integer µs clock), control instants every 10th
    t = [round(k * 1e6 / 300) for k in range(31)]
    states = [VehicleState(u, (0.0, 0.0, -3.0), (5.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for u in t]
    states.insert(10, states[9])  # the state just before a control instant, repeated
    stop = threading.Event()
    wall = {"s": 0.0}  # a simulated wall clock: each state arrives 1/300 s after the one before

    class _Queue:
        arrival: dict = {}

        def get(self, timeout_s):
            if not states:
                stop.set()
                return None
            wall["s"] += 1 / 300
            return states.pop(0)

    put = []
    head = _Head()
    seq = _run(PerceptionConfig(lockstep=lockstep, network_size_px=8, render_holdoff_ms=holdoff_ms), head, None,
               _Queue(), type("P", (), {"put": lambda self, b: put.append(b)})(), stop, clock=lambda: wall["s"])
    windows = [c for c in head.calls if c[0] in ("reset", "window")]
    assert [c[1] for c in windows] == [t[0], t[10], t[20], t[30]] and seq == 4
    assert len(put) == 4  # one frame per control instant; the repeated state is neither rendered nor republished
    advanced = [c[1] for c in head.calls if c[0] == "advance"]
    if lockstep:
        assert advanced == [] and all(c[2] is None for c in windows[1:])  # planned windows, as in training
    else:
        # every state but the control instants and the one just before each is rendered ahead, one
        # sub-frame each; with the holdoff, not the one 3.3 ms after a frame either (6.7 ms is rendered)
        skipped = (0, 9, 1) if holdoff_ms else (0, 9)
        assert advanced == [u for k, u in enumerate(t) if k % 10 not in skipped]
        assert {c[2] for c in head.calls if c[0] != "reset"} == {1}
