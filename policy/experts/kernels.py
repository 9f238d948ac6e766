"""Compiled (numba) clearance kernels for the experts' candidate check.

The same geometry as the numpy formulation in :mod:`policy.experts.common` (kept there as the
reference the tests compare against), as single-threaded loops over (path piece, nearby
obstacle) that write a per-piece minimum into a caller-owned array: no (pieces × obstacles × 3)
temporaries. The static kernels find each piece's nearby obstacles themselves (binary search
on the x-sorted arrays, then a box test); :func:`dynamic_min` takes the moving spheres the
caller's broad phase (:func:`dynamic_near`) kept. Each *lowers* ``out`` in place, so the groups
chain into one array. :func:`decide` is a whole planning decision in one call (paths, clearance,
score, margin and horizon relaxation), so the fixed per-decision cost of the Python around it is
a few microseconds, not a hundred: the experts' planning time scales with their candidates.
:func:`decide_state` wraps it for CandidateExpert.act: the state as scalars in, scalars out,
results into the expert's buffers (session 20: in the closed loop the Python around a decision
runs with caches the simulator has just flushed, and each numpy call or returned array there
cost microseconds; policy/experts/README.md, "Planning time, session 20").
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["response_k", "response_paths", "spheres_min", "cylinders_min", "dynamic_near", "dynamic_min",
           "dynamic_pieces", "sampled_pieces", "decide", "decide_state", "N_PARAMS"]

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
def dynamic_near(lat: np.ndarray, k_lo: int, k_hi: int, r: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 pad: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(indices, swept-box minima (N, 3), maxima (N, 3)) of the moving spheres whose centre, over
    lattice steps k_lo .. k_hi (inclusive; ``lat`` (K, N, 3) from step 0), comes within ``pad``
    + radius of the box [lo, hi]; the boxes are those of every sphere's centre over those steps."""
    N = lat.shape[1]
    keep = np.empty(N, dtype=np.int64)
    cmin, cmax = np.full((N, 3), np.inf), np.full((N, 3), -np.inf)
    for k in range(k_lo, k_hi + 1):  # row by row: the lattice is (K, N, 3), so this reads it in order
        for n in range(N):
            for ax in range(3):
                x = lat[k, n, ax]
                cmin[n, ax], cmax[n, ax] = min(cmin[n, ax], x), max(cmax[n, ax], x)
    m = 0
    for n in range(N):
        ok = True
        for ax in range(3):
            if not (cmax[n, ax] > lo[ax] - pad - r[n] and cmin[n, ax] < hi[ax] + pad + r[n]):
                ok = False
        if ok:
            keep[m] = n
            m += 1
    return keep[:m], cmin, cmax


@njit(**_JIT)
def dynamic_min(pos: np.ndarray, lattice_x: np.ndarray, lat: np.ndarray, r: np.ndarray, near: np.ndarray,
                out: np.ndarray, cmin: np.ndarray, cmax: np.ndarray, pad: float) -> None:
    """Moving spheres ``near`` against each candidate's predicted flight.

    pos (C, J+1, 3): vehicle samples; lattice_x (C, J+1): their times in lattice steps;
    lat (K, N, 3): obstacle centres at lattice steps 0 .. K−1 (linearly interpolated in
    between); out (C, J). Between two samples both the vehicle and the obstacle move linearly,
    so the closest approach in an interval is the distance of the relative segment to 0 (exact).
    A sphere's centres at a candidate's sample times are reused for every candidate with the
    same times (SPS: every waypoint is on one sphere, so its paths' times differ by rounding at most).
    A candidate whose samples' box stays farther than ``pad`` + radius from a sphere's swept box
    (``cmin``, ``cmax`` (N, 3): its centre over every lattice row the interpolation reads, up to
    floor(max lattice_x) + 1, as :func:`dynamic_pieces` passes them) skips that sphere: it could
    only give a clearance above ``pad``, as for the static kernels; so does a piece whose own box
    (the vehicle's two samples) and the sphere centre's (its two interpolated centres) are more
    than that apart on one axis."""
    C, J1 = lattice_x.shape
    # candidates with equal sample times share one set of interpolated centres per sphere: group
    # them (SPS's waypoints are all on one sphere, so its paths' times differ at most by rounding:
    # a few groups; neighbours in the order of the last time are compared row by row)
    order = np.argsort(lattice_x[:, J1 - 1])
    group, rep = np.empty(C, dtype=np.int64), np.empty(C, dtype=np.int64)
    G = 0
    for o in range(C):
        ci = order[o]
        same = G > 0
        if same:
            for j in range(J1):
                if lattice_x[ci, j] != lattice_x[rep[G - 1], j]:
                    same = False
                    break
        if not same:
            rep[G] = ci
            G += 1
        group[ci] = G - 1
    cen_g = np.empty((G, J1, 3))
    filled = np.full(G, -1, dtype=np.int64)  # filled[g] = the sphere whose centres cen_g[g] holds
    plo, phi = np.empty((C, 3)), np.empty((C, 3))
    for ci in range(C):
        for ax in range(3):
            lo_, hi_ = np.inf, -np.inf
            for j in range(J1):
                lo_, hi_ = min(lo_, pos[ci, j, ax]), max(hi_, pos[ci, j, ax])
            plo[ci, ax], phi[ci, ax] = lo_, hi_
    for n in near:
        rn = r[n]
        reach = pad + rn
        for ci in range(C):
            if (cmax[n, 0] < plo[ci, 0] - reach or cmin[n, 0] > phi[ci, 0] + reach or cmax[n, 1] < plo[ci, 1] - reach
                    or cmin[n, 1] > phi[ci, 1] + reach or cmax[n, 2] < plo[ci, 2] - reach or cmin[n, 2] > phi[ci, 2] + reach):
                continue
            g = group[ci]
            cen = cen_g[g]
            if filled[g] != n:
                filled[g] = n
                for j in range(J1):
                    x = lattice_x[ci, j]
                    i = int(math.floor(x + 1e-9))
                    f = x - i
                    for ax in range(3):
                        cen[j, ax] = (1.0 - f) * lat[i, n, ax] + f * lat[i + 1, n, ax]
            for j in range(J1 - 1):
                # the piece's own box test: within the piece both points move linearly, so where
                # the two boxes are more than ``reach`` apart on one axis they are at all times
                far = False
                for ax in range(3):
                    p0, p1, c0, c1 = pos[ci, j, ax], pos[ci, j + 1, ax], cen[j, ax], cen[j + 1, ax]
                    if min(p0, p1) - max(c0, c1) > reach or min(c0, c1) - max(p0, p1) > reach:
                        far = True
                        break
                if far:
                    continue
                ex, ey, ez = pos[ci, j, 0] - cen[j, 0], pos[ci, j, 1] - cen[j, 1], pos[ci, j, 2] - cen[j, 2]
                gx = pos[ci, j + 1, 0] - cen[j + 1, 0] - ex
                gy = pos[ci, j + 1, 1] - cen[j + 1, 1] - ey
                gz = pos[ci, j + 1, 2] - cen[j + 1, 2] - ez
                gg = gx * gx + gy * gy + gz * gz
                s = 0.0
                if gg > 1e-24:
                    s = min(max(-(ex * gx + ey * gy + ez * gz) / gg, 0.0), 1.0)
                qx, qy, qz = ex + s * gx, ey + s * gy, ez + s * gz
                d = math.sqrt(qx * qx + qy * qy + qz * qz) - rn
                if d < out[ci, j]:
                    out[ci, j] = d


@njit(**_JIT)
def dynamic_pieces(pos: np.ndarray, lattice_x: np.ndarray, lat: np.ndarray, r: np.ndarray, pad: float,
                   out: np.ndarray) -> None:
    """The moving spheres against every piece (C, J) of the paths ``pos`` (C, J+1, 3) sampled at
    ``lattice_x`` (C, J+1) lattice steps: the broad phase over the paths' box (:func:`dynamic_near`)
    then :func:`dynamic_min`. ``lat`` must hold the rows up to floor(max lattice_x) + 1."""
    k_lo, k_hi = int(math.floor(lattice_x.min() + 1e-9)), int(math.floor(lattice_x.max() + 1e-9))
    flat = pos.reshape(-1, 3)
    lo, hi = np.empty(3), np.empty(3)
    for ax in range(3):
        lo[ax], hi[ax] = flat[:, ax].min(), flat[:, ax].max()
    near, cmin, cmax = dynamic_near(lat, k_lo, k_hi + 1, r, lo, hi, pad)
    if len(near):
        dynamic_min(pos, lattice_x, lat, r, near, out, cmin, cmax, pad)


@njit(**_JIT)
def response_k(s: float, e0: float, tau_s: float, a_max: float) -> float:
    """∫₀ˢ e(σ)/e₀ dσ for the velocity error e of the path model (|v0 − u| = e₀ at s = 0): it
    decays as de/dt = −e/τ, but at most ``a_max`` (m/s²) fast, so a large turn first changes
    the velocity linearly at a_max until e = a_max·τ, then exponentially. a_max = inf: the
    plain first-order response τ(1 − e^(−s/τ))."""
    if s <= 0.0:
        return 0.0
    if not e0 > a_max * tau_s:
        return tau_s * (1.0 - math.exp(-s / tau_s))
    t1 = (e0 - a_max * tau_s) / a_max
    if s <= t1:
        return s - 0.5 * a_max * s * s / e0
    return t1 - 0.5 * a_max * t1 * t1 / e0 + (a_max * tau_s / e0) * tau_s * (1.0 - math.exp(-(s - t1) / tau_s))


@njit(**_JIT)
def response_paths(p: np.ndarray, v0: np.ndarray, d: np.ndarray, length: np.ndarray, speed: float, delay_s: float,
                   tau_s: float, a_max: float, vz_up: float, vz_down: float, segment: bool, tau_out: np.ndarray,
                   pos_out: np.ndarray) -> None:
    """Each candidate's predicted path: times (C, J+1) and positions (C, J+1, 3) from starts
    ``p`` and velocities ``v0`` (C, 3) along unit ``d`` over ``length``: the chord when
    ``segment``, else the delayed, acceleration-limited first-order velocity response toward
    the command with its vertical part clamped to [−vz_up, vz_down] (NED) as the controller
    clamps it (ObstacleModel.predicted_path, :func:`response_k`)."""
    C, J1 = tau_out.shape
    for c in range(C):
        ux, uy, uz = speed * d[c, 0], speed * d[c, 1], speed * d[c, 2]
        if not segment:
            uz = min(max(uz, -vz_up), vz_down)
        ex, ey, ez = v0[c, 0] - ux, v0[c, 1] - uy, v0[c, 2] - uz
        e0 = math.sqrt(ex * ex + ey * ey + ez * ez)
        for j in range(J1):
            t = length[c] / speed * j / (J1 - 1)
            tau_out[c, j] = t
            if segment:
                px, py, pz = p[c, 0] + t * ux, p[c, 1] + t * uy, p[c, 2] + t * uz
            else:
                s = max(t - delay_s, 0.0)
                e = min(t, delay_s)
                k = response_k(s, e0, tau_s, a_max)
                px = p[c, 0] + e * v0[c, 0] + s * ux + ex * k
                py = p[c, 1] + e * v0[c, 1] + s * uy + ey * k
                pz = p[c, 2] + e * v0[c, 2] + s * uz + ez * k
            pos_out[c, j, 0], pos_out[c, j, 1], pos_out[c, j, 2] = px, py, pz


@njit(**_JIT)
def _static_raw(pos: np.ndarray, sx: np.ndarray, sc: np.ndarray, sr: np.ndarray, sr_max: float, cx: np.ndarray,
                cxy: np.ndarray, cr: np.ndarray, ch: np.ndarray, cr_max: float, pad: float, out: np.ndarray) -> None:
    """out (C, J) = the pieces' distance to the nearest static sphere or trunk surface (+inf if none)."""
    a = np.ascontiguousarray(pos[:, :-1]).reshape(-1, 3)
    b = np.ascontiguousarray(pos[:, 1:]).reshape(-1, 3)
    flat = out.reshape(-1)
    flat[:] = np.inf
    if len(sr):
        spheres_min(a, b, sx, sc, sr, sr_max, pad, flat)
    if len(cr):
        cylinders_min(a, b, cx, cxy, cr, ch, cr_max, pad, flat)


