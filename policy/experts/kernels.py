"""Compiled (numba) clearance kernels for the experts' candidate check.

The same geometry as the numpy formulation in :mod:`policy.experts.common` (kept there as the
reference the tests compare against), as single-threaded loops over (path piece, nearby
obstacle) that write a per-piece minimum into a caller-owned array: no (pieces × obstacles × 3)
temporaries. The static kernels find each piece's nearby obstacles themselves (binary search
on the x-sorted arrays, then a box test); :func:`dynamic_min` takes the moving spheres the
caller's broad phase kept. Each *lowers* ``out`` in place, so the groups chain into one array.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["static_pieces", "spheres_min", "cylinders_min", "dynamic_min"]

_JIT = dict(cache=True, nogil=True, error_model="numpy")


@njit(**_JIT)
def spheres_min(a: np.ndarray, b: np.ndarray, xs: np.ndarray, c: np.ndarray, r: np.ndarray, r_max: float,
                pad: float, out: np.ndarray) -> None:
    """out[m] = min(out[m], min_n |piece a[m]→b[m], c[n]| − r[n]) over the spheres (N, 3), sorted by
    x (``xs`` = their x, for the binary search), whose surface comes within ``pad`` of the
    piece's box; farther ones could only give a clearance above ``pad`` (so the result is exact
    below ``pad`` and ≥ ``pad`` above it)."""
    for m in range(a.shape[0]):
        ax, ay, az = a[m, 0], a[m, 1], a[m, 2]
        gx, gy, gz = b[m, 0] - ax, b[m, 1] - ay, b[m, 2] - az
        gg = gx * gx + gy * gy + gz * gz
        ylo, yhi = min(ay, b[m, 1]) - pad, max(ay, b[m, 1]) + pad
        zlo, zhi = min(az, b[m, 2]) - pad, max(az, b[m, 2]) + pad
        xhi = max(ax, b[m, 0]) + pad + r_max
        best = out[m]
        for n in range(np.searchsorted(xs, min(ax, b[m, 0]) - pad - r_max), c.shape[0]):
            cx = c[n, 0]
            if cx > xhi:
                break
            rn = r[n]
            if c[n, 1] < ylo - rn or c[n, 1] > yhi + rn or c[n, 2] < zlo - rn or c[n, 2] > zhi + rn:
                continue
            ex, ey, ez = cx - ax, c[n, 1] - ay, c[n, 2] - az
            s = 0.0
            if gg > 1e-24:
                s = min(max((ex * gx + ey * gy + ez * gz) / gg, 0.0), 1.0)
            qx, qy, qz = ex - s * gx, ey - s * gy, ez - s * gz
            d = math.sqrt(qx * qx + qy * qy + qz * qz) - rn
            if d < best:
                best = d
        out[m] = best


@njit(**_JIT)
def cylinders_min(a: np.ndarray, b: np.ndarray, xs: np.ndarray, cxy: np.ndarray, r: np.ndarray, h: np.ndarray,
                  r_max: float, pad: float, out: np.ndarray) -> None:
    """Vertical trunks (centre xy (N, 2) sorted by x, radius, height m): the horizontal
    piece-to-axis distance minus the radius; a piece entirely above a trunk's top clears it by
    the hypotenuse of that distance (floored at 0) and the height difference. Pieces are NED
    (altitude = −z). Trunks farther than ``pad`` from the piece's box are skipped (as spheres_min)."""
    for m in range(a.shape[0]):
        ax, ay = a[m, 0], a[m, 1]
        gx, gy = b[m, 0] - ax, b[m, 1] - ay
        gg = gx * gx + gy * gy
        ylo, yhi = min(ay, b[m, 1]) - pad, max(ay, b[m, 1]) + pad
        xhi = max(ax, b[m, 0]) + pad + r_max
        low_alt = min(-a[m, 2], -b[m, 2])
        best = out[m]
        for n in range(np.searchsorted(xs, min(ax, b[m, 0]) - pad - r_max), cxy.shape[0]):
            if cxy[n, 0] > xhi:
                break
            rn = r[n]
            if cxy[n, 1] < ylo - rn or cxy[n, 1] > yhi + rn:
                continue
            ex, ey = cxy[n, 0] - ax, cxy[n, 1] - ay
            s = 0.0
            if gg > 1e-24:
                s = min(max((ex * gx + ey * gy) / gg, 0.0), 1.0)
            qx, qy = ex - s * gx, ey - s * gy
            d = math.sqrt(qx * qx + qy * qy) - rn
            above = low_alt - h[n]
            if above > 0.0:
                d = math.hypot(max(d, 0.0), above)
            if d < best:
                best = d
        out[m] = best


