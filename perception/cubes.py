"""Point clouds thinned to cubes, and a memory of the cubes seen in the last seconds.

A cube of side ``cell_m`` is one int64 key: its integer index on each axis (2 or 3 axes),
offset to be non-negative and packed 21 bits per axis, the first axis most significant, so
sorted keys are sorted by the first coordinate. Used by the depth-frame expert
(policy.experts.visible, ``view="depth"``) and the reactive planner's memory (policy.reactive).
"""
from __future__ import annotations

import numpy as np

__all__ = ["cube_keys", "cube_centres", "CubeMemory"]

_KEY_BITS = 21  # per axis: cube indices within ±2^20 (±10^5 m at 0.1 m cubes)
_KEY_OFFSET = 1 << (_KEY_BITS - 1)
_KEY_MASK = (1 << _KEY_BITS) - 1


def cube_keys(points: np.ndarray, cell_m: float) -> np.ndarray:
    """Sorted unique keys of the ``cell_m`` cubes holding points (D, K), D = 2 or 3 (a point
    cloud thinned to one point per cube; :func:`cube_centres` inverts it)."""
    idx = np.floor(np.asarray(points, dtype=np.float64) / cell_m).astype(np.int64) + _KEY_OFFSET
    keys = np.zeros(idx.shape[1], np.int64)
    for row in idx:
        keys = (keys << _KEY_BITS) | row
    keys = np.sort(keys)
    return keys[np.r_[True, keys[1:] != keys[:-1]]] if len(keys) else keys


def cube_centres(keys: np.ndarray, cell_m: float, dims: int) -> np.ndarray:
    """The centres (dims, K) of the cubes of :func:`cube_keys`."""
    rows = [(keys >> (_KEY_BITS * (dims - 1 - i))) & _KEY_MASK for i in range(dims)]
    return (np.stack(rows) - _KEY_OFFSET + 0.5) * cell_m


class CubeMemory:
    """The cubes seen in the last ``memory_s`` seconds: sorted keys, each with the last time it
    was seen. ``memory_s = 0`` remembers nothing: :meth:`add` returns the frame's own keys."""

    def __init__(self, memory_s: float) -> None:
        if not memory_s >= 0.0:
            raise ValueError(f"memory_s must be >= 0, got {memory_s}")
        self.memory_s = memory_s
        self.clear()

    def clear(self) -> None:
        self.keys, self.seen_s = np.zeros(0, np.int64), np.zeros(0)

    def add(self, t_s: float, keys: np.ndarray) -> np.ndarray:
        """Merge one frame's sorted unique ``keys`` seen at ``t_s``, forget the cubes last seen
        before t_s − memory_s, and return every remembered key (sorted)."""
        if self.memory_s == 0.0:
            return keys
        old, seen = self.keys, self.seen_s
        pos = np.minimum(np.searchsorted(old, keys), max(len(old) - 1, 0))
        found = old[pos] == keys if len(old) else np.zeros(len(keys), bool)
        seen[pos[found]] = t_s
        keep = seen >= t_s - self.memory_s - 1e-9
        kept, new = old[keep], keys[~found]
        at = np.searchsorted(kept, new)  # both sorted and disjoint: one linear merge
        self.keys = np.insert(kept, at, new)
        self.seen_s = np.insert(seen[keep], at, t_s)
        return self.keys
