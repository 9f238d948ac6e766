"""What every policy sees and returns: the contract between the runner, experts and students.

- An expert is privileged: ``reset`` hands it the scene, and it may query obstacles at any time.
- A student sees only ``Observation.frame`` (the perception frame) and the state features.
- ``act`` returns a velocity command in local NED (m/s). ``vel_ned_m_s[2] = NaN`` means "hold the
  altitude ``hold_alt_m``" (the paper's student flies xy only); yaw is held unless ``yaw_rad`` is set.
The runner applies the command exactly as the SITL's OFFBOARD path applies a
SET_POSITION_TARGET_LOCAL_NED (``sitl.offboard``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Any, Protocol

from sitl.msgs import VehicleState

__all__ = ["Observation", "Command", "Policy", "Outcome"]


@dataclass(frozen=True)
class Observation:
    t_s: float  # simulated time since boot
    nav_t_s: float  # time since the policy took control
    state: VehicleState
    v_set_m_s: float  # desired speed
    goal_x_m: float
    hold_alt_m: float  # the course altitude the vehicle took off to
    frame: Any = None  # perception frame (students: perception.sensor_head.SensorOutput); None for experts


@dataclass(frozen=True)
class Command:
    vel_ned_m_s: tuple[float, float, float]
    hold_alt_m: float = math.nan  # used when vel_ned_m_s[2] is NaN
    yaw_rad: float = math.nan
    plan_time_s: float = 0.0  # wall time the decision took (benchmarks)


class Policy(Protocol):
    name: str

    def reset(self, scene: Any, v_set_m_s: float) -> None: ...

    def act(self, obs: Observation) -> Command: ...


class Outcome(str, Enum):
    SUCCESS = "success"
    COLLISION = "collision"
    OUT_OF_BOUNDS = "out_of_bounds"
    TIMEOUT = "timeout"
    TAKEOFF_FAILED = "takeoff_failed"
    POLICY_ERROR = "policy_error"