@njit(**_JIT)
def _finish(pos: np.ndarray, vehicle_radius: float, bounds: np.ndarray, use_bounds: bool, out: np.ndarray) -> None:
    """Subtract the vehicle radius and lower each piece to its ends' clearance from the course
    walls (``bounds`` = y_min, y_max, alt_min, alt_max) when ``use_bounds``."""
    C, J = out.shape
    for c in range(C):
        for j in range(J):
            v = out[c, j] - vehicle_radius
            if use_bounds:
                for q in (j, j + 1):
                    y, alt = pos[c, q, 1], -pos[c, q, 2]
                    m = min(min(y - bounds[0], bounds[1] - y), min(alt - bounds[2], bounds[3] - alt)) - vehicle_radius
                    v = min(v, m)
            out[c, j] = v


@njit(**_JIT)
def sampled_pieces(pos: np.ndarray, lattice_x: np.ndarray, sx: np.ndarray, sc: np.ndarray, sr: np.ndarray,
                   sr_max: float, cx: np.ndarray, cxy: np.ndarray, cr: np.ndarray, ch: np.ndarray, cr_max: float,
                   lat: np.ndarray, dr: np.ndarray, pad: float, vehicle_radius: float, bounds: np.ndarray,
                   use_bounds: bool, out: np.ndarray) -> None:
    """Piece clearances (C, J) of given sampled paths ``pos`` (C, J+1, 3) at lattice steps
    ``lattice_x`` (C, J+1): static spheres and trunks, the moving spheres (``lat`` must hold
    the rows up to floor(max lattice_x) + 1), minus the vehicle radius, then the course walls.
    The candidate check of :func:`decide` and :meth:`ObstacleModel.piece_clearance`, and the
    step check of policy.experts.ceiling."""
    _static_raw(pos, sx, sc, sr, sr_max, cx, cxy, cr, ch, cr_max, pad, out)
    if len(dr):
        dynamic_pieces(pos, lattice_x, lat, dr, pad, out)
    _finish(pos, vehicle_radius, bounds, use_bounds, out)


# decide()'s scalar parameters: one float64 array per expert, packed by common.decision_params
(P_DELAY, P_TAU, P_SEGMENT, P_PAD, P_VR, P_BOUNDS, P_LOOK_MIN, P_LOOK_TIME, P_LOOK_MAX, P_DYN_DT,
 P_W_GOAL, P_W_SAFETY, P_W_X, P_W_Y, P_SAFETY_NORM, P_LAT_NORM, P_VERT_NORM, P_TURN,
 P_D_SAFETY, P_RELAX_STEP, P_MAX_RELAX, P_RELAX_HORIZON, P_HORIZON_MARGIN, P_AMAX, P_VZ_UP, P_VZ_DN,
 P_W_CONT) = range(27)
N_PARAMS = 27


@njit(**_JIT)
def _score(p: np.ndarray, d: np.ndarray, length: np.ndarray, clear: np.ndarray, axis: np.ndarray,
           goal: np.ndarray, course_alt: float, prm: np.ndarray, prev: np.ndarray, out: np.ndarray) -> None:
    """common.score_candidates, candidate by candidate."""
    gx, gy, gz = goal[0] - p[0], goal[1] - p[1], goal[2] - p[2]
    gn = max(math.sqrt(gx * gx + gy * gy + gz * gz), 1e-9)
    gx, gy, gz = gx / gn, gy / gn, gz / gn
    cos_eps = math.cos(1e-6)
    for c in range(len(clear)):
        s_goal = 0.5 * (1.0 + (d[c, 0] * gx + d[c, 1] * gy + d[c, 2] * gz))
        s_safety = min(max(clear[c] / prm[P_SAFETY_NORM], 0.0), 1.0)
        x_off = abs(p[1] + d[c, 1] * length[c]) / prm[P_LAT_NORM]
        y_off = abs(-(p[2] + d[c, 2] * length[c]) - course_alt) / prm[P_VERT_NORM]
        turning = d[c, 0] * axis[0] + d[c, 1] * axis[1] + d[c, 2] * axis[2] < cos_eps
        kappa = prm[P_TURN] if turning else 1.0
        s_cont = 0.5 * (1.0 + (d[c, 0] * prev[0] + d[c, 1] * prev[1] + d[c, 2] * prev[2]))
        out[c] = (prm[P_W_GOAL] * s_goal + prm[P_W_SAFETY] * s_safety + prm[P_W_X] * (1.0 - x_off)
                  - prm[P_W_Y] * kappa * y_off + prm[P_W_CONT] * s_cont)


