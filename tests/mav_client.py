"""A small pymavlink ground station for tests: QGC's or a companion's side of the wire."""
from __future__ import annotations

import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

NAN = math.nan


class GroundStation:
    def __init__(self, port: int, sysid: int = 255, compid: int = 190) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=sysid, source_component=compid, dialect="common"
        )
        self.target = None

    def close(self) -> None:
        self.conn.close()

    def wait_heartbeat(self, timeout_s: float = 10.0, sysid: int | None = None):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            hb = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if hb is not None and hb.get_srcComponent() == 1 and (sysid is None or hb.get_srcSystem() == sysid):
                self.target = hb.get_srcSystem()
                return hb
        raise TimeoutError("no autopilot heartbeat")

    def recv(self, msg_type, timeout_s: float = 5.0, cond=None):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.conn.recv_match(type=msg_type, blocking=True, timeout=0.2)
            if m is not None and (self.target is None or m.get_srcSystem() == self.target) and (cond is None or cond(m)):
                return m
        raise TimeoutError(f"no {msg_type} within {timeout_s} s")

    def request(self, send, reply_type: str, cond, timeout_s: float, attempts: int):
        """``send(attempt)`` until a ``reply_type`` message meeting ``cond`` arrives, as QGC and
        MAVSDK retry: on a loaded machine a burst of telemetry can overflow this socket's
        buffer and take the reply with it. Raises TimeoutError after the last attempt."""
        for attempt in range(attempts):
            send(attempt)
            try:
                return self.recv(reply_type, timeout_s, cond=cond)
            except TimeoutError:
                if attempt == attempts - 1:
                    raise
        raise ValueError(f"attempts must be >= 1, got {attempts}")

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0, target_system: int | None = None,
                attempts: int = 3):
        """COMMAND_LONG with retries (the confirmation field counts the attempt); returns the ACK."""
        p = list(params) + [0.0] * (7 - len(params))
        return self.request(lambda k: self.conn.mav.command_long_send(target_system or self.target, 1, cmd, k, *p),
                            "COMMAND_ACK", lambda m: m.command == cmd, timeout_s, attempts)

    def param_set(self, name: str, value: float, *, timeout_s: float = 2.0, target_system: int | None = None,
                  attempts: int = 3):
        """PARAM_SET, resent until the PARAM_VALUE echo arrives; returns the echo."""
        return self.request(lambda _: self.conn.mav.param_set_send(target_system or self.target, 1, name.encode(), value,
                                                                   M.MAV_PARAM_TYPE_REAL32),
                            "PARAM_VALUE", lambda m: m.param_id == name, timeout_s, attempts)

    def set_mode(self, main: int, sub: int = 0):
        return self.command(M.MAV_CMD_DO_SET_MODE, 1 | 128, main, sub)

    def velocity_ned(self, vn: float, ve: float, vd: float, time_boot_ms: int = 0) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            time_boot_ms, self.target, 1, M.MAV_FRAME_LOCAL_NED, 0x9C7 | 1024, 0, 0, 0, vn, ve, vd, 0, 0, 0, 0, 0
        )

    def mode_of(self, hb) -> tuple[int, int]:
        return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF

    def wait_mode(self, main: int, sub: int = 0, timeout_s: float = 10.0):
        return self.recv("HEARTBEAT", timeout_s, cond=lambda m: m.get_srcComponent() == 1 and self.mode_of(m) == (main, sub))

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass


def custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)
