"""Compiled (numba) rendering kernels: the same geometry and shading as the numpy reference.

The numpy reference lives in :mod:`perception.raycast`, :mod:`perception.raycast_cyl` and
:func:`perception.texture.shade` (kept for the tests, which compare both, and for platforms
without numba). This module is one fused, single-threaded pass per frame that writes into
caller-owned buffers (no temporaries), compiled with ``@njit(cache=True, nogil=True, error_model="numpy")``:

1. ground: z-depth ``alt / d_z`` for rays pointing down, sky (inf) otherwise, id −1;
2. spheres, in index order: cull against the depth range and the four side planes of the
   frustum, then the *exact* row spans of :mod:`perception.raycast` (the camera is outside the
   sphere and ``r² < y_c² + z_c²``) or, for spheres beside or around the camera, the float64
   per-pixel test over the tangent-plane bounding rectangle;
3. cylinders, in index order: the projected AABB rectangle of :mod:`perception.raycast_cyl`,
   then exact row spans (camera outside and below the top) or the float64 side / top-cap test;
4. shading (the formula of :mod:`perception.texture`) and the clip of the depth range.

Z-test: a candidate replaces the stored hit when it is strictly nearer, or equally near and
the stored hit is the ground; with obstacles visited in increasing id order this is exactly
the numpy reference's ``min((t, id))`` rule (nearest wins, the lower id on an exact tie).
Geometry is evaluated in float64 per pixel (the exact sphere row spans in float32, as the
numpy reference) and stored as float32; shading is float32. Results
agree with the numpy reference to float32 rounding (silhouette pixels whose centre ray grazes
an obstacle may flip either way; see tests/unit/test_render_kernels.py).

Threads: ``nogil=True`` so the perception process's Zenoh callbacks keep running while a frame
renders; no parallel loops (one core per sensor, the benchmark's setting).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["render_frame", "TEX_PARAMS"]

NEAR_M = 1e-3
HALF_PI = math.pi / 2
# Order of the texture parameter vector passed to the kernel (see texture_params()).
TEX_PARAMS = ("ground_base_dn", "ground_amp", "ground_k", "obstacle_amp", "obstacle_k", "sky_horizon_dn",
              "sky_zenith_dn", "fog_start_m", "inv_fog_len", "sun_x", "sun_y", "sun_z")


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _axis_bounds(a, z, r, f, c, n):
    """Pixel range [lo, hi) along one axis containing a sphere's projection (raycast._axis_bounds)."""
    rho = math.hypot(a, z)
    if rho <= r:
        return 0, n
    phi = math.atan2(a, z)
    alpha = math.asin(min(r / rho, 1.0))
    lo_ang, hi_ang = phi - alpha, phi + alpha
    lo = -np.inf if lo_ang <= -HALF_PI + 1e-9 else f * math.tan(lo_ang) + c
    hi = np.inf if hi_ang >= HALF_PI - 1e-9 else f * math.tan(hi_ang) + c
    lo_px = int(min(max(math.floor(lo - 0.5), 0.0), float(n))) if lo > -np.inf else 0
    hi_px = int(min(max(math.ceil(hi - 0.5) + 1.0, 0.0), float(n))) if hi < np.inf else n
    return lo_px, hi_px


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _nearer(t32, zb, idp):
    """The z-test (module docstring): strictly nearer, or as near as the ground it replaces.
    Bitwise operators, so that a span loop using it stays branch-free and vectorises."""
    return (t32 < zb) | ((t32 == zb) & (idp < 0))


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _put(zbuf, ids, p, t, oid):
    t32 = np.float32(t)
    if _nearer(t32, zbuf[p], ids[p]):
        zbuf[p] = t32
        ids[p] = oid


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _sphere_span(zbuf, ids, row, lo, hi, xr32, xm, a_, dm, bm, xc, cc, oid, behind):
    """One row span of an exact sphere (float32 per pixel, as the numpy reference): near root
    ``cc / (b + √D)``, ``D = a·(x − x_m)² + D_m``, ``b = b_m + (x − x_m)·x_c``. Branch-free z-test
    (selects), so LLVM vectorises it."""
    inf = np.float32(np.inf)
    if hi <= lo:
        return
    # Views indexed from 0. Why (session 13): numba wraps negative indices, and with an index
    # it cannot prove non-negative (row + u) LLVM left this loop scalar; the whole frame now
    # renders in about 0.55 ms instead of 0.85 (320×240, a DodgeDrone static scene, dev).
    zs, js, xs = zbuf[row + lo:row + hi], ids[row + lo:row + hi], xr32[lo:hi]
    for k in range(hi - lo):
        dx = xs[k] - xm
        d = max(a_ * dx * dx + dm, np.float32(0.0))
        b = bm + dx * xc
        t = cc / (b + np.sqrt(d))
        if behind:
            t = t if b > 0 else inf
        zb = zs[k]
        idp = js[k]
        take = _nearer(t, zb, idp)
        zs[k] = t if take else zb
        js[k] = oid if take else idp


