"""Frame history: a student with memory sees its last frames in the three input channels.

The paper's student sees one frame: each single-channel network image (depth, BEM) is repeated
to the three channels of the MobileNet stem (``perception.bem.network_input``). A student with
``history_frames = 3`` (``policy.model.StudentConfig``) gets instead, in channels 0, 1, 2, the
frame now, the frame ``history_step_s`` ago and the frame ``2 · history_step_s`` ago, for depth
and BEM alike. The network is unchanged; only what the channels hold differs.

Why (not in the paper): the expert's successes in sphere scenes rest on obstacles that have
left the camera's view, mostly the sphere being passed. The view-limited expert that forgets
them reaches the goal in about half as many flights, and one that remembers what it saw in the
last second recovers nearly all of them (policy/experts/README.md, "View-limited expert").

One rule picks the frames, in training and in flight alike: for lag ``c · step``, the newest
frame captured no later than ``t − c · step`` (within ``TOLERANCE_S``, for the integer
microsecond clock); before the flight has lasted that long, its first frame. In the dataset a
flight is one shard (its first sample is the first decision); in flight the history starts
when it is reset (the runner's flight; the companion's switch to flying the policy) and starts
again by itself after a gap longer than the longest lag. Choose ``history_step_s`` a whole
number of control periods (0.5 s = 15 frames at 30 Hz): a step of k periods plus the tolerance
would put the cut-off on a frame, where the dataset's float32 times and the flight's integer
microseconds could pick different frames, so :func:`lag_indices` refuses a step whose cut-off
falls within ``EDGE_S`` of a sample.
This module imports numpy only (the companion computer loads it).
"""
from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["HISTORY_FRAMES", "TOLERANCE_S", "EDGE_S", "check_history", "lag_indices", "FrameHistory"]

HISTORY_FRAMES = (1, 3)  # 1: the paper (one frame repeated); 3: now and two earlier frames
TOLERANCE_S = 1e-3
EDGE_S = 3e-4  # a cut-off nearer than this to a sample time is ambiguous (float32 times at 60 s: ~4 µs)


def check_history(frames: int, step_s: float) -> None:
    """ValueError unless (frames, step_s) is a history this module can build."""
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames not in HISTORY_FRAMES:
        raise ValueError(f"history_frames must be one of {HISTORY_FRAMES}, got {frames}")
    if frames > 1 and not step_s > 0:
        raise ValueError(f"history_step_s must be > 0 with a history, got {step_s}")


def lag_indices(t_s: np.ndarray, frames: int, step_s: float) -> np.ndarray:
    """(N, frames) int64 indices into one flight's samples (times ``t_s``, increasing): column
    c is the sample that channel c of sample i shows (column 0 is i itself)."""
    check_history(frames, step_s)
    cols = [np.arange(len(t_s))]
    if frames == 1:
        return cols[0][:, None].astype(np.int64)
    t = np.asarray(t_s, dtype=np.float64)
    if np.any(np.diff(t) <= 0):
        raise ValueError("sample times of a flight must increase")
    for c in range(1, frames):
        cut = t - c * step_s + TOLERANCE_S
        j = np.searchsorted(t, cut, side="right")
        near = np.minimum(np.abs(t[np.clip(j - 1, 0, len(t) - 1)] - cut), np.abs(t[np.clip(j, 0, len(t) - 1)] - cut))
        if np.any(near[cut > t[0]] < EDGE_S):
            raise ValueError(f"history_step_s {step_s:g} puts the cut-off on a sample; choose a whole number of "
                             f"control periods (policy.history)")
        cols.append(np.maximum(j - 1, 0))
    return np.stack(cols, axis=1).astype(np.int64)


class FrameHistory:
    """The last frames of one flight, and the network input they make (``stack``)."""

    def __init__(self, frames: int = 1, step_s: float = 0.0) -> None:
        check_history(frames, step_s)
        self.frames, self.step_s = frames, float(step_s)
        self._lag_us = [c * step_s * 1e6 for c in range(frames)]
        self._tol_us = TOLERANCE_S * 1e6
        self._kept: deque[tuple[int, np.ndarray, np.ndarray]] = deque()

    def reset(self) -> None:
        self._kept.clear()

    @property
    def last_t_us(self) -> int | None:
        """Capture time of the newest frame kept (None after a reset)."""
        return self._kept[-1][0] if self._kept else None

    def stack(self, t_us: int, depth: np.ndarray, bem: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add the frame captured at ``t_us`` ((3, S, S) depth and BEM, its channels equal) and
        return the network's (3, S, S) inputs. Without a history, the frame itself."""
        if self.frames == 1:
            return depth, bem
        if np.shape(depth) != np.shape(bem) or np.ndim(depth) != 3 or np.shape(depth)[0] != 3:
            raise ValueError(f"depth and BEM must both be (3, S, S), got {np.shape(depth)} and {np.shape(bem)}")
        kept = self._kept
        if kept and t_us <= kept[-1][0]:
            raise ValueError(f"frame at {t_us} us is not after the last one ({kept[-1][0]} us); reset() between flights")
        if kept and t_us - kept[-1][0] > self._lag_us[-1] + self._tol_us:
            kept.clear()  # a gap longer than the history: start again, as a new flight would
        kept.append((int(t_us), np.array(depth[0]), np.array(bem[0])))
        oldest_needed = t_us - self._lag_us[-1] + self._tol_us
        while len(kept) >= 2 and kept[1][0] <= oldest_needed:
            kept.popleft()  # the next one is old enough for the longest lag
        d_out, b_out = np.empty_like(depth), np.empty_like(bem)
        for c, lag in enumerate(self._lag_us):
            target = t_us - lag + self._tol_us
            pick = kept[0]
            for item in reversed(kept):
                if item[0] <= target:
                    pick = item
                    break
            d_out[c], b_out[c] = pick[1], pick[2]
        return d_out, b_out
