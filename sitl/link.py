"""A PX4-SITL-style UDP MAVLink link, and the .tlog writer.

Each link owns one UDP socket bound to a local port and streams to a default remote
(``127.0.0.1:14540`` for the API link, ``:14550`` for the GCS link) from boot: the vehicle sends
first. Like PX4 ``Mavlink::init_udp`` the link re-targets to the source of the latest datagram,
which also serves clients that send first (``udpout://127.0.0.1:14580``).

Incoming datagrams are parsed with pymavlink in robust mode: a malformed datagram becomes a
counted drop, never an exception. Drops are logged at most once per second per reason.
"""
from __future__ import annotations

import logging
import socket
import struct
import time
from collections import Counter
from pathlib import Path
from typing import BinaryIO

from pymavlink.dialects.v20 import common as mavlink

__all__ = ["UdpLink", "TlogWriter", "REMOTE_TIMEOUT_S"]

log = logging.getLogger("sitl.link")
# Decision (beyond PX4): a re-targeted remote that stays silent this long is dropped and the link
# streams to its default remote again, so a vanished client (or a stray sender) cannot capture
# the link for ever. MAVSDK forgets a silent vehicle after 10 s; we forget a silent client sooner.
REMOTE_TIMEOUT_S = 5.0


class TlogWriter:
    """MAVLink telemetry log as QGC/MAVProxy write it: per message an 8-byte big-endian unix
    timestamp in microseconds followed by the raw frame. Opens with ``mavlogdump.py`` and QGC."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._f: BinaryIO = open(path, "ab")

    def write(self, frame: bytes) -> None:
        self._f.write(struct.pack(">Q", int(time.time() * 1e6)) + frame)

    def close(self) -> None:
        self._f.close()


class UdpLink:
    def __init__(
        self,
        name: str,
        local: tuple[str, int],
        remote: tuple[str, int],
        sysid: int,
        compid: int = 1,
        tlog: TlogWriter | None = None,
    ) -> None:
        self.name = name
        self.local = local
        self.remote = remote
        self.default_remote = remote
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(local)
        except OSError as e:
            self.sock.close()
            raise OSError(e.errno, f"{name} link: cannot bind UDP {local[0]}:{local[1]}: {e.strerror}") from None
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.tlog = tlog
        self.drops: Counter[str] = Counter()
        self.rx_count = 0
        self.tx_count = 0
        self._last_drop_log = 0.0
        self._last_rx = 0.0

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, msg: mavlink.MAVLink_message) -> None:
        frame = msg.pack(self.mav)
        self.send_frame(frame)

    def send_frame(self, frame: bytes) -> None:
        try:
            self.sock.sendto(frame, self.remote)
            self.tx_count += 1
        except OSError:
            self.drops["send-error"] += 1  # nobody listening (ICMP port unreachable): fine for UDP
        if self.tlog is not None:
            self.tlog.write(frame)

    def drop(self, reason: str) -> None:
        self.drops[reason] += 1
        now = time.monotonic()
        if now - self._last_drop_log > 1.0:
            self._last_drop_log = now
            log.info("%s link dropped: %s", self.name, dict(self.drops))

    def receive(self) -> list[mavlink.MAVLink_message]:
        """Read every pending datagram; return the well-formed messages."""
        out: list[mavlink.MAVLink_message] = []
        if self.remote != self.default_remote and time.monotonic() - self._last_rx > REMOTE_TIMEOUT_S:
            log.info("%s link: %s:%d silent for %.0f s, back to %s:%d", self.name, *self.remote, REMOTE_TIMEOUT_S, *self.default_remote)
            self.remote = self.default_remote
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                self.drop("recv-error")  # e.g. ECONNREFUSED reported for an earlier sendto
                continue
            self.remote = addr  # re-target to the latest sender, as PX4 does
            self._last_rx = time.monotonic()
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:  # pymavlink raises on some corrupt v2 headers even in robust mode
                self.drop("malformed")
                self.mav.buf = bytearray()
                self.mav.buf_index = 0
                continue
            if len(self.mav.buf) - self.mav.buf_index > 0:
                # A datagram carries whole frames; a partial tail is garbage, not a frame to finish.
                self.drop("truncated")
                self.mav.buf = bytearray()
                self.mav.buf_index = 0
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.drop("malformed")
                    continue
                if m.get_type().startswith("UNKNOWN"):
                    self.drop("unknown-message")
                    continue
                if self.tlog is not None:
                    self.tlog.write(m.get_msgbuf())
                self.rx_count += 1
                out.append(m)

    def close(self) -> None:
        self.sock.close()
