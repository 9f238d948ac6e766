"""Zenoh message schema produced by perception: the frame (network-ready depth + BEM).

Key expression: ``fusionfly/<vehicle>/perception/frame`` (:func:`frame_key`), latest-only
(publisher congestion control DROP; consumers keep the newest frame, DESIGN.md "Zenoh bus").

What is sent (decision): the *network input*, not the native images, so the companion does no
image processing and needs no OpenCV. Both images are at the network size S × S (default
224, :func:`perception.bem.network_input`, the one function used everywhere), single channel
(the network repeats it to three channels):
- depth: z-depth normalised to [0, 1] by the clip range in the header,
  ``(d − depth_min_m) / (depth_max_m − depth_min_m)`` (1 = free up to the clip range), as
  IEEE float16 (step ≤ 2⁻¹¹ ≈ 4.9e-4, i.e. ≤ 1 cm at 20 m);
- BEM: 1 where the window's signed event count is non-zero, packed 8 pixels per byte with
  ``np.packbits`` (row-major, most significant bit first, the last byte zero-padded).

Binary layout, little endian, version 1 (:data:`FRAME_HEADER`, then the payload)::

    offset type     field
    0      u16      magic = 0xFF52
    2      u16      version = 1
    4      u32      seq                 frame counter of this perception process, starts at 0
    8      u64      t_us                simulated time of the VehicleState rendered (SITL clock), µs
    16     3 f64    pos_ned_m           vehicle CG position the frame was rendered from, NED
    40     4 f64    q_frd_to_ned        vehicle attitude (w, x, y, z), body FRD -> NED
    72     u16      size_px             S, the network image size
    74     u16      width_px            native camera width (the render resolution)
    76     u16      height_px           native camera height
    78     u16      n_subframes         sub-frames rendered for this window (0: first frame
                                        after a (re)start, whose BEM is all zero)
    80     f32      depth_min_m         clip range of the normalisation
    84     f32      depth_max_m
    88     S·S f16  depth               row-major, [0, 1]
    ...    ⌈S·S/8⌉ u8  bem              np.packbits of the row-major S·S mask

The pose is the vehicle's; the camera pose follows from the mount in
:class:`perception.camera.CameraConfig`. :meth:`PerceptionFrame.decode` raises
:class:`FrameDecodeError` naming what is wrong (length, magic, version, size, values).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

__all__ = ["PerceptionFrame", "FRAME_HEADER", "FRAME_MAGIC", "FRAME_VERSION", "FrameDecodeError",
           "frame_key", "payload_size"]

FRAME_MAGIC = 0xFF52
FRAME_VERSION = 1
FRAME_HEADER = struct.Struct("<HHIQ3d4dHHHHff")
assert FRAME_HEADER.size == 88


def frame_key(vehicle: str) -> str:
    return f"fusionfly/{vehicle}/perception/frame"


def payload_size(size_px: int) -> int:
    """Total message bytes for network size S."""
    return FRAME_HEADER.size + 2 * size_px * size_px + (size_px * size_px + 7) // 8


class FrameDecodeError(ValueError):
    """A frame payload that is not a valid version-1 perception frame."""


@dataclass(frozen=True, eq=False)
class PerceptionFrame:
    """One frame: network-ready depth (S, S) float16 in [0, 1] and BEM (S, S) uint8 {0, 1}."""

    seq: int
    t_us: int
    pos_ned_m: tuple[float, float, float]
    q_frd_to_ned: tuple[float, float, float, float]
    depth: np.ndarray  # (S, S) float16, normalised z-depth in [0, 1]
    bem: np.ndarray  # (S, S) uint8 in {0, 1}
    width_px: int = 320
    height_px: int = 240
    n_subframes: int = 0
    depth_min_m: float = 0.1
    depth_max_m: float = 20.0

    @property
    def size_px(self) -> int:
        return int(self.depth.shape[0])

    def depth_m(self) -> np.ndarray:
        """Depth (S, S) float32 in metres (undoing the normalisation)."""
        d = self.depth.astype(np.float32)
        return np.float32(self.depth_min_m) + d * np.float32(self.depth_max_m - self.depth_min_m)

    def network_inputs(self) -> tuple[np.ndarray, np.ndarray]:
        """``(depth, bem)``, each (3, S, S) float32: the student network's two inputs."""
        d = self.depth.astype(np.float32)
        b = self.bem.astype(np.float32)
        return np.repeat(d[None], 3, axis=0), np.repeat(b[None], 3, axis=0)

    def encode(self) -> bytes:
        s = self.size_px
        depth, bem = np.asarray(self.depth), np.asarray(self.bem)
        if depth.shape != (s, s) or bem.shape != (s, s):
            raise ValueError(f"frame depth {depth.shape} and BEM {bem.shape} must both be ({s}, {s})")
        if not 1 <= s <= 0xFFFF:
            raise ValueError(f"frame size {s} px does not fit the header")
        head = FRAME_HEADER.pack(FRAME_MAGIC, FRAME_VERSION, self.seq & 0xFFFFFFFF, int(self.t_us),
                                 *map(float, self.pos_ned_m), *map(float, self.q_frd_to_ned), s,
                                 self.width_px, self.height_px, self.n_subframes, self.depth_min_m,
                                 self.depth_max_m)
        return b"".join((head, depth.astype("<f2").tobytes(), np.packbits(bem != 0).tobytes()))

    @classmethod
    def decode(cls, payload: bytes | bytearray | memoryview) -> "PerceptionFrame":
        buf = bytes(payload)
        if len(buf) < FRAME_HEADER.size:
            raise FrameDecodeError(f"perception frame payload has {len(buf)} bytes, shorter than "
                                   f"its {FRAME_HEADER.size}-byte header")
        f = FRAME_HEADER.unpack_from(buf)
        if f[0] != FRAME_MAGIC:
            raise FrameDecodeError(f"bad perception frame magic {f[0]:#06x}, expected {FRAME_MAGIC:#06x}")
        if f[1] != FRAME_VERSION:
            raise FrameDecodeError(f"perception frame version {f[1]}, this decoder reads version {FRAME_VERSION}")
        s = f[11]
        if s == 0:
            raise FrameDecodeError("perception frame size_px is 0")
        if len(buf) != payload_size(s):
            raise FrameDecodeError(f"perception frame payload has {len(buf)} bytes, expected "
                                   f"{payload_size(s)} for size_px={s}")
        if not (math.isfinite(f[15]) and math.isfinite(f[16]) and 0 < f[15] < f[16]):
            raise FrameDecodeError(f"perception frame clip range {f[15]}..{f[16]} m is invalid")
        off = FRAME_HEADER.size
        depth = np.frombuffer(buf, "<f2", s * s, off).reshape(s, s).astype(np.float16)
        bits = np.frombuffer(buf, np.uint8, (s * s + 7) // 8, off + 2 * s * s)
        bem = np.unpackbits(bits, count=s * s).reshape(s, s)
        return cls(seq=f[2], t_us=f[3], pos_ned_m=tuple(f[4:7]), q_frd_to_ned=tuple(f[7:11]), depth=depth,
                   bem=bem, width_px=f[12], height_px=f[13], n_subframes=f[14], depth_min_m=f[15],
                   depth_max_m=f[16])

    @classmethod
    def from_network_input(cls, seq: int, t_us: int, pos_ned_m, q_frd_to_ned, net_depth: np.ndarray,
                           net_bem: np.ndarray, *, width_px: int, height_px: int, n_subframes: int,
                           depth_min_m: float, depth_max_m: float) -> "PerceptionFrame":
        """From :func:`perception.bem.network_input`'s (3, S, S) or (S, S) arrays."""
        d = np.asarray(net_depth)
        b = np.asarray(net_bem)
        d, b = (d[0] if d.ndim == 3 else d), (b[0] if b.ndim == 3 else b)
        return cls(seq, int(t_us), tuple(map(float, pos_ned_m)), tuple(map(float, q_frd_to_ned)),
                   d.astype(np.float16), (b != 0).astype(np.uint8), width_px, height_px, n_subframes,
                   float(depth_min_m), float(depth_max_m))
