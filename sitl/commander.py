"""PX4-like commander: arming, navigation states, take-off, hold, land, RTL, offboard and failsafes.

State machine (PX4 ``Commander`` + ``navigator`` + ``land_detector``, reduced to what a multicopter
SITL needs)::

    disarmed ──arm──► armed, landed (idle) ──NAV_TAKEOFF──► AUTO_TAKEOFF ──alt reached──► AUTO_LOITER
                                          └──OFFBOARD + climb setpoint──► OFFBOARD (flying)
    AUTO_LOITER ◄──► OFFBOARD / POSCTL ; any ──► AUTO_LAND / AUTO_RTL ; landed ──COM_DISARM_LAND──► disarmed
    OFFBOARD without a setpoint for COM_OF_LOSS_T ──► AUTO_LOITER (failsafe) ──COM_FAIL_ACT_T──► COM_OBL_RC_ACT

Decisions, where PX4's behaviour is richer than a SITL needs:
- NAV_TAKEOFF is accepted while disarmed (QGC sends it before arming); the climb starts on arming.
- When the offboard stream resumes after a failsafe we stay in the failsafe mode (PX4 >= 1.14 may
  return to the user's intended mode); the client re-enters OFFBOARD explicitly.
- POSCTL without RC holds position (no sticks exist in this SITL).
- Arming and mode rejections answer TEMPORARILY_REJECTED with a STATUSTEXT saying why, as PX4.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import IntEnum

from pymavlink.dialects.v20 import common as mavlink

from sitl.control import TrajectorySetpoint
from sitl.params import Params
from sitl.vehicle import REST_HEIGHT_M, RigidBodyState

__all__ = ["NavState", "Commander", "PX4_MODE", "nav_state_from_px4_mode", "StatusText"]

NAN = math.nan
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED


class NavState(IntEnum):
    """PX4 ``vehicle_status.nav_state`` values for the states this SITL implements."""

    POSCTL = 2
    AUTO_LOITER = 4
    AUTO_RTL = 5
    OFFBOARD = 14
    AUTO_TAKEOFF = 17
    AUTO_LAND = 18


# nav state -> (PX4 main mode, sub mode); HEARTBEAT custom_mode = main << 16 | sub << 24
PX4_MODE: dict[NavState, tuple[int, int]] = {
    NavState.POSCTL: (3, 0),
    NavState.AUTO_LOITER: (4, 3),
    NavState.AUTO_RTL: (4, 5),
    NavState.OFFBOARD: (6, 0),
    NavState.AUTO_TAKEOFF: (4, 2),
    NavState.AUTO_LAND: (4, 6),
}


def nav_state_from_px4_mode(main: int, sub: int) -> NavState | None:
    for state, (m, s) in PX4_MODE.items():
        if m == main and (s == sub or (m != 4 and sub == 0)):
            return state
    return None


@dataclass(frozen=True)
class StatusText:
    severity: int  # MAV_SEVERITY
    text: str


class Commander:
    def __init__(self, params: Params, dt_s: float) -> None:
        self.p = params
        self.dt_s = dt_s
        self.armed = False
        self.nav_state = NavState.AUTO_LOITER
        self.landed = True
        self.collided = False
        self.battery_remaining = 1.0
        self.texts: deque[StatusText] = deque(maxlen=64)
        self._offboard_sp: TrajectorySetpoint | None = None
        self._offboard_t_us = -(10**12)
        self._takeoff_alt_m = params.MIS_TAKEOFF_ALT
        self._takeoff_pending = False
        self._hold_sp: TrajectorySetpoint | None = None
        self._mode_entry_state: RigidBodyState | None = None
        self._t_us = 0
        self._armed_t_us = 0
        self._landed_since_us: int | None = 0
        self._ground_candidate_us: int | None = None
        self._failsafe_t_us: int | None = None
        self._takeoff_ramp_z = 0.0
        self._rtl_phase = 0
        self._rtl_z = 0.0

    # ------------------------------------------------------------------ helpers
    def say(self, severity: int, text: str) -> None:
        self.texts.append(StatusText(severity, text[:50]))

    def _set_nav(self, state: NavState, st: RigidBodyState | None = None) -> None:
        if state != self.nav_state:
            self.nav_state = state
            self._hold_sp = None
            self._rtl_phase = 0
        self._mode_entry_state = st

    @property
    def offboard_fresh(self) -> bool:
        return self._t_us - self._offboard_t_us <= self.p.COM_OF_LOSS_T * 1e6

    # ------------------------------------------------------------------ commands
    def arm(self, arm: bool, force: bool = False) -> int:
        if arm:
            if self.armed:
                return ACCEPTED
            if not force:
                reason = self._preflight_failure()
                if reason:
                    self.say(mavlink.MAV_SEVERITY_CRITICAL, f"Arming denied: {reason}")
                    return REJECTED
            self.armed = True
            self._armed_t_us = self._t_us
            self._landed_since_us = self._t_us
            self.say(mavlink.MAV_SEVERITY_INFO, "Armed by external command")
            return ACCEPTED
        if not self.armed:
            return ACCEPTED
        if not self.landed and not force:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            return REJECTED
        self._disarm("Disarmed by external command")
        return ACCEPTED

    def _preflight_failure(self) -> str | None:
        if self.collided:
            return "vehicle collided, reset the simulation"
        if self.battery_remaining < self.p.BAT_CRIT_THR:
            return "battery critically low"
        if not self.landed:
            return "vehicle not landed"
        if self.nav_state in (NavState.AUTO_LAND, NavState.AUTO_RTL):
            return f"arming not allowed in {self.nav_state.name}"
        if self.nav_state == NavState.OFFBOARD and not self.offboard_fresh:
            return "no offboard setpoints"
        return None

    def _disarm(self, why: str) -> None:
        self.armed = False
        self._takeoff_pending = False
        self.say(mavlink.MAV_SEVERITY_INFO, why)
        if self.nav_state in (NavState.AUTO_LAND, NavState.AUTO_RTL, NavState.AUTO_TAKEOFF):
            self._set_nav(NavState.AUTO_LOITER)

    def takeoff(self, alt_above_home_m: float, st: RigidBodyState) -> int:
        if not math.isfinite(alt_above_home_m):
            alt_above_home_m = self.p.MIS_TAKEOFF_ALT
        elif alt_above_home_m < self.p.MIS_TAKEOFF_ALT:
            # PX4 (navigator/takeoff.cpp): a requested altitude below home + MIS_TAKEOFF_ALT is
            # raised to it, with a critical message, not refused. MAVProxy's "takeoff 4" sends
            # p7 = 4 (ArduPilot's relative altitude), which PX4 reads as AMSL.
            if alt_above_home_m < self.p.MIS_TAKEOFF_ALT - 0.1:
                self.say(mavlink.MAV_SEVERITY_CRITICAL, f"Using minimum takeoff altitude: {self.p.MIS_TAKEOFF_ALT:.2f} m")
            alt_above_home_m = self.p.MIS_TAKEOFF_ALT
        if not 0.5 <= alt_above_home_m <= 100.0:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, f"Takeoff denied: altitude {alt_above_home_m:.1f} m")
            return DENIED
        if not self.landed and self.nav_state != NavState.AUTO_TAKEOFF:
            self.say(mavlink.MAV_SEVERITY_WARNING, "Takeoff denied: already flying")
            return REJECTED
        self._takeoff_alt_m = alt_above_home_m
        self._takeoff_pending = True
        self._takeoff_ramp_z = st.pos_ned_m[2]
        self._set_nav(NavState.AUTO_TAKEOFF, st)
        return ACCEPTED

    def set_mode(self, state: NavState, st: RigidBodyState) -> int:
        if state == NavState.AUTO_TAKEOFF:
            return self.takeoff(NAN, st)
        if state == NavState.OFFBOARD and not self.offboard_fresh:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            return REJECTED
        if state in (NavState.AUTO_LAND, NavState.AUTO_RTL) and not self.armed:
            self.say(mavlink.MAV_SEVERITY_WARNING, f"{state.name} denied: disarmed")
            return REJECTED
        self._failsafe_t_us = None
        self._set_nav(state, st)
        return ACCEPTED

    def offboard_setpoint(self, sp: TrajectorySetpoint) -> None:
        self._offboard_sp = sp
        self._offboard_t_us = self._t_us

    # ------------------------------------------------------------------ periodic
    def update(self, t_us: int, st: RigidBodyState, thrust_norm: float) -> TrajectorySetpoint:
        """Advance timers and the land detector; return the setpoint for the controller."""
        self._t_us = t_us
        p = self.p
        self._detect_land(t_us, st, thrust_norm)

        if self.nav_state == NavState.OFFBOARD and not self.offboard_fresh:
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: offboard control lost, holding")
            self._set_nav(NavState.AUTO_LOITER, st)
            self._failsafe_t_us = t_us
        if self._failsafe_t_us is not None and t_us - self._failsafe_t_us >= p.COM_FAIL_ACT_T * 1e6:
            self._failsafe_t_us = None
            act = int(p.COM_OBL_RC_ACT)
            if self.armed and not self.landed and act in (3, 4):
                target = NavState.AUTO_RTL if act == 3 else NavState.AUTO_LAND
                self.say(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe: {target.name.replace('AUTO_', '').lower()}")
                self._set_nav(target, st)

        if not self.armed:
            return TrajectorySetpoint(idle=True)
        landed_time_s = (t_us - self._landed_since_us) / 1e6 if self._landed_since_us is not None else 0.0
        if self.landed and not self._wants_climb():
            if self.nav_state in (NavState.AUTO_LAND, NavState.AUTO_RTL):
                if p.COM_DISARM_LAND >= 0 and landed_time_s >= p.COM_DISARM_LAND:
                    self._disarm("Landing detected, disarmed")
            elif p.COM_DISARM_PRFLT >= 0 and landed_time_s >= max(p.COM_DISARM_PRFLT, p.COM_DISARM_LAND):
                self._disarm("Disarmed: no takeoff")
            return TrajectorySetpoint(idle=True)
        return self._setpoint(st)

    def _wants_climb(self) -> bool:
        if self.nav_state == NavState.AUTO_TAKEOFF:
            return self._takeoff_pending
        if self.nav_state == NavState.OFFBOARD and self._offboard_sp is not None:
            sp = self._offboard_sp
            return (sp.vel_ned_m_s[2] == sp.vel_ned_m_s[2] and sp.vel_ned_m_s[2] < -0.2) or (
                sp.pos_ned_m[2] == sp.pos_ned_m[2] and sp.pos_ned_m[2] < -REST_HEIGHT_M - 0.3
            )
        return False

    def _detect_land(self, t_us: int, st: RigidBodyState, thrust_norm: float) -> None:
        agl = -st.pos_ned_m[2]
        vz = st.vel_ned_m_s[2]
        vxy = math.hypot(st.vel_ned_m_s[0], st.vel_ned_m_s[1])
        if self.landed:
            if agl > REST_HEIGHT_M + 0.15:
                self.landed = False
                self._landed_since_us = None
                self._ground_candidate_us = None
            return
        near_ground = agl < REST_HEIGHT_M + 0.08 and abs(vz) < 0.3 and vxy < 0.5
        low_thrust = (not self.armed) or thrust_norm < 0.8 * self.p.MPC_THR_HOVER
        if near_ground and low_thrust:
            if self._ground_candidate_us is None:
                self._ground_candidate_us = t_us
            elif t_us - self._ground_candidate_us >= 300_000:
                self.landed = True
                self._landed_since_us = t_us
        else:
            self._ground_candidate_us = None

    # ------------------------------------------------------------------ per-mode setpoints
    def _setpoint(self, st: RigidBodyState) -> TrajectorySetpoint:
        p = self.p
        ns = self.nav_state
        pos = st.pos_ned_m
        if ns == NavState.OFFBOARD and self._offboard_sp is not None:
            return self._offboard_sp
        if ns == NavState.AUTO_TAKEOFF:
            entry = self._mode_entry_state or st
            target_z = -self._takeoff_alt_m
            self._takeoff_ramp_z = max(target_z, self._takeoff_ramp_z - p.MPC_TKO_SPEED * self.dt_s)
            ramping = self._takeoff_ramp_z > target_z
            if not ramping and abs(pos[2] - target_z) < 0.15:
                self._takeoff_pending = False
                self.say(mavlink.MAV_SEVERITY_INFO, "Takeoff complete")
                self._set_nav(NavState.AUTO_LOITER, st)
                return self._setpoint(st)
            return TrajectorySetpoint(
                pos_ned_m=(entry.pos_ned_m[0], entry.pos_ned_m[1], self._takeoff_ramp_z),
                vel_ned_m_s=(NAN, NAN, -p.MPC_TKO_SPEED if ramping else NAN),
                yaw_rad=entry.euler_rad[2],
            )
        if ns == NavState.AUTO_LAND:
            hold = self._hold(st)
            return TrajectorySetpoint(
                pos_ned_m=(hold.pos_ned_m[0], hold.pos_ned_m[1], NAN),
                vel_ned_m_s=(NAN, NAN, p.MPC_LAND_SPEED),
                yaw_rad=hold.yaw_rad,
            )
        if ns == NavState.AUTO_RTL:
            return self._rtl(st)
        return self._hold(st)  # AUTO_LOITER, POSCTL

    def _hold(self, st: RigidBodyState) -> TrajectorySetpoint:
        if self._hold_sp is None:
            v = st.vel_ned_m_s
            speed = math.hypot(v[0], v[1])
            brake = speed / (2.0 * self.p.MPC_ACC_HOR_MAX)  # stopping distance / speed
            self._hold_sp = TrajectorySetpoint(
                pos_ned_m=(st.pos_ned_m[0] + v[0] * brake, st.pos_ned_m[1] + v[1] * brake, st.pos_ned_m[2]),
                yaw_rad=st.euler_rad[2],
            )
        return self._hold_sp

    def _rtl(self, st: RigidBodyState) -> TrajectorySetpoint:
        p = self.p
        pos = st.pos_ned_m
        alt_z = min(pos[2], -p.RTL_RETURN_ALT) if self._rtl_phase == 0 else self._rtl_z
        if self._rtl_phase == 0:
            self._rtl_z = alt_z
            self._rtl_phase = 1
        hold = self._hold(st)
        if self._rtl_phase == 1:  # climb
            if abs(pos[2] - self._rtl_z) < 0.3:
                self._rtl_phase = 2
            return TrajectorySetpoint(pos_ned_m=(hold.pos_ned_m[0], hold.pos_ned_m[1], self._rtl_z), yaw_rad=hold.yaw_rad)
        dist = math.hypot(pos[0], pos[1])
        if self._rtl_phase == 2:  # return
            if dist < 0.5:
                self._rtl_phase = 3
            else:
                speed = min(p.MPC_XY_CRUISE, p.MPC_XY_P * dist)
                return TrajectorySetpoint(
                    pos_ned_m=(NAN, NAN, self._rtl_z),
                    vel_ned_m_s=(-pos[0] / dist * speed, -pos[1] / dist * speed, NAN),
                    yaw_rad=hold.yaw_rad,
                )
        return TrajectorySetpoint(pos_ned_m=(0.0, 0.0, NAN), vel_ned_m_s=(NAN, NAN, p.MPC_LAND_SPEED), yaw_rad=hold.yaw_rad)

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.nav_state == NavState.AUTO_TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.nav_state == NavState.AUTO_LAND or (self.nav_state == NavState.AUTO_RTL and self._rtl_phase == 3):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR
