"""Exact ray casting of vertical finite cylinders (tree trunks, altitude 0 .. h).

Screen-space bounds: the cylinder's world AABB, clipped to the plane z_cam = 1 mm (edge
crossings become extra vertices), projected to a pixel rectangle; boxes entirely behind the
camera or beyond the clip range (z is linear, so the corners bound it) are culled.

Exact rows (the usual case: camera outside the trunk, below its top, and the trunk away from
the camera's x-z plane). The world ray of pixel (x, y) is ``d = x·e1 + y·e2 + e3`` (the
camera axes in NED), so along one image row its horizontal part is affine in x and the
line–circle discriminant ``D(x) = (oc·d_h)² − |d_h|²·(|oc|² − r²)`` (``oc`` = camera − axis,
horizontal) is a quadratic ``A x² + B x + C`` with
``A = r²|e1_h|² − (oc × e1_h)² < 0``. Its roots give each row's exact pixel span; per pixel
the near root is ``t = cc / (−β + √D)`` with ``β = oc·d_h``, ``cc = |oc|² − r²`` (float32,
square-completed ``D = A (x − x_m)² + D_m`` to avoid cancellation), kept when ``t > 0`` and the
hit altitude ``alt0 − t·d_z`` is at most h. Below ground the ground plane is nearer, so the
bottom needs no test; the top cap cannot be seen from below the top.

Every other cylinder goes through a float64 test over its rectangle: side (with the altitude
range), top cap, and "camera inside the trunk" (t = 0).
"""
from __future__ import annotations

import numpy as np

from perception.raycast import EMPTY, NEAR_M, Candidates, rect_pixels

__all__ = ["cylinder_hits"]

F32 = np.float32


def _bounds(cxy, r, h, o, r_nc, fx, cx, cy, width, height, depth_max_m):
    corners = np.empty((len(r), 8, 3))
    for i in range(8):  # AABB corners in NED
        corners[:, i, 0] = cxy[:, 0] + (r if i & 1 else -r)
        corners[:, i, 1] = cxy[:, 1] + (r if i & 2 else -r)
        corners[:, i, 2] = -h if i & 4 else 0.0
    pc = (corners - o) @ r_nc  # optical frame, (M, 8, 3)
    z = pc[..., 2]
    vis = (z.max(axis=1) > NEAR_M) & (z.min(axis=1) < depth_max_m)
    pts = [pc]
    for i, j in [(i, i ^ b) for i in range(8) for b in (1, 2, 4) if i < i ^ b]:
        zi, zj = z[:, i], z[:, j]
        with np.errstate(invalid="ignore", divide="ignore"):
            s = np.where((zi - NEAR_M) * (zj - NEAR_M) < 0, (NEAR_M - zi) / (zj - zi), np.nan)
        pts.append((pc[:, i] + s[:, None] * (pc[:, j] - pc[:, i]))[:, None, :])
    p = np.concatenate(pts, axis=1)
    good = p[..., 2] >= NEAR_M * (1 - 1e-9)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(good, fx * p[..., 0] / p[..., 2] + cx, np.nan)
        v = np.where(good, fx * p[..., 1] / p[..., 2] + cy, np.nan)
        u = np.clip(u, -1e9, 1e9)
        v = np.clip(v, -1e9, 1e9)
        u0 = np.clip(np.floor(np.nanmin(np.where(vis[:, None], u, 0), axis=1) - 0.5), 0, width)
        u1 = np.clip(np.ceil(np.nanmax(np.where(vis[:, None], u, 0), axis=1) - 0.5) + 1, 0, width)
        v0 = np.clip(np.floor(np.nanmin(np.where(vis[:, None], v, 0), axis=1) - 0.5), 0, height)
        v1 = np.clip(np.ceil(np.nanmax(np.where(vis[:, None], v, 0), axis=1) - 0.5) + 1, 0, height)
    ok = vis & (u1 > u0) & (v1 > v0)
    return ok, u0.astype(np.int64), u1.astype(np.int64), v0.astype(np.int64), v1.astype(np.int64)


def cylinder_hits(
    cxy: np.ndarray, r: np.ndarray, h: np.ndarray, ids: np.ndarray, o_ned: np.ndarray,
    r_ned_from_cam: np.ndarray, rays_w: np.ndarray, fx: float, cx: float, cy: float,
    width: int, height: int, depth_max_m: float,
) -> list[Candidates]:
    """Candidate hits (pixel, z-depth, id) of vertical cylinders. ``rays_w``: (3, P) NED."""
    if len(r) == 0:
        return [EMPTY]
    ok, u0, u1, v0, v1 = _bounds(cxy, r, h, o_ned, r_ned_from_cam, fx, cx, cy, width, height, depth_max_m)
    e1 = r_ned_from_cam[:, 0]
    oc = o_ned[:2] - cxy
    cc = (oc * oc).sum(axis=1) - r * r
    cross = oc[:, 0] * e1[1] - oc[:, 1] * e1[0]
    a_coef = r * r * (e1[0] ** 2 + e1[1] ** 2) - cross * cross
    alt0 = -o_ned[2]
    exact = ok & (cc > 0) & (alt0 < h) & (a_coef < -1e-12)
    rest = ok & ~exact
    out = [_exact(oc[exact], cc[exact], r[exact], h[exact], ids[exact], u0[exact], u1[exact],
                  v0[exact], v1[exact], r_ned_from_cam, alt0, fx, cx, cy, width)]
    if np.any(rest):
        out.append(_generic(cxy[rest], r[rest], h[rest], ids[rest], u0[rest], u1[rest], v0[rest],
                            v1[rest], o_ned, rays_w, width))
    return out


