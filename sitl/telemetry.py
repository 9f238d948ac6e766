"""Telemetry: MAVLink messages built from the simulation, and PX4-like default stream rates.

Rates follow PX4's onboard-link defaults reduced as ``shared/reference/mavlink.md`` §3 suggests.
Streams are scheduled on the simulated clock, so a lockstep run emits exactly the same telemetry
every time; HEARTBEAT alone runs on the wall clock (1 Hz whatever the simulation load, because
MAVSDK's and QGC's link watchdogs are wall-clock timers).
"""
from __future__ import annotations

import math
import struct
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl.commander import PX4_MODE, NavState
from sitl.frames import ned_to_geodetic
from sitl.params import INT32, ParamSpec
from sitl.sim import Simulation

__all__ = ["DEFAULT_RATES_HZ", "StreamSchedule", "build", "BUILDERS", "heartbeat", "param_value", "decode_param"]

M = mavlink
# SYS_STATUS sensor bits present/enabled/healthy: gyro, accel, mag, baro, GPS, prearm check
SENSORS = 0x1000002F
CAPABILITIES = 57823  # mavlink.md §1: MISSION_FLOAT/INT, PARAM_FLOAT, COMMAND_INT, bytewise params, ...
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | 255  # "1.15.0 official"

DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
}


def heartbeat(sim: Simulation) -> M.MAVLink_heartbeat_message:
    c = sim.commander
    main, sub = PX4_MODE[c.nav_state]
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if c.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if c.nav_state == NavState.POSCTL:
        base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    else:  # auto and offboard modes
        base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    if c.armed:
        status = M.MAV_STATE_CRITICAL if c.collided else M.MAV_STATE_ACTIVE
    else:
        status = M.MAV_STATE_STANDBY
    return M.MAVLink_heartbeat_message(
        M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, (main << 16) | (sub << 24), status, 3
    )


def _ms(sim: Simulation) -> int:
    return (sim.t_us // 1000) & 0xFFFFFFFF


def _geo(sim: Simulation) -> tuple[float, float, float]:
    v = sim.cfg.vehicle
    p = sim.state.pos_ned_m
    return ned_to_geodetic(p[0], p[1], p[2], v.home_lat_deg, v.home_lon_deg, v.home_alt_m)


def _sys_status(sim: Simulation):
    b = sim.battery
    return M.MAVLink_sys_status_message(
        SENSORS, SENSORS, SENSORS, 250, int(b.voltage_v * 1000), int(b.current_a * 100),
        int(round(b.remaining * 100)), 0, 0, 0, 0, 0, 0,
    )


def _attitude(sim: Simulation):
    st = sim.state
    r, p, y = st.euler_rad
    return M.MAVLink_attitude_message(_ms(sim), r, p, y, *st.rates_frd_rad_s)


def _attitude_q(sim: Simulation):
    st = sim.state
    return M.MAVLink_attitude_quaternion_message(_ms(sim), *st.q_frd_to_ned, *st.rates_frd_rad_s, [0.0] * 4)


def _local_position(sim: Simulation):
    st = sim.state
    return M.MAVLink_local_position_ned_message(_ms(sim), *st.pos_ned_m, *st.vel_ned_m_s)


def _global_position(sim: Simulation):
    st = sim.state
    lat, lon, alt = _geo(sim)
    vn, ve, vd = st.vel_ned_m_s
    hdg = int(round(math.degrees(st.euler_rad[2]) % 360.0 * 100)) % 36000
    return M.MAVLink_global_position_int_message(
        _ms(sim), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
        int(round(-st.pos_ned_m[2] * 1000)), int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)), hdg,
    )


def _gps_raw(sim: Simulation):
    st = sim.state
    lat, lon, alt = _geo(sim)
    vn, ve, _ = st.vel_ned_m_s
    cog = int(round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100)) % 36000
    return M.MAVLink_gps_raw_int_message(
        sim.t_us, 3, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), 70, 100,
        int(round(math.hypot(vn, ve) * 100)), cog, 16,
    )


def _ext_sys_state(sim: Simulation):
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, sim.commander.landed_state)


def _home(sim: Simulation):
    v = sim.cfg.vehicle
    return M.MAVLink_home_position_message(
        int(round(v.home_lat_deg * 1e7)), int(round(v.home_lon_deg * 1e7)), int(round(v.home_alt_m * 1000)),
        0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, sim.t_us,
    )


def _battery(sim: Simulation):
    b = sim.battery
    cells = sim.cfg.battery.cells
    cell_mv = int(b.voltage_v * 1000 / cells)
    voltages = [cell_mv] * cells + [65535] * (10 - cells)
    return M.MAVLink_battery_status_message(
        0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, voltages, int(b.current_a * 100),
        int(b.consumed_mah), -1, int(round(b.remaining * 100)),
    )


BUILDERS: dict[int, Callable[[Simulation], M.MAVLink_message]] = {
    M.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
    M.MAVLINK_MSG_ID_ATTITUDE: _attitude,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: _attitude_q,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: _gps_raw,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _ext_sys_state,
    M.MAVLINK_MSG_ID_HOME_POSITION: _home,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: _battery,
}


def build(msg_id: int, sim: Simulation) -> M.MAVLink_message | None:
    fn = BUILDERS.get(msg_id)
    return fn(sim) if fn else None


def autopilot_version(sysid: int) -> M.MAVLink_autopilot_version_message:
    uid = 0x46465100 + sysid  # "FFQ" + sysid: stable per instance
    return M.MAVLink_autopilot_version_message(
        CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid
    )


class StreamSchedule:
    """Per-link message intervals on the simulated clock (SET_MESSAGE_INTERVAL changes them)."""

    def __init__(self) -> None:
        self.interval_us: dict[int, int] = {k: int(1e6 / hz) for k, hz in DEFAULT_RATES_HZ.items()}
        self._next_us: dict[int, int] = {k: 0 for k in self.interval_us}

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAVLink semantics: 0 = default rate, -1 = stop, > 0 = interval. False if unknown id."""
        if msg_id not in BUILDERS:
            return False
        if interval_us == 0:
            hz = DEFAULT_RATES_HZ.get(msg_id)
            if hz:
                self.interval_us[msg_id] = int(1e6 / hz)
            else:
                self.interval_us.pop(msg_id, None)
        elif interval_us < 0:
            self.interval_us.pop(msg_id, None)
        else:
            self.interval_us[msg_id] = max(int(interval_us), 1000)  # at most 1 kHz
        self._next_us[msg_id] = 0
        return True

    def due(self, t_us: int) -> list[int]:
        out = []
        for msg_id, iv in self.interval_us.items():
            nxt = self._next_us.get(msg_id, 0)
            if t_us >= nxt:
                out.append(msg_id)
                nxt += iv
                self._next_us[msg_id] = nxt if nxt > t_us else t_us + iv  # skip missed slots, no bursts
        return out


def param_value(spec: ParamSpec, value: float, index: int, count: int) -> M.MAVLink_param_value_message:
    """PARAM_VALUE with PX4's bytewise encoding of integers into the float field."""
    if spec.type == INT32:
        wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
    else:
        wire = value
    return M.MAVLink_param_value_message(spec.name.encode(), wire, spec.type, count, index)


def decode_param(spec: ParamSpec, wire_value: float) -> float:
    if spec.type == INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
    return wire_value