@njit(cache=True, nogil=True, error_model="numpy")
def _spheres(zbuf, ids, cs, rs, fx, cx, cy, w, h, depth_max, xr, yr, xr32, tan_l, tan_r, tan_t, tan_b):
    n_lr = math.sqrt(1.0 + tan_l * tan_l)
    n_rr = math.sqrt(1.0 + tan_r * tan_r)
    n_tt = math.sqrt(1.0 + tan_t * tan_t)
    n_bb = math.sqrt(1.0 + tan_b * tan_b)
    for i in range(len(rs)):
        xc, yc, zc, r = cs[i, 0], cs[i, 1], cs[i, 2], rs[i]
        if not (zc + r > NEAR_M and zc - r < depth_max):
            continue
        # Side planes through the optical centre: outside when the signed distance exceeds r.
        if (tan_l * zc - xc) / n_lr > r or (xc - tan_r * zc) / n_rr > r:
            continue
        if (tan_t * zc - yc) / n_tt > r or (yc - tan_b * zc) / n_bb > r:
            continue
        u0, u1 = _axis_bounds(xc, zc, r, fx, cx, w)
        v0, v1 = _axis_bounds(yc, zc, r, fx, cy, h)
        if u1 <= u0 or v1 <= v0:
            continue
        cc = xc * xc + yc * yc + zc * zc - r * r
        if cc > 0 and r * r < yc * yc + zc * zc:
            a_ = r * r - yc * yc - zc * zc  # < 0
            inv_a = 1.0 / a_
            behind = not zc > r  # crosses the camera plane: drop the rays that hit behind
            for v in range(v0, v1):
                y = yr[v]
                k = y * yc + zc
                b_ = 2.0 * xc * k
                c_ = k * k - (y * y + 1.0) * cc
                xm = -0.5 * b_ * inv_a
                dm = c_ - 0.25 * b_ * b_ * inv_a
                if not dm > 0:
                    continue
                half = math.sqrt(-dm * inv_a)
                lo = max(int(math.ceil((xm - half) * fx + cx - 0.5)), u0)
                hi = min(int(math.floor((xm + half) * fx + cx - 0.5)) + 1, u1)
                _sphere_span(zbuf, ids, v * w, lo, hi, xr32, np.float32(xm), np.float32(a_), np.float32(dm),
                             np.float32(xm * xc + k), np.float32(xc), np.float32(cc), i, behind)
        else:
            for v in range(v0, v1):
                y = yr[v]
                row = v * w
                for u in range(u0, u1):
                    x = xr[u]
                    b = x * xc + y * yc + zc
                    a = x * x + y * y + 1.0
                    d = b * b - a * cc
                    if d < 0:
                        continue
                    sq = math.sqrt(d)
                    if (b + sq) / a > 0:
                        _put(zbuf, ids, row + u, max((b - sq) / a, 0.0), i)


