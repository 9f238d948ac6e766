"""The companion's MAVLink side: one pymavlink connection, latest telemetry, commands with ACKs.

Identifies as an onboard computer (HEARTBEAT type ONBOARD_CONTROLLER, autopilot INVALID, compid
191) once a second. Telemetry kept: HEARTBEAT (mode, armed), LOCAL_POSITION_NED,
ATTITUDE_QUATERNION, EXTENDED_SYS_STATE, SYS_STATUS, HOME_POSITION, STATUSTEXT. Every message's
``time_boot_ms`` is the autopilot's (simulated) clock; ``sim_ms`` is the latest seen.
"""
from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

__all__ = ["Telemetry", "AutopilotLink", "px4_mode"]

HEALTHY = 0x0000002F  # gyro, accel, mag, baro, GPS (what MAVSDK's health_all_ok reads)


def px4_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


@dataclass
class Telemetry:
    sysid: int | None = None
    armed: bool = False
    mode: tuple[int, int] = (0, 0)
    pos_ned_m: tuple[float, float, float] = (math.nan,) * 3
    vel_ned_m_s: tuple[float, float, float] = (math.nan,) * 3
    q_frd_to_ned: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    landed_state: int = 0
    healthy: bool = False
    home: bool = False
    sim_ms: int = -1
    pos_ms: int = -1
    last_rx_wall: float = 0.0
    texts: list[str] = field(default_factory=list)

    @property
    def offboard(self) -> bool:
        return self.mode == (6, 0)


class AutopilotLink:
    def __init__(self, url: str, sysid: int, compid: int) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid, dialect="common")
        self.tel = Telemetry()
        self._hb_next = 0.0
        self._acks: dict[int, int] = {}

    def close(self) -> None:
        self.conn.close()

    def fileno(self) -> int | None:
        """The link's file descriptor for ``select`` (UDP, TCP, serial), or None if it has none."""
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def heartbeat(self, now: float) -> None:
        if now >= self._hb_next:
            self._hb_next = now + 1.0
            self.conn.mav.heartbeat_send(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    def poll(self, timeout_s: float = 0.0) -> int:
        """Read what is waiting (blocking up to ``timeout_s`` for the first); returns the count."""
        n = 0
        deadline = time.monotonic() + timeout_s
        while True:
            wait = deadline - time.monotonic() if n == 0 else 0.0
            # pymavlink's recv_match returns before reading anything once its timeout has run
            # out (timeout=0 reads nothing), so a non-blocking read passes no timeout at all
            m = (self.conn.recv_match(blocking=True, timeout=wait) if wait > 0
                 else self.conn.recv_match(blocking=False))
            if m is None:
                return n
            n += 1
            self._on(m)

    def _on(self, m) -> None:
        t = self.tel
        if m.get_srcComponent() != 1 or m.get_type() == "BAD_DATA":
            return
        if t.sysid is None and m.get_type() == "HEARTBEAT":
            t.sysid = m.get_srcSystem()
            self.conn.target_system = t.sysid
        if m.get_srcSystem() != t.sysid:
            return
        t.last_rx_wall = time.monotonic()
        kind = m.get_type()
        if hasattr(m, "time_boot_ms"):
            t.sim_ms = max(t.sim_ms, m.time_boot_ms)
        if kind == "HEARTBEAT":
            t.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            t.mode = px4_mode(m.custom_mode)
        elif kind == "LOCAL_POSITION_NED":
            t.pos_ned_m, t.vel_ned_m_s, t.pos_ms = (m.x, m.y, m.z), (m.vx, m.vy, m.vz), m.time_boot_ms
        elif kind == "ATTITUDE_QUATERNION":
            t.q_frd_to_ned = (m.q1, m.q2, m.q3, m.q4)
        elif kind == "EXTENDED_SYS_STATE":
            t.landed_state = m.landed_state
        elif kind == "SYS_STATUS":
            t.healthy = (m.onboard_control_sensors_health & HEALTHY) == HEALTHY
        elif kind == "HOME_POSITION":
            t.home = True
        elif kind == "STATUSTEXT":
            t.texts.append(m.text)
        elif kind == "COMMAND_ACK":
            self._acks[m.command] = m.result

    def command(self, cmd: int, *params: float, timeout_s: float = 2.0, retries: int = 3) -> int | None:
        """COMMAND_LONG with MAVSDK's retry policy; returns MAV_RESULT or None on timeout."""
        p = list(params) + [math.nan] * (7 - len(params))
        for attempt in range(retries):
            self._acks.pop(cmd, None)
            self.conn.mav.command_long_send(self.tel.sysid or 1, 1, cmd, attempt, *p)
            deadline = time.monotonic() + timeout_s / retries
            while time.monotonic() < deadline:
                self.poll(0.02)
                if cmd in self._acks:
                    return self._acks.pop(cmd)
        return None

    def set_param(self, name: str, value: float) -> None:
        self.conn.mav.param_set_send(self.tel.sysid or 1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)

    def setpoint(self, time_boot_ms: int, vx: float, vy: float, z_ned_m: float, yaw_rad: float = 0.0) -> None:
        """Velocity xy + altitude hold, LOCAL_NED (mask: ignore x, y, vz, acceleration, yaw rate)."""
        mask = 1 | 2 | 32 | 64 | 128 | 256 | 2048
        self.conn.mav.set_position_target_local_ned_send(
            time_boot_ms & 0xFFFFFFFF, self.tel.sysid or 1, 1, M.MAV_FRAME_LOCAL_NED, mask,
            0.0, 0.0, z_ned_m, vx, vy, 0.0, 0.0, 0.0, 0.0, yaw_rad, 0.0)

    def statustext(self, severity: int, text: str) -> None:
        self.conn.mav.statustext_send(severity, text.encode()[:50])