@njit(**_JIT)
def _relax_select(clear: np.ndarray, score: np.ndarray, prm: np.ndarray) -> tuple[int, float, int]:
    """common.relax_and_select."""
    d_safety, step, max_steps = prm[P_D_SAFETY], prm[P_RELAX_STEP], int(prm[P_MAX_RELAX])
    best = clear.max()
    k = 0 if best > d_safety else int(math.floor((d_safety - best) / step))
    k = max(k - 1, 0)
    while k <= max_steps:
        margin = d_safety - k * step
        bi, bs = -1, -np.inf
        for c in range(len(clear)):
            if clear[c] > margin and (bi < 0 or score[c] > bs):
                bi, bs = c, score[c]
        if bi >= 0:
            return bi, margin, k
        k += 1
    return int(np.argmax(clear)), d_safety - max_steps * step, max_steps


@njit(**_JIT)
def decide(p: np.ndarray, v0: np.ndarray, wp: np.ndarray, first: np.ndarray, speed: float, t_s: float, goal_x: float,
           course_alt: float, axis: np.ndarray, prm: np.ndarray, prev: np.ndarray, J: int,
           sx: np.ndarray, sc: np.ndarray, sr: np.ndarray, sr_max: float,
           cx: np.ndarray, cxy: np.ndarray, cr: np.ndarray, ch: np.ndarray, cr_max: float, bounds: np.ndarray,
           lat: np.ndarray, dr: np.ndarray):
    """One planning decision of CandidateExpert (``evaluate`` then ``select``) for waypoints
    ``wp`` (C, 3) from position ``p`` and velocity ``v0``; ``first[c]`` is the index of the first
    candidate known to be the same waypoint as c (or c): only those paths are checked. Returns (piece
    clearances (C, J), whole-path clearances (C,), scores (C,), index, margin, relaxation steps,
    horizon pieces, lattice rows needed). When the dynamic lattice ``lat`` (K, N, 3; from step
    0) is too short for the paths the last value is the K needed and nothing else is valid
    (index −1): the caller extends it and calls again."""
    C = wp.shape[0]
    d, length, check = np.empty((C, 3)), np.empty(C), np.empty(C)
    look = max(prm[P_LOOK_MIN], prm[P_LOOK_TIME] * speed)
    for c in range(C):
        sx_, sy_, sz_ = wp[c, 0] - p[0], wp[c, 1] - p[1], wp[c, 2] - p[2]
        L = math.sqrt(sx_ * sx_ + sy_ * sy_ + sz_ * sz_)
        n = max(L, 1e-9)
        d[c, 0], d[c, 1], d[c, 2] = sx_ / n, sy_ / n, sz_ / n
        length[c] = L
        ch_ = max(L, look) if look > 0 else L
        check[c] = min(ch_, prm[P_LOOK_MAX])
    pspeed = max(speed, 0.5)
    uniq = np.nonzero(first == np.arange(C))[0]  # the candidates checked; the others copy first[c]
    U = len(uniq)
    pp, vv, du, cu = np.empty((U, 3)), np.empty((U, 3)), np.empty((U, 3)), np.empty(U)
    for u in range(U):
        pp[u], vv[u], du[u], cu[u] = p, v0, d[uniq[u]], check[uniq[u]]
    tau, pos, pu = np.empty((U, J + 1)), np.empty((U, J + 1, 3)), np.empty((U, J))
    response_paths(pp, vv, du, cu, pspeed, prm[P_DELAY], prm[P_TAU], prm[P_AMAX], prm[P_VZ_UP], prm[P_VZ_DN],
                   prm[P_SEGMENT] > 0, tau, pos)
    lx = (t_s + tau) / prm[P_DYN_DT]
    if len(dr):
        rows = int(math.floor(lx.max() + 1e-9)) + 2
        if lat.shape[0] < rows:
            return pu, length, length, -1, 0.0, 0, 0, rows
    sampled_pieces(pos, lx, sx, sc, sr, sr_max, cx, cxy, cr, ch, cr_max, lat, dr, prm[P_PAD], prm[P_VR], bounds,
                   prm[P_BOUNDS] > 0, pu)
    pieces = np.empty((C, J))
    row = np.empty(C, dtype=np.int64)
    for u in range(U):
        row[uniq[u]] = u
    for c in range(C):
        pieces[c] = pu[row[first[c]]]
    clear = np.empty(C)
    for c in range(C):
        clear[c] = pieces[c].min()
    goal = np.array([max(goal_x, p[0] + length.max()), 0.0, -course_alt])
    score = np.empty(C)
    _score(p, d, length, clear, axis, goal, course_alt, prm, prev, score)
    hm = prm[P_HORIZON_MARGIN]
    if prm[P_RELAX_HORIZON] == 0 or clear.max() > hm:
        i, margin, k = _relax_select(clear, score, prm)
        return pieces, clear, score, i, margin, k, J, 0
    cum = pieces.copy()  # horizon relaxation (common.relax_horizon_and_select)
    for c in range(C):
        for j in range(1, J):
            cum[c, j] = min(cum[c, j - 1], cum[c, j])
    h = J - 1
    while h > 1 and cum[:, h - 1].max() <= hm:
        h -= 1
    short = np.ascontiguousarray(cum[:, h - 1 if h >= 1 else J - 1])
    rescored = np.empty(C)
    _score(p, d, length, short, axis, goal, course_alt, prm, prev, rescored)
    i, margin, k = _relax_select(short, rescored, prm)
    return pieces, clear, score, i, margin, k, h, 0