@njit(cache=True, nogil=True, error_model="numpy")
def _cyl_bounds(cx_, cy_, r, hgt, o, rnc, fx, cx, cy, w, h, depth_max):
    """Pixel rectangle of a trunk's AABB clipped to z_cam = NEAR (raycast_cyl._bounds)."""
    pc = np.empty((8, 3))
    for i in range(8):
        px = cx_ + (r if i & 1 else -r) - o[0]
        py = cy_ + (r if i & 2 else -r) - o[1]
        pz = (-hgt if i & 4 else 0.0) - o[2]
        for j in range(3):
            pc[i, j] = px * rnc[0, j] + py * rnc[1, j] + pz * rnc[2, j]
    zmax, zmin = -np.inf, np.inf
    for i in range(8):
        zmax = max(zmax, pc[i, 2])
        zmin = min(zmin, pc[i, 2])
    if not (zmax > NEAR_M and zmin < depth_max):
        return 0, 0, 0, 0
    umin, umax, vmin, vmax = np.inf, -np.inf, np.inf, -np.inf
    for q in range(8 + 24):  # the 8 corners, then each of the 12 edges (i < j) once
        if q < 8:
            x, y, z = pc[q, 0], pc[q, 1], pc[q, 2]
        else:
            i, j = (q - 8) // 3, ((q - 8) // 3) ^ (1 << ((q - 8) % 3))
            if i > j:
                continue
            zi, zj = pc[i, 2], pc[j, 2]
            if not (zi - NEAR_M) * (zj - NEAR_M) < 0:
                continue
            s = (NEAR_M - zi) / (zj - zi)
            x = pc[i, 0] + s * (pc[j, 0] - pc[i, 0])
            y = pc[i, 1] + s * (pc[j, 1] - pc[i, 1])
            z = pc[i, 2] + s * (pc[j, 2] - pc[i, 2])
        if z < NEAR_M * (1 - 1e-9):
            continue
        uu = min(max(fx * x / z + cx, -1e9), 1e9)
        vv = min(max(fx * y / z + cy, -1e9), 1e9)
        umin, umax = min(umin, uu), max(umax, uu)
        vmin, vmax = min(vmin, vv), max(vmax, vv)
    if umin > umax:
        return 0, 0, 0, 0
    u0 = int(min(max(math.floor(umin - 0.5), 0.0), float(w)))
    u1 = int(min(max(math.ceil(umax - 0.5) + 1.0, 0.0), float(w)))
    v0 = int(min(max(math.floor(vmin - 0.5), 0.0), float(h)))
    v1 = int(min(max(math.ceil(vmax - 0.5) + 1.0, 0.0), float(h)))
    return u0, u1, v0, v1


@njit(cache=True, nogil=True, error_model="numpy")
def _cylinders(zbuf, ids, cxy, rs, hs, id0, o, rnc, fx, cx, cy, w, h, depth_max, xr, yr):
    e1x, e1y, e1z = rnc[0, 0], rnc[1, 0], rnc[2, 0]
    e2x, e2y, e2z = rnc[0, 1], rnc[1, 1], rnc[2, 1]
    e3x, e3y, e3z = rnc[0, 2], rnc[1, 2], rnc[2, 2]
    alt0 = -o[2]
    a2 = e1x * e1x + e1y * e1y
    for i in range(len(rs)):
        r, hgt = rs[i], hs[i]
        u0, u1, v0, v1 = _cyl_bounds(cxy[i, 0], cxy[i, 1], r, hgt, o, rnc, fx, cx, cy, w, h, depth_max)
        if u1 <= u0 or v1 <= v0:
            continue
        oid = id0 + i
        ocx, ocy = o[0] - cxy[i, 0], o[1] - cxy[i, 1]
        cc = ocx * ocx + ocy * ocy - r * r
        cross = ocx * e1y - ocy * e1x
        qa = r * r * a2 - cross * cross
        if cc > 0 and alt0 < hgt and qa < -1e-12:
            b1 = ocx * e1x + ocy * e1y
            for v in range(v0, v1):
                y = yr[v]
                d0x, d0y, d0z = y * e2x + e3x, y * e2y + e3y, y * e2z + e3z
                b0 = ocx * d0x + ocy * d0y
                a0 = d0x * d0x + d0y * d0y
                a1 = d0x * e1x + d0y * e1y
                qb = 2.0 * (b0 * b1 - cc * a1)
                qc = b0 * b0 - cc * a0
                xm = -qb / (2.0 * qa)
                dm = qc - qb * qb / (4.0 * qa)
                if not dm > 0:
                    continue
                half = math.sqrt(dm / -qa)
                lo = max(int(math.ceil((xm - half) * fx + cx - 0.5)), u0)
                hi = min(int(math.floor((xm + half) * fx + cx - 0.5)) + 1, u1)
                bm = b0 + xm * b1
                dzm = d0z + xm * e1z
                if hi <= lo:
                    continue
                row = v * w
                # branch-free over views indexed from 0, so that it vectorises (_sphere_span)
                zs, js, xs = zbuf[row + lo:row + hi], ids[row + lo:row + hi], xr[lo:hi]
                for k in range(hi - lo):
                    dx = xs[k] - xm
                    d = qa * dx * dx + dm
                    t = cc / (math.sqrt(max(d, 0.0)) - (bm + dx * b1))
                    t32 = np.float32(t)
                    zb, idp = zs[k], js[k]
                    take = (t > 0) & (alt0 - t * (dzm + dx * e1z) <= hgt) & _nearer(t32, zb, idp)
                    zs[k] = t32 if take else zb
                    js[k] = oid if take else idp
        else:
            inside = cc <= 0 and 0 <= alt0 <= hgt
            for v in range(v0, v1):
                y = yr[v]
                row = v * w
                for u in range(u0, u1):
                    x = xr[u]
                    dx = x * e1x + y * e2x + e3x
                    dy = x * e1y + y * e2y + e3y
                    dz = x * e1z + y * e2z + e3z
                    if inside:
                        _put(zbuf, ids, row + u, 0.0, oid)
                        continue
                    t = np.inf
                    a = dx * dx + dy * dy
                    b = ocx * dx + ocy * dy
                    d = b * b - a * cc
                    if d >= 0 and a > 0 and cc > 0:
                        ts = (-b - math.sqrt(d)) / a
                        alt_s = alt0 - ts * dz
                        if ts > 0 and 0 <= alt_s <= hgt:
                            t = ts
                    if dz != 0:
                        tc = (alt0 - hgt) / dz
                        hx, hy = ocx + tc * dx, ocy + tc * dy
                        if tc > 0 and hx * hx + hy * hy <= r * r and tc < t:
                            t = tc
                    if t < np.inf:
                        _put(zbuf, ids, row + u, t, oid)


