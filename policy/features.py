"""The student's state input: one numpy function used by training, the runner and the companion.

``state_features`` (float32, shape (STATE_DIM,)):

    0..2  velocity in NED / v_set                       (dimensionless, ~[-1.5, 1.5])
    3..6  attitude quaternion q_frd_to_ned (w, x, y, z)  (sign fixed so w >= 0)
    7     v_set / 10 m/s                                (as vitfly feeds the desired speed)
    8     (hold altitude - altitude) / 5 m              (altitude error the xy policy cannot fix)
    9     course y / 10 m                               (lateral offset from the course centre line,
                                                         over the course half-width; session 6)

Feature 9 (decision, session 6): the expert's score keeps to the centre line (its lateral
offset term, |waypoint y| / 10 m) and aims at the goal on it, so its label depends on where
across the course the vehicle is; a student without it cannot tell a dodge back to the middle
from one to the wall, and flew out of the side of the course. On a real vehicle it is the
local-NED y of the EKF (origin at the start, x along the course). Features are only appended:
a model trained on the first n (``fusionfly.state_dim`` in its ONNX metadata) is fed
``state_features(...)[:n]``, and dataset shards of 9 columns get column 9 from their recorded
y (``policy.dataset.load_shards``).

No torch here: the companion imports this module with numpy and onnxruntime only.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["STATE_DIM", "COURSE_HALF_WIDTH_M", "SPEED_NORM_M_S", "ALT_ERR_NORM_M", "MIRROR_SIGNS", "state_features"]

STATE_DIM = 10
COURSE_HALF_WIDTH_M = 10.0  # sitl.world.scene.CourseBox: y in [-10, 10] m
SPEED_NORM_M_S = 10.0  # feature 7 = v_set / this
ALT_ERR_NORM_M = 5.0  # feature 8 = (hold altitude - altitude) / this
# Each feature's sign in the mirror-image flight (y -> -y about the x-z plane): velocity y,
# quaternion x and z ((w, x, y, z) -> (w, -x, y, -z)) and course y flip; the training's
# left/right augmentation multiplies by this (policy.train), so a new feature states it here.
MIRROR_SIGNS = np.array([1, -1, 1, 1, -1, 1, -1, 1, 1, -1], np.float32)


def state_features(vel_ned_m_s: Sequence[float], q_frd_to_ned: Sequence[float], v_set_m_s: float,
                   alt_m: float, hold_alt_m: float, course_y_m: float) -> np.ndarray:
    if not v_set_m_s > 0:
        raise ValueError(f"v_set_m_s must be > 0, got {v_set_m_s}")
    q = np.asarray(q_frd_to_ned, dtype=np.float64)
    if q[0] < 0:
        q = -q
    out = np.empty(STATE_DIM, dtype=np.float32)
    out[0:3] = np.asarray(vel_ned_m_s, dtype=np.float64) / v_set_m_s
    out[3:7] = q
    out[7] = v_set_m_s / SPEED_NORM_M_S
    out[8] = (hold_alt_m - alt_m) / ALT_ERR_NORM_M
    out[9] = course_y_m / COURSE_HALF_WIDTH_M
    return out
