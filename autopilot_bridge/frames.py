"""Latest-only perception frames from Zenoh (``fusionfly/<vehicle>/perception/frame``).

The subscriber callback decodes each payload and replaces the previous frame: a companion that
falls behind drops old frames, never queues them (DESIGN.md). Bad payloads are counted and
logged, never raised into the loop.

Each accepted frame also writes one byte to a pipe, so the companion's loop can sleep in one
``select`` on the pipe and the MAVLink socket together (:meth:`LatestFrame.wait` with
``also_fds``). Why (session 9): with a sleep on the frame alone, the telemetry sent at a
control instant (about 2 ms before that instant's frame, which perception still has to
render) was often parsed only after the frame had woken the loop, on the frame-to-setpoint
path; woken by the socket, the loop parses it while perception renders.
"""
from __future__ import annotations

import logging
import os
import select
import threading
import time
from dataclasses import dataclass

import numpy as np
import zenoh

from perception.msgs import FrameDecodeError, PerceptionFrame, frame_key
from sitl.bus import zenoh_config

__all__ = ["Frame", "LatestFrame"]

log = logging.getLogger("autopilot_bridge.frames")


@dataclass(frozen=True)
class Frame:
    seq: int
    t_us: int
    depth: np.ndarray  # (3, S, S) float32 in [0, 1]
    bem: np.ndarray  # (3, S, S) float32 in {0, 1}
    arrival_s: float = float("nan")  # time.perf_counter() when the payload reached this process
    camera_px: tuple[int, int] | None = None  # the native camera's (width, height), from the message


def to_network(msg: PerceptionFrame, arrival_s: float = float("nan")) -> Frame:
    depth, bem = msg.network_inputs()
    return Frame(msg.seq, msg.t_us, depth, bem, arrival_s, (msg.width_px, msg.height_px))


class LatestFrame:
    def __init__(self, vehicle: str, connect: tuple[str, ...] = (), listen: tuple[str, ...] = ()) -> None:
        self._lock = threading.Lock()
        # one byte per accepted frame, drained by wait(): the "new frame" signal, and what the
        # loop's select sleeps on
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._frame: Frame | None = None
        self.received = 0
        self.bad = 0
        self.session = zenoh.open(zenoh_config(connect, listen))
        self._sub = self.session.declare_subscriber(frame_key(vehicle), self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        arrival = time.perf_counter()
        try:
            frame = to_network(PerceptionFrame.decode(sample.payload.to_bytes()), arrival)
        except FrameDecodeError as e:
            self.bad += 1
            log.warning("dropped a bad perception frame: %s", e)
            return
        with self._lock:
            if self._frame is None or frame.t_us >= self._frame.t_us:
                self._frame = frame
                try:
                    os.write(self._wake_w, b"\0")
                except (BlockingIOError, OSError):  # full (bytes are waiting anyway) or closed
                    pass
            self.received += 1

    def wait(self, timeout_s: float, also_fds: tuple[int, ...] = ()) -> bool:
        """Block until a new frame arrives, one of ``also_fds`` is readable, or ``timeout_s``
        passes; True if a new frame arrived since the last call."""
        try:
            select.select([self._wake_r, *also_fds], [], [], timeout_s)
        except InterruptedError:
            pass
        got = False
        try:
            while os.read(self._wake_r, 4096):
                got = True
        except BlockingIOError:
            pass
        return got

    def latest(self) -> Frame | None:
        with self._lock:
            return self._frame

    def close(self) -> None:
        try:
            self._sub.undeclare()
        finally:
            self.session.close()
            os.close(self._wake_r)
            os.close(self._wake_w)