@njit(**_JIT)
def decide_state(px: float, py: float, pz: float, vx: float, vy: float, vz: float, off: np.ndarray, first: np.ndarray,
                 speed: float, t_s: float, goal_x: float, course_alt: float, axis: np.ndarray, prm: np.ndarray,
                 prev: np.ndarray, J: int, sx: np.ndarray, sc: np.ndarray, sr: np.ndarray, sr_max: float,
                 cx: np.ndarray, cxy: np.ndarray, cr: np.ndarray, ch: np.ndarray, cr_max: float, bounds: np.ndarray,
                 lat: np.ndarray, dr: np.ndarray, pieces_out: np.ndarray, clear_out: np.ndarray,
                 score_out: np.ndarray) -> tuple[int, float, int, int, int, float, float, float]:
    """:func:`decide` for the waypoints ``p + off`` (offsets (C, 3)) from the state given as
    scalars: the whole of CandidateExpert.act's arithmetic in one call, returning scalars only
    (the Python around a call runs with cold caches between simulator steps, so every numpy
    call or array handed back there costs microseconds). Writes the piece clearances, path
    clearances and scores into the caller's ``pieces_out`` (C, J), ``clear_out``, ``score_out``
    (C,) and, when a decision was made, the unit direction to the chosen waypoint into ``prev``
    (the next decision's d_prev). Returns decide's index, margin, relaxation steps, horizon
    pieces and lattice rows needed, then that direction (ux, uy, uz); zeros and index −1 when
    the lattice is too short (nothing written)."""
    p = np.empty(3)
    p[0], p[1], p[2] = px, py, pz
    v0 = np.empty(3)
    v0[0], v0[1], v0[2] = vx, vy, vz
    wp = off + p
    pieces, clear, score, i, margin, k, h, rows = decide(p, v0, wp, first, speed, t_s, goal_x, course_alt, axis, prm,
                                                         prev, J, sx, sc, sr, sr_max, cx, cxy, cr, ch, cr_max, bounds,
                                                         lat, dr)
    if i < 0:
        return i, margin, k, h, rows, 0.0, 0.0, 0.0
    pieces_out[:, :] = pieces
    clear_out[:] = clear
    score_out[:] = score
    dx, dy, dz = wp[i, 0] - px, wp[i, 1] - py, wp[i, 2] - pz
    n = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
    ux, uy, uz = dx / n, dy / n, dz / n
    prev[0], prev[1], prev[2] = ux, uy, uz
    return i, margin, k, h, rows, ux, uy, uz
