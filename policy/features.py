"""The student's state input: one numpy function used by training, the runner and the companion.

``state_features`` (float32, shape (STATE_DIM,)):

    0..2  velocity in NED / v_set                       (dimensionless, ~[-1.5, 1.5])
    3..6  attitude quaternion q_frd_to_ned (w, x, y, z)  (sign fixed so w >= 0)
    7     v_set / 10 m/s                                (as vitfly feeds the desired speed)
    8     (hold altitude - altitude) / 5 m              (altitude error the xy policy cannot fix)

No torch here: the companion imports this module with numpy and onnxruntime only.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["STATE_DIM", "state_features"]

STATE_DIM = 9


def state_features(vel_ned_m_s: Sequence[float], q_frd_to_ned: Sequence[float], v_set_m_s: float,
                   alt_m: float, hold_alt_m: float) -> np.ndarray:
    if not v_set_m_s > 0:
        raise ValueError(f"v_set_m_s must be > 0, got {v_set_m_s}")
    q = np.asarray(q_frd_to_ned, dtype=np.float64)
    if q[0] < 0:
        q = -q
    out = np.empty(STATE_DIM, dtype=np.float32)
    out[0:3] = np.asarray(vel_ned_m_s, dtype=np.float64) / v_set_m_s
    out[3:7] = q
    out[7] = v_set_m_s / 10.0
    out[8] = (hold_alt_m - alt_m) / 5.0
    return out
