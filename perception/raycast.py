"""Exact ray casting of the scene primitives with screen-space culling, vectorised in numpy.

Every obstacle becomes a list of *candidate pixels* (its screen-space footprint), all
candidates of all obstacles are intersected in one vectorised pass, and a z-buffer keeps the
nearest hit per pixel (``np.minimum.at``). Rays have camera-z = 1, so every ray parameter ``t``
is a z-depth.

Spheres entirely in front of the camera plane (``z_c > r``, the usual case) are rasterised
*exactly*: for each image row the set of pixel rays hitting the sphere is an interval, the roots
of the quadratic ``D(x) = (x·x_c + k)² − (x² + q)·cc`` with ``k = y·y_c + z_c``, ``q = y² + 1``,
``cc = |c|² − r²``. Completing the square, ``D = A·(x − x_m)² + D_m`` with ``A = r² − y_c² − z_c²
< 0``; the row coefficients are float64, the per-pixel evaluation float32 (the square-completed
form has no catastrophic cancellation: depth error ≪ 1 µm at 20 m). The hit is
``t = cc / (b + √D)`` (the near root ``(b − √D) / a`` without cancellation), ``b = x·x_c + k``.
Only the pixels whose centre ray hits are generated, so no candidate is wasted.

Spheres crossing the camera plane (close beside the camera) are tested over a conservative
bounding rectangle in float64, the exact tangent-plane bounds
``atan2(x_c, z_c) ± asin(r / √(x_c² + z_c²))`` per image axis. A camera inside a sphere sees it
at t = 0 everywhere (the renderer clips to the minimum depth). Cylinders: perception.raycast_cyl.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["Candidates", "sphere_hits", "concat_rows", "rect_pixels", "EMPTY", "NEAR_M"]

NEAR_M = 1e-3
F32 = np.float32
Candidates = tuple[np.ndarray, np.ndarray, np.ndarray]  # (pixel index int32, t float32, object id int32)
EMPTY: Candidates = (np.zeros(0, np.int32), np.zeros(0, np.float32), np.zeros(0, np.int32))


def concat_rows(row_start_pix: np.ndarray, row_w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flatten row segments: (pixel index, index of the row, offset within the row) per pixel."""
    total = int(row_w.sum())
    row_of = np.repeat(np.arange(len(row_w)), row_w)
    first = np.cumsum(row_w) - row_w
    offset = np.arange(total) - first[row_of]
    return row_start_pix[row_of] + offset, row_of, offset


