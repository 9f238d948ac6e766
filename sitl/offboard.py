"""SET_POSITION_TARGET_LOCAL_NED semantics, shared by the MAVLink handler and the in-process runner.

PX4 rules (``mavlink_receiver.cpp``): LOCAL_NED uses every unmasked field as is; BODY_NED rotates
velocity by the current yaw only and passes vz through; other frames are refused. Our additions:
a setpoint with no usable field or a non-finite unmasked field is refused, and one beyond any
physical meaning (|v| > 100 m/s, |p| > 10 km) is refused rather than clamped; sane values above the
vehicle's limits are clamped by the controller (``MPC_XY_VEL_MAX``, ``MPC_Z_VEL_MAX_*``).
"""
from __future__ import annotations

import math
from typing import Sequence

from pymavlink.dialects.v20 import common as mavlink

from sitl.control import TrajectorySetpoint
from sitl.frames import body_to_ned_yaw_only
from sitl.vehicle import RigidBodyState

__all__ = ["SetpointRejected", "position_target_to_setpoint", "MASK_VELOCITY_ONLY", "MASK_VELOCITY_XY_POSITION_Z"]

NAN = math.nan
_IGN_POS = (1, 2, 4)
_IGN_VEL = (8, 16, 32)
_IGN_ACC = 64 | 128 | 256
_IGN_YAW, _IGN_YAW_RATE = 1024, 2048
MAX_SETPOINT_M_S = 100.0
MAX_POSITION_M = 10_000.0
# MAVSDK set_velocity_ned's mask (0x9C7 = ignore pos, acc, yaw rate), and the companion's
# "fly xy velocity, hold this altitude" mask: ignore x, y, vz, acc, yaw rate.
MASK_VELOCITY_ONLY = 0x9C7
MASK_VELOCITY_XY_POSITION_Z = 1 | 2 | 32 | _IGN_ACC | _IGN_YAW_RATE


class SetpointRejected(ValueError):
    """A setpoint the vehicle refuses; ``reason`` is a short machine-readable tag."""

    def __init__(self, reason: str, text: str) -> None:
        super().__init__(text)
        self.reason = reason


def position_target_to_setpoint(
    frame: int,
    type_mask: int,
    pos: Sequence[float],
    vel: Sequence[float],
    yaw: float,
    yaw_rate: float,
    state: RigidBodyState,
) -> TrajectorySetpoint:
    if frame not in (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED):
        raise SetpointRejected("setpoint-frame", f"Offboard: coordinate frame {frame} unsupported")
    p = [NAN if type_mask & b else float(x) for b, x in zip(_IGN_POS, pos)]
    v = [NAN if type_mask & b else float(x) for b, x in zip(_IGN_VEL, vel)]
    used = [x for b, x in zip(_IGN_POS + _IGN_VEL, p + v) if not type_mask & b]
    if not used or any(not math.isfinite(x) for x in used):
        raise SetpointRejected("setpoint-nan", "Offboard: setpoint with NaN/no fields dropped")
    if any(abs(x) > MAX_SETPOINT_M_S for x in v if x == x) or any(abs(x) > MAX_POSITION_M for x in p if x == x):
        raise SetpointRejected("setpoint-absurd", "Offboard: absurd setpoint dropped")
    yaw = NAN if type_mask & _IGN_YAW or not math.isfinite(yaw) else yaw
    yaw_rate = NAN if type_mask & _IGN_YAW_RATE or not math.isfinite(yaw_rate) else yaw_rate
    if frame == mavlink.MAV_FRAME_BODY_NED:
        yaw_now = state.euler_rad[2]
        if v[0] == v[0] or v[1] == v[1]:  # a masked horizontal component counts as 0
            north, east, _ = body_to_ned_yaw_only([0.0 if x != x else x for x in v], yaw_now)
            v = [north, east, v[2]]
        if any(x == x for x in p):  # BODY_NED positions: offsets from here, rotated by yaw
            off = body_to_ned_yaw_only([0.0 if x != x else x for x in p], yaw_now)
            p = [state.pos_ned_m[i] + off[i] if p[i] == p[i] else NAN for i in range(3)]
        if yaw == yaw:
            yaw = yaw_now + yaw
    return TrajectorySetpoint(pos_ned_m=tuple(p), vel_ned_m_s=tuple(v), yaw_rad=yaw, yaw_rate_rad_s=yaw_rate)
