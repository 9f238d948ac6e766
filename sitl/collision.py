"""Collision monitoring at the physics rate, cheap enough for 300 Hz with hundreds of obstacles.

Broad phase once per window (10 physics steps by default): take the obstacle snapshots at the
window's start and end and keep the obstacles the vehicle could reach within the window (its
travel, the obstacle's own travel and a margin). Narrow phase every step, in plain Python over
those few candidates: the exact signed distances of ``sitl.world.queries`` (sphere ``|p-c|-r``,
capped vertical cylinder), with dynamic centres interpolated linearly inside the window (for the
±5 m/s² random-acceleration group the interpolation error over 33 ms is below a millimetre).
Only obstacles are checked here; ground contact is JSBSim's, and the course box is the runner's.
"""
from __future__ import annotations

import math
from typing import Protocol

import numpy as np

__all__ = ["ObstacleWorld", "CollisionMonitor"]

_MARGIN_M = 1.0


class ObstacleWorld(Protocol):
    def obstacles_at(self, t_s: float):  # -> sitl.world.ObstacleSnapshot
        ...


class CollisionMonitor:
    def __init__(self, world: ObstacleWorld, vehicle_radius_m: float, dt_s: float, window_steps: int = 10) -> None:
        self.world = world
        self.radius_m = vehicle_radius_m
        self.window_s = dt_s * window_steps
        self._t_end_s = -math.inf
        self._spheres: list[tuple[float, float, float, float, float, float, float]] = []
        self._cylinders: list[tuple[float, float, float, float]] = []
        self._t0_s = 0.0

    def _broad_phase(self, pos: tuple[float, float, float], speed_m_s: float, t_s: float) -> None:
        t1 = t_s + self.window_s
        a, b = self.world.obstacles_at(t_s), self.world.obstacles_at(t1)
        reach = speed_m_s * self.window_s + self.radius_m + _MARGIN_M
        p = np.asarray(pos)
        c0, c1, r = a.sphere_centers_ned_m, b.sphere_centers_ned_m, a.sphere_radii_m
        self._spheres = []
        if len(r):
            move = np.linalg.norm(c1 - c0, axis=1)
            near = np.linalg.norm(c0 - p, axis=1) - r - move < reach
            self._spheres = [(*c0[i], *(c1[i] - c0[i]), r[i]) for i in np.flatnonzero(near)]
        cxy, cr, ch = a.cylinder_centers_xy_m, a.cylinder_radii_m, a.cylinder_heights_m
        self._cylinders = []
        if len(cr):
            near = np.linalg.norm(cxy - p[:2], axis=1) - cr < reach
            self._cylinders = [(cxy[i, 0], cxy[i, 1], cr[i], ch[i]) for i in np.flatnonzero(near)]
        self._t0_s, self._t_end_s = t_s, t1

    def clearance(self, pos: tuple[float, float, float], vel: tuple[float, float, float], t_s: float) -> float:
        """Signed clearance of the vehicle sphere to the nearest obstacle (inf when none near)."""
        if t_s >= self._t_end_s:
            self._broad_phase(pos, math.sqrt(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2), t_s)
        alpha = (t_s - self._t0_s) / self.window_s
        x, y, z = pos
        best = math.inf
        for cx, cy, cz, dx, dy, dz, r in self._spheres:
            d = math.sqrt((x - cx - dx * alpha) ** 2 + (y - cy - dy * alpha) ** 2 + (z - cz - dz * alpha) ** 2) - r
            if d < best:
                best = d
        alt = -z
        for cx, cy, r, h in self._cylinders:
            dr = math.hypot(x - cx, y - cy) - r
            dh = max(alt - h, -alt)
            d = min(max(dr, dh), 0.0) + math.hypot(max(dr, 0.0), max(dh, 0.0))
            if d < best:
                best = d
        return best - self.radius_m
