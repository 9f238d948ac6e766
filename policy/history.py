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
when it is reset (the runner's flight, the companion's start).
This module imports numpy only (the companion computer loads it).
"""
from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["HISTORY_FRAMES", "TOLERANCE_S", "lag_indices", "FrameHistory"]

HISTORY_FRAMES = (1, 3)  # 1: the paper (one frame repeated); 3: now and two earlier frames
TOLERANCE_S = 1e-3


def _check(frames: int, step_s: float) -> None:
    if frames not in HISTORY_FRAMES:
        raise ValueError(f"history_frames must be one of {HISTORY_FRAMES}, got {frames}")
    if frames > 1 and not step_s > 0:
        raise ValueError(f"history_step_s must be > 0 with a history, got {step_s}")


def lag_indices(t_s: np.ndarray, frames: int, step_s: float) -> np.ndarray:
    """(N, frames) int64 indices into one flight's samples (times ``t_s``, increasing): column
    c is the sample that channel c of sample i shows (column 0 is i itself)."""
    _check(frames, step_s)
    t = np.asarray(t_s, dtype=np.float64)
    if np.any(np.diff(t) <= 0):
        raise ValueError("sample times of a flight must increase")
    cols = [np.arange(len(t))]
    for c in range(1, frames):
        cols.append(np.maximum(np.searchsorted(t, t - c * step_s + TOLERANCE_S, side="right") - 1, 0))
    return np.stack(cols, axis=1).astype(np.int64)


class FrameHistory:
    """The last frames of one flight, and the network input they make (``stack``)."""

    def __init__(self, frames: int = 1, step_s: float = 0.0) -> None:
        _check(frames, step_s)
        self.frames, self.step_s = frames, float(step_s)
        self._lag_us = [c * step_s * 1e6 for c in range(frames)]
        self._tol_us = TOLERANCE_S * 1e6
        self._kept: deque[tuple[int, np.ndarray, np.ndarray]] = deque()

    def reset(self) -> None:
        self._kept.clear()

    def stack(self, t_us: int, depth: np.ndarray, bem: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Add the frame captured at ``t_us`` ((3, S, S) depth and BEM, its channels equal) and
        return the network's (3, S, S) inputs. Without a history, the frame itself."""
        if self.frames == 1:
            return depth, bem
        kept = self._kept
        if kept and t_us <= kept[-1][0]:
            raise ValueError(f"frame at {t_us} us is not after the last one ({kept[-1][0]} us); reset() between flights")
        kept.append((int(t_us), depth[0], bem[0]))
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