def _axis_bounds(a: np.ndarray, z: np.ndarray, r: np.ndarray, f: float, c: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel range [lo, hi) along one image axis containing a sphere's projection."""
    rho = np.hypot(a, z)
    inside = rho <= r
    phi = np.arctan2(a, z)
    alpha = np.arcsin(np.minimum(r / np.where(inside, 1.0, rho), 1.0))
    lo_ang, hi_ang = phi - alpha, phi + alpha
    with np.errstate(invalid="ignore", over="ignore"):
        lo = np.where(inside | (lo_ang <= -math.pi / 2 + 1e-9), -np.inf, f * np.tan(lo_ang) + c)
        hi = np.where(inside | (hi_ang >= math.pi / 2 - 1e-9), np.inf, f * np.tan(hi_ang) + c)
    lo_px = np.clip(np.floor(lo - 0.5), 0, n).astype(np.int64)
    hi_px = np.clip(np.ceil(hi - 0.5) + 1, 0, n).astype(np.int64)
    return lo_px, hi_px


def sphere_hits(
    c_cam: np.ndarray, r: np.ndarray, ids: np.ndarray, fx: float, cx: float, cy: float,
    width: int, height: int, depth_max_m: float,
) -> list[Candidates]:
    """Candidate hits of spheres given in the optical frame (N, 3), radii (N,)."""
    if len(r) == 0:
        return [EMPTY]
    z = c_cam[:, 2]
    vis = (z + r > NEAR_M) & (z - r < depth_max_m)
    c_cam, r, ids = c_cam[vis], r[vis], ids[vis]
    u0, u1 = _axis_bounds(c_cam[:, 0], c_cam[:, 2], r, fx, cx, width)
    v0, v1 = _axis_bounds(c_cam[:, 1], c_cam[:, 2], r, fx, cy, height)
    ok = (u1 > u0) & (v1 > v0)
    cc = (c_cam * c_cam).sum(axis=1) - r * r
    # Row spans need A_row = r² − y_c² − z_c² < 0, column spans A_col = r² − x_c² − z_c² < 0;
    # "in front" (z_c > r) implies both. Spheres close beside the camera use whichever holds.
    rows = ok & (cc > 0) & (r * r < c_cam[:, 1] ** 2 + c_cam[:, 2] ** 2)
    cols = ok & (cc > 0) & ~rows & (r * r < c_cam[:, 0] ** 2 + c_cam[:, 2] ** 2)
    rest = ok & ~rows & ~cols
    out = [_span_spheres(c_cam[rows], r[rows], ids[rows], u0[rows], u1[rows], v0[rows], v1[rows],
                         fx, cx, cy, width, transpose=False)]
    if np.any(cols):
        sw = c_cam[cols][:, [1, 0, 2]]  # swap image axes: spans along columns
        out.append(_span_spheres(sw, r[cols], ids[cols], v0[cols], v1[cols], u0[cols], u1[cols],
                                 fx, cy, cx, width, transpose=True))
    if np.any(rest):
        out.append(_side_spheres(c_cam[rest], r[rest], ids[rest], u0[rest], u1[rest], v0[rest],
                                 v1[rest], fx, cx, cy, width))
    return out


def _rows(v0: np.ndarray, v1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = v1 - v0
    obj = np.repeat(np.arange(len(h)), h)
    v = v0[obj] + (np.arange(int(h.sum())) - (np.cumsum(h) - h)[obj])
    return obj, v


def _span_spheres(c, r, ids, u0, u1, v0, v1, fx, cx, cy, width, *, transpose: bool) -> Candidates:
    """Exact per-row spans (per-column with ``transpose``: axes pre-swapped by the caller).
    The camera is outside every sphere (cc > 0), so both roots share the sign of
    ``b = d·c``: a pixel hits in front iff b > 0."""
    if len(r) == 0:
        return EMPTY
    obj, v = _rows(v0, v1)
    xc, yc, zc, rr = c[obj, 0], c[obj, 1], c[obj, 2], r[obj]
    y = (v + 0.5 - cy) / fx
    k = y * yc + zc
    cc = xc * xc + yc * yc + zc * zc - rr * rr
    a_ = rr * rr - yc * yc - zc * zc  # < 0 (checked by the caller)
    b_ = 2.0 * xc * k
    c_ = k * k - (y * y + 1.0) * cc
    xm = -b_ / (2.0 * a_)
    dm = c_ - b_ * b_ / (4.0 * a_)  # max of D along the row, at x = xm
    half = np.sqrt(np.maximum(dm, 0.0) / -a_)
    # Exactly the pixels whose centre ray hits: centre x_u in [xm - half, xm + half].
    lo = np.maximum(np.ceil((xm - half) * fx + cx - 0.5), u0[obj])
    hi = np.minimum(np.floor((xm + half) * fx + cx - 0.5) + 1, u1[obj])
    keep = (dm > 0) & (hi > lo)
    lo, w = lo[keep].astype(np.int64), (hi - lo)[keep].astype(np.int64)
    xm, a_, dm, xc, k, cc, v = xm[keep], a_[keep], dm[keep], xc[keep], k[keep], cc[keep], v[keep]
    zc_keep, rr_keep = zc[keep], rr[keep]
    n = int(w.sum())
    first = np.cumsum(w) - w
    off = np.arange(n, dtype=np.int32) - np.repeat(first.astype(np.int32), w)
    if transpose:  # "rows" are image columns v -> u index, spans run down the column
        pix = off * np.int32(width) + np.repeat((lo * width + v).astype(np.int32), w)
    else:
        pix = off + np.repeat((v * width + lo).astype(np.int32), w)
    dx = off.astype(F32) * F32(1.0 / fx) + np.repeat(((lo + 0.5 - cx) / fx - xm).astype(F32), w)
    d = np.repeat(a_.astype(F32), w) * dx * dx + np.repeat(dm.astype(F32), w)
    b = np.repeat((xm * xc + k).astype(F32), w) + dx * np.repeat(xc.astype(F32), w)
    # Near root as cc / (b + sqrt(D)) (= (b - sqrt(D)) / a, without cancellation and without a).
    t = np.repeat(cc.astype(F32), w) / (b + np.sqrt(np.maximum(d, F32(0.0))))
    oid = np.repeat(ids[obj][keep].astype(np.int32), w)
    if not np.all(zc_keep > rr_keep):  # some sphere crosses the camera plane: drop hits behind
        valid = b > 0
        return pix, np.where(valid, t, F32(np.inf)), np.where(valid, oid, np.int32(-1))
    return pix, t, oid


def rect_pixels(u0, u1, v0, v1, width) -> tuple[np.ndarray, np.ndarray]:
    obj, v = _rows(v0, v1)
    pix, row, _ = concat_rows(v * width + u0[obj], (u1 - u0)[obj])
    return pix, obj[row]


def _side_spheres(c, r, ids, u0, u1, v0, v1, fx, cx, cy, width) -> Candidates:
    pix, o = rect_pixels(u0, u1, v0, v1, width)
    x = (pix % width + 0.5 - cx) / fx
    y = (pix // width + 0.5 - cy) / fx
    cxo, cyo, czo = c[o, 0], c[o, 1], c[o, 2]
    b = x * cxo + y * cyo + czo
    a = x * x + y * y + 1.0
    cc = cxo * cxo + cyo * cyo + czo * czo - r[o] ** 2
    d = b * b - a * cc
    sq = np.sqrt(np.maximum(d, 0.0))
    t_far = (b + sq) / a
    hit = (d >= 0) & (t_far > 0)
    t = np.maximum((b - sq) / a, 0.0)
    return pix[hit].astype(np.int32), t[hit].astype(np.float32), ids[o][hit].astype(np.int32)