@njit(**_JIT)
def dynamic_min(pos: np.ndarray, lattice_x: np.ndarray, table: np.ndarray, k0: int, r: np.ndarray,
                out: np.ndarray) -> None:
    """Moving spheres against each candidate's predicted flight.

    pos (C, J+1, 3): vehicle samples; lattice_x (C, J+1): their times in lattice steps;
    table (K, N, 3): obstacle centres at lattice steps k0 .. k0+K−1 (linearly interpolated in
    between); out (C, J). Between two samples both the vehicle and the obstacle move linearly,
    so the closest approach in an interval is the distance of the relative segment to 0 (exact)."""
    C, J1 = lattice_x.shape
    N = table.shape[1]
    for ci in range(C):
        for j in range(J1 - 1):
            x0, x1 = lattice_x[ci, j], lattice_x[ci, j + 1]
            i0, i1 = int(math.floor(x0 + 1e-9)), int(math.floor(x1 + 1e-9))
            f0, f1 = x0 - i0, x1 - i1
            i0 -= k0
            i1 -= k0
            best = out[ci, j]
            for n in range(N):
                ex = pos[ci, j, 0] - ((1.0 - f0) * table[i0, n, 0] + f0 * table[i0 + 1, n, 0])
                ey = pos[ci, j, 1] - ((1.0 - f0) * table[i0, n, 1] + f0 * table[i0 + 1, n, 1])
                ez = pos[ci, j, 2] - ((1.0 - f0) * table[i0, n, 2] + f0 * table[i0 + 1, n, 2])
                gx = pos[ci, j + 1, 0] - ((1.0 - f1) * table[i1, n, 0] + f1 * table[i1 + 1, n, 0]) - ex
                gy = pos[ci, j + 1, 1] - ((1.0 - f1) * table[i1, n, 1] + f1 * table[i1 + 1, n, 1]) - ey
                gz = pos[ci, j + 1, 2] - ((1.0 - f1) * table[i1, n, 2] + f1 * table[i1 + 1, n, 2]) - ez
                gg = gx * gx + gy * gy + gz * gz
                s = 0.0
                if gg > 1e-24:
                    s = min(max(-(ex * gx + ey * gy + ez * gz) / gg, 0.0), 1.0)
                qx, qy, qz = ex + s * gx, ey + s * gy, ez + s * gz
                d = math.sqrt(qx * qx + qy * qy + qz * qz) - r[n]
                if d < best:
                    best = d
            out[ci, j] = best


@njit(**_JIT)
def static_pieces(p: np.ndarray, v0: np.ndarray, d: np.ndarray, length: np.ndarray, speed: float,
                  delay_s: float, tau_s: float, segment: bool,
                  sx: np.ndarray, sc: np.ndarray, sr: np.ndarray, sr_max: float,
                  cx: np.ndarray, cxy: np.ndarray, cr: np.ndarray, ch: np.ndarray, cr_max: float,
                  pad: float, vehicle_radius: float, bounds: np.ndarray, use_bounds: bool,
                  tau_out: np.ndarray, pos_out: np.ndarray, out: np.ndarray) -> None:
    """The whole static check of :meth:`ObstacleModel.piece_clearance` in one pass: each
    candidate's predicted path (starts ``p`` (C, 3), velocities ``v0`` (C, 3), unit directions
    ``d``, lengths; ``segment``: the chord, else the delayed first-order response), a
    broad phase (obstacles within ``pad`` of each piece's box: exact below ``pad``), spheres and
    trunks, minus the vehicle radius, then the course walls (``bounds`` = y_min, y_max, alt_min,
    alt_max) when ``use_bounds``. Writes times (C, J+1), positions (C, J+1, 3) and piece
    clearances (C, J)."""
    C, J1 = tau_out.shape
    for c in range(C):
        ux, uy, uz = speed * d[c, 0], speed * d[c, 1], speed * d[c, 2]
        for j in range(J1):
            t = length[c] / speed * j / (J1 - 1)
            tau_out[c, j] = t
            if segment:
                px, py, pz = p[c, 0] + t * ux, p[c, 1] + t * uy, p[c, 2] + t * uz
            else:
                s = max(t - delay_s, 0.0)
                e = min(t, delay_s)
                k = tau_s * (1.0 - math.exp(-s / tau_s))
                px = p[c, 0] + e * v0[c, 0] + s * ux + (v0[c, 0] - ux) * k
                py = p[c, 1] + e * v0[c, 1] + s * uy + (v0[c, 1] - uy) * k
                pz = p[c, 2] + e * v0[c, 2] + s * uz + (v0[c, 2] - uz) * k
            pos_out[c, j, 0], pos_out[c, j, 1], pos_out[c, j, 2] = px, py, pz
    a = np.ascontiguousarray(pos_out[:, :-1]).reshape(-1, 3)
    b = np.ascontiguousarray(pos_out[:, 1:]).reshape(-1, 3)
    flat = out.reshape(-1)
    flat[:] = np.inf
    if len(sr):
        spheres_min(a, b, sx, sc, sr, sr_max, pad, flat)
    if len(cr):
        cylinders_min(a, b, cx, cxy, cr, ch, cr_max, pad, flat)
    for c in range(C):
        for j in range(J1 - 1):
            v = out[c, j] - vehicle_radius
            if use_bounds:
                for q in (j, j + 1):
                    y, alt = pos_out[c, q, 1], -pos_out[c, q, 2]
                    m = min(min(y - bounds[0], bounds[1] - y), min(alt - bounds[2], bounds[3] - alt)) - vehicle_radius
                    v = min(v, m)
            out[c, j] = v
