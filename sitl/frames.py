"""Frames, rotations and geodesy: every conversion the stack needs, in one tested module.

Conventions (see DESIGN.md "Frames, units, time"):
- World: local NED, origin at home on the ground, x north = course direction. Altitude = -z.
- Body: FRD (x forward, y right, z down).
- Camera: optical frame (x right, y down, z forward), on the nose looking along body x.
- Quaternions are Hamilton, scalar first ``(w, x, y, z)``; ``q_frd_to_ned`` rotates a body
  vector into NED: ``v_ned = R(q) @ v_frd``. Euler angles are the aerospace ZYX sequence
  (yaw, pitch, roll), as MAVLink ATTITUDE reports them.

Scalar helpers take and return plain floats or tuples because the 300 Hz control loop calls
them; numpy versions exist where whole arrays are converted (rendering, logs).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = [
    "EARTH_RADIUS_M",
    "euler_to_quat",
    "quat_to_euler",
    "quat_to_rotmat",
    "quat_rotate",
    "quat_multiply",
    "quat_normalize",
    "rotmat_to_quat",
    "body_to_ned_yaw_only",
    "R_CAM_FROM_BODY",
    "ned_to_geodetic",
    "geodetic_to_ned",
    "wrap_pi",
]

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

# PX4's map projection (lib/geo) uses this mean radius for its azimuthal-equidistant projection.
EARTH_RADIUS_M = 6_371_000.0

# Rotation taking body FRD vectors into the camera optical frame (x right, y down, z forward):
# cam_x = body_y, cam_y = body_z, cam_z = body_x.
R_CAM_FROM_BODY = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def euler_to_quat(roll_rad: float, pitch_rad: float, yaw_rad: float) -> Quat:
    """ZYX Euler angles to the quaternion q_frd_to_ned (w, x, y, z)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def quat_to_euler(q: Sequence[float]) -> Vec3:
    """Quaternion (w, x, y, z) to ZYX Euler angles (roll, pitch, yaw) in rad."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    sinp = max(-1.0, min(1.0, 2 * (w * y - z * x)))
    pitch = math.asin(sinp)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_normalize(q: Sequence[float]) -> Quat:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n == 0.0:
        raise ValueError("zero quaternion cannot be normalised")
    return (w / n, x / n, y / n, z / n)


def quat_multiply(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product a ⊗ b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_to_rotmat(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix R with v_ned = R @ v_frd, shape (3, 3)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotmat_to_quat(r: np.ndarray) -> Quat:
    """Inverse of :func:`quat_to_rotmat` (Shepperd's method), w >= 0."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    q = quat_normalize(q)
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


def quat_rotate(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """Rotate a body vector into NED with q_frd_to_ned (scalar fast path)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 * (q_vec x v); v' = v + w t + q_vec x t
    tx = 2 * (y * vz - z * vy)
    ty = 2 * (z * vx - x * vz)
    tz = 2 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def body_to_ned_yaw_only(v_body: Sequence[float], yaw_rad: float) -> Vec3:
    """Rotate an FRD vector into NED by yaw only, as PX4 does for BODY_NED velocity setpoints.

    The z component passes through unchanged (PX4 mavlink_receiver.cpp)."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return (c * v_body[0] - s * v_body[1], s * v_body[0] + c * v_body[1], v_body[2])


def ned_to_geodetic(
    north_m: float, east_m: float, down_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> tuple[float, float, float]:
    """Local NED (origin at home) to (lat_deg, lon_deg, alt_amsl_m).

    PX4's azimuthal-equidistant map projection (``lib/geo``), so PX4 tools agree with us
    to the centimetre over the course's 70 m."""
    x_rad = north_m / EARTH_RADIUS_M
    y_rad = east_m / EARTH_RADIUS_M
    c = math.sqrt(x_rad * x_rad + y_rad * y_rad)
    lat0 = math.radians(lat0_deg)
    lon0 = math.radians(lon0_deg)
    if c > 0.0:
        sin_c, cos_c = math.sin(c), math.cos(c)
        lat = math.asin(cos_c * math.sin(lat0) + (x_rad * sin_c * math.cos(lat0)) / c)
        lon = lon0 + math.atan2(
            y_rad * sin_c, c * math.cos(lat0) * cos_c - x_rad * math.sin(lat0) * sin_c
        )
    else:
        lat, lon = lat0, lon0
    return math.degrees(lat), math.degrees(lon), alt0_m - down_m


def geodetic_to_ned(
    lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float, lon0_deg: float, alt0_m: float
) -> Vec3:
    """Inverse of :func:`ned_to_geodetic`."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    cos_d_lon = math.cos(lon - lon0)
    arg = math.sin(lat0) * math.sin(lat) + math.cos(lat0) * math.cos(lat) * cos_d_lon
    arg = max(-1.0, min(1.0, arg))
    c = math.acos(arg)
    k = c / math.sin(c) if abs(c) > 0 else 1.0
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * cos_d_lon)
    east = k * math.cos(lat) * math.sin(lon - lon0)
    return north * EARTH_RADIUS_M, east * EARTH_RADIUS_M, alt0_m - alt_m