_MAGIC = np.float32(12582912.0)  # 1.5·2²³: (s + M) − M rounds a float32 |s| < 2²² to an integer


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _tri(s):
    """Triangle wave in [-1, 1], period 1: 1 − 4·|s − rint(s)| (= 4·|s − ⌊s⌋ − ½| − 1)."""
    r = s - ((s + _MAGIC) - _MAGIC)
    return np.float32(1.0) - np.float32(4.0) * abs(r)


@njit(cache=True, nogil=True, error_model="numpy")
def render_frame(rnc, o, sph_c_cam, sph_c_ned, sph_r, cyl_xy, cyl_r, cyl_h, base, tex,
                 fx, cx, cy, depth_min, depth_max, xr, yr, xr32, inv_norm32,
                 zbuf, depth_out, gray_out, ids_out):
    """Render one frame into ``depth_out``/``gray_out`` (H, W) float32 and ``ids_out`` int32.

    ``rnc`` (3, 3) NED-from-optical rotation, ``o`` (3,) optical centre NED; spheres as centres
    in the optical frame (N, 3) and in NED (N, 3) with radii (N,); cylinders as axis feet
    (M, 2), radii, heights; ``base`` (N + M,) base gray; ``tex`` the :data:`TEX_PARAMS` vector;
    ``xr`` (W,), ``yr`` (H,) normalised pixel-centre coordinates (float64; ``xr32`` float32),
    ``inv_norm32`` (H·W,) float32 the ray's ``1/|d|``; ``zbuf`` (H·W,) float32 scratch.
    """
    h, w = depth_out.shape
    ids = ids_out.reshape(-1)
    e1z, e2z, e3z = rnc[2, 0], rnc[2, 1], rnc[2, 2]
    alt = max(-o[2], 0.0)
    for v in range(h):
        base_z = yr[v] * e2z + e3z
        zs, js = zbuf[v * w:(v + 1) * w], ids[v * w:(v + 1) * w]  # views from 0: vectorises
        for u in range(w):
            dz = xr[u] * e1z + base_z
            zs[u] = np.float32(alt / dz) if dz > 0 else np.float32(np.inf)
            js[u] = -1
    tan_l, tan_r = xr[0], xr[w - 1]
    tan_t, tan_b = yr[0], yr[h - 1]
    # Frustum half-planes through the outermost pixel centres, widened by one pixel.
    pad = 1.0 / fx
    _spheres(zbuf, ids, sph_c_cam, sph_r, fx, cx, cy, w, h, depth_max, xr, yr, xr32,
             tan_l - pad, tan_r + pad, tan_t - pad, tan_b + pad)
    _cylinders(zbuf, ids, cyl_xy, cyl_r, cyl_h, len(sph_r), o, rnc, fx, cx, cy, w, h, depth_max, xr, yr)
    _shade(rnc, o, sph_c_ned, sph_r, cyl_xy, cyl_r, base, tex, fx, depth_min, depth_max, xr32, yr,
           inv_norm32, zbuf, ids, depth_out, gray_out)