def _exact(oc, cc, r, h, ids, u0, u1, v0, v1, r_nc, alt0, fx, cx, cy, width) -> Candidates:
    if len(r) == 0:
        return EMPTY
    hgt = v1 - v0
    obj = np.repeat(np.arange(len(r)), hgt)
    v = v0[obj] + (np.arange(int(hgt.sum())) - (np.cumsum(hgt) - hgt)[obj])
    e1, e2, e3 = r_nc[:, 0], r_nc[:, 1], r_nc[:, 2]
    y = (v + 0.5 - cy) / fx
    d0 = y[:, None] * e2[None, :] + e3[None, :]  # row ray at x = 0, (R, 3)
    ocx, ocy, ccr = oc[obj, 0], oc[obj, 1], cc[obj]
    b0 = ocx * d0[:, 0] + ocy * d0[:, 1]
    b1 = ocx * e1[0] + ocy * e1[1]
    a0 = d0[:, 0] ** 2 + d0[:, 1] ** 2
    a1 = d0[:, 0] * e1[0] + d0[:, 1] * e1[1]
    a2 = e1[0] ** 2 + e1[1] ** 2
    qa = b1 * b1 - ccr * a2
    qb = 2.0 * (b0 * b1 - ccr * a1)
    qc = b0 * b0 - ccr * a0
    xm = -qb / (2.0 * qa)
    dm = qc - qb * qb / (4.0 * qa)
    half = np.sqrt(np.maximum(dm, 0.0) / -qa)
    lo = np.maximum(np.ceil((xm - half) * fx + cx - 0.5), u0[obj])
    hi = np.minimum(np.floor((xm + half) * fx + cx - 0.5) + 1, u1[obj])
    keep = (dm > 0) & (hi > lo)
    lo, w = lo[keep].astype(np.int64), (hi - lo)[keep].astype(np.int64)
    xm, qa, dm, b0, b1, ccr, v, d0z = xm[keep], qa[keep], dm[keep], b0[keep], b1[keep], ccr[keep], v[keep], d0[keep, 2]
    n = int(w.sum())
    off = np.arange(n, dtype=np.int32) - np.repeat((np.cumsum(w) - w).astype(np.int32), w)
    pix = off + np.repeat((v * width + lo).astype(np.int32), w)
    dx = off.astype(F32) * F32(1.0 / fx) + np.repeat(((lo + 0.5 - cx) / fx - xm).astype(F32), w)
    d = np.repeat(qa.astype(F32), w) * dx * dx + np.repeat(dm.astype(F32), w)
    beta = np.repeat((b0 + xm * b1).astype(F32), w) + dx * np.repeat(b1.astype(F32), w)
    t = np.repeat(ccr.astype(F32), w) / (np.sqrt(np.maximum(d, F32(0.0))) - beta)
    dz = np.repeat((d0z + xm * e1[2]).astype(F32), w) + dx * F32(e1[2])
    hk = h[obj][keep]
    valid = (t > 0) & (F32(alt0) - t * dz <= np.repeat(hk.astype(F32), w))
    oid = np.repeat(ids[obj][keep].astype(np.int32), w)
    return pix, np.where(valid, t, F32(np.inf)), np.where(valid, oid, np.int32(-1))


def _generic(cxy, r, h, ids, u0, u1, v0, v1, o_ned, rays_w, width) -> Candidates:
    pix, o = rect_pixels(u0, u1, v0, v1, width)
    dx, dy, dz = (rays_w[i, pix].astype(np.float64) for i in range(3))
    ox, oy = o_ned[0] - cxy[o, 0], o_ned[1] - cxy[o, 1]
    ro, ho = r[o], h[o]
    alt0 = -o_ned[2]
    a = dx * dx + dy * dy
    b = ox * dx + oy * dy
    cc = ox * ox + oy * oy - ro * ro
    d = b * b - a * cc
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(np.maximum(d, 0.0))) / a
        alt_side = alt0 - t_side * dz
        side = (d >= 0) & (a > 0) & (t_side > 0) & (alt_side >= 0) & (alt_side <= ho) & (cc > 0)
        t_cap = (alt0 - ho) / dz  # top cap: alt0 - t·dz = h
        hx, hy = ox + t_cap * dx, oy + t_cap * dy
        cap = (t_cap > 0) & (hx * hx + hy * hy <= ro * ro)
    t = np.where(side, t_side, np.inf)
    t = np.where(cap & (t_cap < t), t_cap, t)
    t = np.where((cc <= 0) & (alt0 >= 0) & (alt0 <= ho), 0.0, t)
    hit = np.isfinite(t)
    return pix[hit].astype(np.int32), t[hit].astype(F32), ids[o][hit].astype(np.int32)
