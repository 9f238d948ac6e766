"""PX4-named parameters: the table the controller, commander and MAVLink parameter protocol share.

Names, types and meanings follow PX4 where PX4 has the parameter; defaults are tuned for the
fusionquad racing vehicle (T/W 4.6, 17 m/s flight), not PX4's conservative defaults.
Deviations from PX4 semantics are noted per entry. The rate-loop gains (``MC_*RATE_*``) are in
physical units here: angular-acceleration per rate error (1/s, 1/s², and s), because our mixer
allocates torques in newton-metres rather than PX4's normalised torque.

A :class:`Params` object is mutable (PARAM_SET changes it at run time) but every write is
validated against the declared range; the controller reads values through attributes each step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator

__all__ = ["ParamSpec", "Params", "PARAM_SPECS", "ParamError", "INT32", "REAL32"]

INT32 = 6  # MAV_PARAM_TYPE_INT32
REAL32 = 9  # MAV_PARAM_TYPE_REAL32


class ParamError(ValueError):
    """Unknown parameter name or a value outside its declared range."""


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: int
    default: float
    min: float
    max: float
    doc: str


def _p(name: str, typ: int, default: float, lo: float, hi: float, doc: str) -> ParamSpec:
    return ParamSpec(name, typ, default, lo, hi, doc)


PARAM_SPECS: tuple[ParamSpec, ...] = (
    # --- system / identification (QGC reads these) ---
    _p("SYS_AUTOSTART", INT32, 4001, 0, 9_999_999, "airframe id; QGC uses it to find the default component"),
    _p("SYS_HITL", INT32, 0, 0, 2, "hardware in the loop (0 = off)"),
    _p("MAV_SYS_ID", INT32, 1, 1, 254, "MAVLink system id (instance + 1)"),
    _p("MAV_TYPE", INT32, 2, 0, 50, "MAV_TYPE reported in HEARTBEAT (2 = quadrotor)"),
    _p("COM_RC_IN_MODE", INT32, 1, 0, 4, "1 = no RC; joystick/RC not simulated"),
    # --- commander ---
    _p("MIS_TAKEOFF_ALT", REAL32, 2.5, 0.5, 50.0, "take-off altitude above home, m"),
    _p("COM_OF_LOSS_T", REAL32, 1.0, 0.1, 60.0, "offboard setpoint timeout before failsafe, s"),
    _p("COM_OBL_RC_ACT", INT32, 4, 0, 7, "offboard-loss action after the hold delay: 3 Return, 4 Land, 5 Hold"),
    _p("COM_FAIL_ACT_T", REAL32, 5.0, 0.0, 25.0, "hold time before a failsafe action, s"),
    _p("COM_DISARM_LAND", REAL32, 2.0, -1.0, 20.0, "auto-disarm delay after landing, s (< 0: off)"),
    _p("COM_DISARM_PRFLT", REAL32, 10.0, -1.0, 60.0, "auto-disarm if armed and not taken off, s (< 0: off)"),
    _p("NAV_DLL_ACT", INT32, 0, 0, 6, "data-link loss action (0 = disabled)"),
    _p("BAT_LOW_THR", REAL32, 0.15, 0.12, 0.5, "low battery warning threshold, fraction"),
    _p("BAT_CRIT_THR", REAL32, 0.07, 0.05, 0.5, "preflight arming refused below this battery fraction"),
    _p("RTL_RETURN_ALT", REAL32, 5.0, 0.0, 150.0, "return altitude above home, m"),
    # --- multicopter position control ---
    _p("MPC_XY_VEL_MAX", REAL32, 20.0, 0.0, 25.0, "max horizontal speed, m/s"),
    _p("MPC_XY_CRUISE", REAL32, 5.0, 0.0, 25.0, "horizontal speed in auto modes, m/s"),
    _p("MPC_Z_VEL_MAX_UP", REAL32, 3.0, 0.5, 8.0, "max ascent speed, m/s"),
    _p("MPC_Z_VEL_MAX_DN", REAL32, 2.0, 0.5, 4.0, "max descent speed, m/s"),
    _p("MPC_TKO_SPEED", REAL32, 1.5, 1.0, 5.0, "take-off climb speed, m/s"),
    _p("MPC_LAND_SPEED", REAL32, 0.7, 0.6, 3.0, "landing descent speed, m/s"),
    _p("MPC_TILTMAX_AIR", REAL32, 60.0, 20.0, 89.0, "max tilt in flight, deg"),
    _p("MPC_ACC_HOR_MAX", REAL32, 10.0, 2.0, 15.0, "horizontal braking acceleration in HOLD, m/s^2"),
    _p("MPC_XY_P", REAL32, 0.95, 0.0, 2.0, "horizontal position gain, 1/s"),
    _p("MPC_Z_P", REAL32, 1.0, 0.1, 1.5, "vertical position gain, 1/s"),
    _p("MPC_XY_VEL_P_ACC", REAL32, 2.6, 1.2, 5.0, "horizontal velocity P, m/s^2 per m/s"),
    _p("MPC_XY_VEL_I_ACC", REAL32, 2.0, 0.0, 60.0, "horizontal velocity I, m/s^3 per m/s"),
    _p("MPC_XY_VEL_D_ACC", REAL32, 0.2, 0.1, 2.0, "horizontal velocity D, m/s^2 per m/s^2"),
    _p("MPC_Z_VEL_P_ACC", REAL32, 8.0, 2.0, 15.0, "vertical velocity P"),
    _p("MPC_Z_VEL_I_ACC", REAL32, 2.0, 0.2, 3.0, "vertical velocity I"),
    _p("MPC_Z_VEL_D_ACC", REAL32, 0.0, 0.0, 2.0, "vertical velocity D"),
    _p("MPC_THR_HOVER", REAL32, 0.2164, 0.1, 0.8, "normalised hover thrust"),
    _p("MPC_THR_MIN", REAL32, 0.05, 0.05, 0.5, "minimum collective thrust in flight"),
    _p("MPC_THR_MAX", REAL32, 1.0, 0.0, 1.0, "maximum collective thrust"),
    # --- attitude and rate control ---
    _p("MC_ROLL_P", REAL32, 7.0, 0.0, 12.0, "roll attitude gain, 1/s"),
    _p("MC_PITCH_P", REAL32, 7.0, 0.0, 12.0, "pitch attitude gain, 1/s"),
    _p("MC_YAW_P", REAL32, 2.8, 0.0, 5.0, "yaw attitude gain, 1/s"),
    _p("MC_ROLLRATE_MAX", REAL32, 573.0, 0.0, 1800.0, "max roll rate, deg/s (10 rad/s)"),
    _p("MC_PITCHRATE_MAX", REAL32, 573.0, 0.0, 1800.0, "max pitch rate, deg/s (10 rad/s)"),
    _p("MC_YAWRATE_MAX", REAL32, 229.0, 0.0, 1800.0, "max yaw rate, deg/s (4 rad/s)"),
    _p("MC_ROLLRATE_P", REAL32, 18.0, 0.0, 100.0, "roll rate P, rad/s^2 per rad/s (not PX4 units)"),
    _p("MC_ROLLRATE_I", REAL32, 10.0, 0.0, 100.0, "roll rate I, rad/s^2 per rad (not PX4 units)"),
    _p("MC_ROLLRATE_D", REAL32, 0.25, 0.0, 5.0, "roll rate D, rad/s^2 per rad/s^2 (not PX4 units)"),
    _p("MC_PITCHRATE_P", REAL32, 18.0, 0.0, 100.0, "pitch rate P (not PX4 units)"),
    _p("MC_PITCHRATE_I", REAL32, 10.0, 0.0, 100.0, "pitch rate I (not PX4 units)"),
    _p("MC_PITCHRATE_D", REAL32, 0.25, 0.0, 5.0, "pitch rate D (not PX4 units)"),
    _p("MC_YAWRATE_P", REAL32, 8.0, 0.0, 100.0, "yaw rate P (not PX4 units)"),
    _p("MC_YAWRATE_I", REAL32, 3.0, 0.0, 100.0, "yaw rate I (not PX4 units)"),
)

_SPEC_BY_NAME = {s.name: s for s in PARAM_SPECS}
assert all(len(s.name) <= 16 for s in PARAM_SPECS), "MAVLink param ids are at most 16 chars"


class Params:
    """Current parameter values, with attribute access (``params.MPC_XY_P``).

    Values live in the instance ``__dict__`` so the 300 Hz controller reads them at plain
    attribute speed; every write still goes through :meth:`set` and its validation."""

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        object.__setattr__(self, "_values", {s.name: float(s.default) for s in PARAM_SPECS})
        self.__dict__.update(self._values)
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __setattr__(self, name: str, value: float) -> None:
        self.set(name, value)

    @staticmethod
    def spec(name: str) -> ParamSpec:
        try:
            return _SPEC_BY_NAME[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def set(self, name: str, value: float) -> float:
        """Validate and store; returns the stored value (ints are rounded)."""
        spec = self.spec(name)
        value = float(value)
        if not math.isfinite(value) or not spec.min <= value <= spec.max:
            raise ParamError(f"{name} = {value} outside [{spec.min}, {spec.max}]")
        if spec.type == INT32:
            value = float(round(value))
        self._values[name] = value
        self.__dict__[name] = value
        return value

    def get(self, name: str) -> float:
        self.spec(name)
        return self._values[name]

    def index(self, name: str) -> int:
        self.spec(name)
        return list(_SPEC_BY_NAME).index(name)

    def __iter__(self) -> Iterator[tuple[int, ParamSpec, float]]:
        for i, spec in enumerate(PARAM_SPECS):
            yield i, spec, self._values[spec.name]

    def __len__(self) -> int:
        return len(PARAM_SPECS)