_NPAR = 7  # per-object shading parameters, the rows of _object_table
_RUN_PX = 24  # _shade: a row whose runs of equal object id average this long is shaded run by run


@njit(cache=True, nogil=True, error_model="numpy")
def _object_table(o, sph_c_ned, sph_r, cyl_xy, cyl_r, base, tex):
    """(7, 1 + N + M) float32 per-object shading parameters (rows: ox, oy, oz, 1/r, 1/r_z, base, g);
    column 0 is the ground (id −1): offset of the local origin from the camera, 1/r for the
    horizontal and vertical normal components, base gray, ground flag g."""
    n, m = len(sph_r), len(cyl_r)
    tab = np.zeros((_NPAR, 1 + n + m), np.float32)
    tab[0, 0], tab[1, 0], tab[2, 0] = -o[0], -o[1], -o[2]  # ground: l = the world hit point
    tab[5, 0], tab[6, 0] = tex[0], 1.0
    for i in range(n):
        tab[0, 1 + i] = sph_c_ned[i, 0] - o[0]
        tab[1, 1 + i] = sph_c_ned[i, 1] - o[1]
        tab[2, 1 + i] = sph_c_ned[i, 2] - o[2]
        tab[3, 1 + i] = tab[4, 1 + i] = 1.0 / sph_r[i]
        tab[5, 1 + i] = base[i]
    for i in range(m):
        j = 1 + n + i
        tab[0, j] = cyl_xy[i, 0] - o[0]
        tab[1, j] = cyl_xy[i, 1] - o[1]
        tab[2, j] = -o[2]  # the trunk's foot: l_z is the height above the ground (negative up)
        tab[3, j] = 1.0 / cyl_r[i]
        tab[5, j] = base[n + i]
    return tab


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _texel(x, t, inn, ox, oy, oz, ir, irz, bse, g, e1x, e1y, e1z, bx, by, bz, ko, kg, amp_o, amp_g, sky_h, sky_z,
           fog_start, inv_fog, sx, sy, sz, f):
    """The texture formula of one pixel (:func:`perception.texture.shade`), branch-free: the
    gray value. Ray d = x·e1 + b (camera-z 1), hit at z-depth ``t`` (inf: sky), ``inn`` = 1/|d|,
    the object's parameters ``ox``..``g`` (a column of :func:`_object_table`)."""
    one, zero = np.float32(1.0), np.float32(0.0)
    f32 = np.float32
    k = ko + g * (kg - ko)
    dz = x * e1z + bz
    sky = t == f32(np.inf)
    tt = zero if sky else t
    sin_down = dz * inn
    lx = tt * (x * e1x + bx) - ox
    ly = tt * (x * e1y + by) - oy
    lz = tt * dz - oz
    # Footprint: range / f, for the ground divided by the sine of the depression.
    graze = max(sin_down, f32(1e-3)) * g + (one - g)
    foot = tt / (inn * f * graze)
    pat = _tri(lx * k) * _tri(ly * k) * _tri(lz * k)
    pat += f32(0.5) * _tri((lx * f32(0.6) + ly * f32(0.8) + lz * f32(0.3)) * (k * f32(2.7)))
    fade = min(max(one - foot * (k + k), zero), one) * (amp_o + g * (amp_g - amp_o))
    ndots = (lx * ir) * sx + (ly * ir) * sy + (lz * irz - g) * sz
    light = f32(0.45) + f32(0.55) * max(ndots, zero)
    val = bse * (one + fade * pat) * light
    fogf = min(max((tt - fog_start) * inv_fog, zero), one)
    val += fogf * (sky_h - val)
    return (sky_h - (sky_z - sky_h) * sin_down) if sky else val


