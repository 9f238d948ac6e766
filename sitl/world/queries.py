"""Clearance queries: signed distance from vehicle spheres to obstacles, ground and course box.

Definitions (all distances in metres, negative = penetration):
- sphere obstacle: ``|p - c| - r``;
- vertical cylinder (solid, altitude 0 .. h): the exact signed distance to a capped cylinder,
  ``min(max(dr, dh), 0) + |(max(dr, 0), max(dh, 0))|`` with ``dr = |p_xy - c_xy| - r`` and
  ``dh = max(alt - h, -alt)``;
- ground: the altitude ``-z`` (the plane z = 0);
- course box: the distance to the nearest face, ``min(x - x_min, x_max - x, y - y_min,
  y_max - y, alt - alt_min, alt_max - alt)`` (negative outside).
The clearance is the minimum of the included terms minus the vehicle radius. Work is chunked
so memory stays bounded for many positions × many obstacles.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from sitl.world.scene import CourseBox, ObstacleSnapshot

__all__ = ["clearance_to_obstacles"]

_MAX_PAIRS = 1 << 21  # positions × obstacles evaluated per chunk


def _min_sphere_distance(p: np.ndarray, c: np.ndarray, r: np.ndarray) -> np.ndarray:
    out = np.full(len(p), np.inf)
    if len(c) == 0:
        return out
    step = max(1, _MAX_PAIRS // len(c))
    for i in range(0, len(p), step):
        d = p[i:i + step, None, :] - c[None, :, :]
        dist = np.sqrt(np.einsum("pnk,pnk->pn", d, d)) - r[None, :]
        out[i:i + step] = dist.min(axis=1)
    return out


def _min_cylinder_distance(p: np.ndarray, cxy: np.ndarray, r: np.ndarray, h: np.ndarray) -> np.ndarray:
    out = np.full(len(p), np.inf)
    if len(cxy) == 0:
        return out
    step = max(1, _MAX_PAIRS // len(cxy))
    for i in range(0, len(p), step):
        q = p[i:i + step]
        dxy = q[:, None, :2] - cxy[None, :, :]
        dr = np.sqrt(np.einsum("pnk,pnk->pn", dxy, dxy)) - r[None, :]
        alt = -q[:, 2:3]
        dh = np.maximum(alt - h[None, :], -alt)
        inside = np.minimum(np.maximum(dr, dh), 0.0)
        outside = np.hypot(np.maximum(dr, 0.0), np.maximum(dh, 0.0))
        out[i:i + step] = (inside + outside).min(axis=1)
    return out


def clearance_to_obstacles(
    snap: "ObstacleSnapshot",
    course: "CourseBox",
    pos_ned_m: np.ndarray,
    vehicle_radius_m: float,
    *,
    include_bounds: bool = True,
    include_ground: bool = True,
) -> np.ndarray:
    """Signed clearance (P,) for positions (P, 3) against one obstacle snapshot."""
    p = np.asarray(pos_ned_m, dtype=np.float64)
    if p.ndim == 1:
        p = p.reshape(1, -1)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"pos_ned_m must have shape (P, 3), got {np.shape(pos_ned_m)}")
    if not np.all(np.isfinite(p)):
        raise ValueError("pos_ned_m must be finite")
    if not (np.isfinite(vehicle_radius_m) and vehicle_radius_m >= 0):
        raise ValueError(f"vehicle_radius_m must be >= 0, got {vehicle_radius_m}")
    d = np.minimum(
        _min_sphere_distance(p, snap.sphere_centers_ned_m, snap.sphere_radii_m),
        _min_cylinder_distance(p, snap.cylinder_centers_xy_m, snap.cylinder_radii_m,
                               snap.cylinder_heights_m),
    )
    alt = -p[:, 2]
    if include_ground:
        d = np.minimum(d, alt)
    if include_bounds:
        faces = np.stack([
            p[:, 0] - course.x_min_m, course.x_max_m - p[:, 0],
            p[:, 1] - course.y_min_m, course.y_max_m - p[:, 1],
            alt - course.alt_min_m, course.alt_max_m - alt,
        ])
        d = np.minimum(d, faces.min(axis=0))
    return d - vehicle_radius_m
