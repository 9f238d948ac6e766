"""Zenoh message schemas produced by the SITL: vehicle ground truth and scene.

Key expressions (one tree per vehicle, DESIGN.md "Zenoh bus"):

- ``fusionfly/<vehicle>/sim/state``: :class:`VehicleState`, binary, layout :data:`STATE_STRUCT`.
- ``fusionfly/<vehicle>/sim/scene``: queryable; the reply payload is the scene file (UTF-8 JSON,
  the same document ``sitl.world.scene`` saves and loads).

``VehicleState`` binary layout (little endian, 148 bytes, version 1)::

    offset type     field
    0      u16      magic = 0xFF51
    2      u16      version = 1
    4      u32      seq                 publication counter, starts at 0
    8      u64      t_us                simulated time since boot (the SITL clock), µs
    16     3 f64    pos_ned_m           CG position, local NED, origin = ground under home
    40     3 f64    vel_ned_m_s         CG velocity, NED
    64     4 f64    q_frd_to_ned        attitude quaternion (w, x, y, z), body FRD -> NED
    96     3 f64    rates_frd_rad_s     body rates p, q, r
    120    3 f64    acc_ned_m_s2        CG acceleration in NED (kinematic, gravity excluded)
    144    u8       armed               0/1
    145    u8       nav_state           sitl.commander.NavState value
    146    u8       landed              0/1 (land detector)
    147    u8       collided            0/1 (latched once the vehicle touched an obstacle)

NaN marks an unknown float. The layout is declared once, here, as a ``struct.Struct``.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass

__all__ = ["VehicleState", "STATE_STRUCT", "state_key", "scene_key", "StateDecodeError"]

STATE_MAGIC = 0xFF51
STATE_VERSION = 1
STATE_STRUCT = struct.Struct("<HHIQ3d3d4d3d3dBBBB")
assert STATE_STRUCT.size == 148


def state_key(vehicle: str) -> str:
    return f"fusionfly/{vehicle}/sim/state"


def scene_key(vehicle: str) -> str:
    return f"fusionfly/{vehicle}/sim/scene"


class StateDecodeError(ValueError):
    """A state payload that is not a version-1 VehicleState."""


@dataclass(frozen=True)
class VehicleState:
    t_us: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    q_frd_to_ned: tuple[float, float, float, float]
    rates_frd_rad_s: tuple[float, float, float]
    acc_ned_m_s2: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    armed: bool = False
    nav_state: int = 0
    landed: bool = True
    collided: bool = False
    seq: int = 0

    def encode(self) -> bytes:
        return STATE_STRUCT.pack(
            STATE_MAGIC,
            STATE_VERSION,
            self.seq & 0xFFFFFFFF,
            self.t_us,
            *self.pos_ned_m,
            *self.vel_ned_m_s,
            *self.q_frd_to_ned,
            *self.rates_frd_rad_s,
            *self.acc_ned_m_s2,
            int(self.armed),
            int(self.nav_state),
            int(self.landed),
            int(self.collided),
        )

    @classmethod
    def decode(cls, payload: bytes) -> "VehicleState":
        if len(payload) != STATE_STRUCT.size:
            raise StateDecodeError(
                f"vehicle state payload has {len(payload)} bytes, expected {STATE_STRUCT.size}"
            )
        f = STATE_STRUCT.unpack(payload)
        if f[0] != STATE_MAGIC or f[1] != STATE_VERSION:
            raise StateDecodeError(f"bad vehicle state header magic={f[0]:#x} version={f[1]}")
        return cls(
            seq=f[2],
            t_us=f[3],
            pos_ned_m=tuple(f[4:7]),
            vel_ned_m_s=tuple(f[7:10]),
            q_frd_to_ned=tuple(f[10:14]),
            rates_frd_rad_s=tuple(f[14:17]),
            acc_ned_m_s2=tuple(f[17:20]),
            armed=bool(f[20]),
            nav_state=f[21],
            landed=bool(f[22]),
            collided=bool(f[23]),
        )