@njit(cache=True, nogil=True, error_model="numpy")
def _shade(rnc, o, sph_c_ned, sph_r, cyl_xy, cyl_r, base, tex, fx, depth_min, depth_max, xr32, yr,
           inv_norm32, zbuf, ids, depth_out, gray_out):
    """Shade every pixel with :func:`_texel` and clip the depth, one row at a time, in one of two
    ways (both vectorised by LLVM, the same values bit for bit):
    - a row of long runs of equal object id: run by run, the object's parameters as scalars
      over the run's views (indexed from 0);
    - a row of short runs (thin trunks): the parameters stored per pixel into a row block
      first (scalar stores), then one pass of the formula over the row.
    Why (session 14, development timings of one 320×240 frame at x = 10 m, best of 5 × 200):
    the block alone cost 0.285 ms of shading per frame in the static course (runs of 31 px
    on average); run by run 0.242 ms, but slower in the forest's narrow runs (whole frames
    0.74 ms against 0.60). Chosen per row (``_RUN_PX`` = 24; 16 and 32 within noise), whole
    frames take 0.40-0.42 ms instead of 0.49-0.50 in the static course and 0.60 as before in
    the forest. The frames are the same bit for bit (300 random poses in six scenes against
    the previous kernel).
    """
    h, w = depth_out.shape
    f32 = np.float32
    tab = _object_table(o, sph_c_ned, sph_r, cyl_xy, cyl_r, base, tex)
    blk = np.empty((_NPAR, w), np.float32)
    e1x, e1y, e1z = f32(rnc[0, 0]), f32(rnc[1, 0]), f32(rnc[2, 0])
    ko, kg, amp_o, amp_g = f32(tex[4]), f32(tex[2]), f32(tex[3]), f32(tex[1])
    sky_h, sky_z, fog_start, inv_fog = f32(tex[5]), f32(tex[6]), f32(tex[7]), f32(tex[8])
    sx, sy, sz, f, dmin32, dmax32 = f32(tex[9]), f32(tex[10]), f32(tex[11]), f32(fx), f32(depth_min), f32(depth_max)
    for v in range(h):
        y = yr[v]
        bx, by, bz = f32(y * rnc[0, 1] + rnc[0, 2]), f32(y * rnc[1, 1] + rnc[1, 2]), f32(y * rnc[2, 1] + rnc[2, 2])
        row = v * w
        js = ids[row:row + w]
        ts, inns, gray, depth = zbuf[row:row + w], inv_norm32[row:row + w], gray_out[v], depth_out[v]
        changes = 0
        for u in range(1, w):
            changes += js[u] != js[u - 1]
        if (changes + 1) * _RUN_PX <= w:
            u0 = 0
            while u0 < w:
                j = js[u0]
                u1 = u0 + 1
                while u1 < w and js[u1] == j:
                    u1 += 1
                c = j + 1
                ox, oy, oz, ir, irz, bse, g = tab[0, c], tab[1, c], tab[2, c], tab[3, c], tab[4, c], tab[5, c], tab[6, c]
                rt, ri, rx, rg = ts[u0:u1], inns[u0:u1], xr32[u0:u1], gray[u0:u1]
                for u in range(u1 - u0):
                    rg[u] = _texel(rx[u], rt[u], ri[u], ox, oy, oz, ir, irz, bse, g, e1x, e1y, e1z, bx, by, bz, ko, kg,
                                   amp_o, amp_g, sky_h, sky_z, fog_start, inv_fog, sx, sy, sz, f)
                u0 = u1
        else:
            for r in range(_NPAR):
                blk[r, :] = tab[r, 0]
            jp = -1
            p0 = p1 = p2 = p3 = p4 = p5 = p6 = f32(0.0)
            for u in range(w):
                j = js[u] + 1
                if j == 0:
                    continue
                if j != jp:
                    jp = j
                    p0, p1, p2, p3, p4, p5, p6 = tab[0, j], tab[1, j], tab[2, j], tab[3, j], tab[4, j], tab[5, j], tab[6, j]
                blk[0, u], blk[1, u], blk[2, u], blk[3, u], blk[4, u], blk[5, u], blk[6, u] = p0, p1, p2, p3, p4, p5, p6
            for u in range(w):
                gray[u] = _texel(xr32[u], ts[u], inns[u], blk[0, u], blk[1, u], blk[2, u], blk[3, u], blk[4, u],
                                 blk[5, u], blk[6, u], e1x, e1y, e1z, bx, by, bz, ko, kg, amp_o, amp_g, sky_h, sky_z,
                                 fog_start, inv_fog, sx, sy, sz, f)
        for u in range(w):
            depth[u] = min(max(ts[u], dmin32), dmax32)
