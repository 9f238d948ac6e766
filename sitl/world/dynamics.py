"""Closed-form motion of the dynamic obstacles: any process, any time, no drift.

Both dynamic groups are pure functions of the simulated time ``t_s`` and of data stored in the
scene file, so the SITL, the perception process and an offline planner evaluating the same scene
at the same ``t_s`` get bit-identical positions, however many times and in whatever order they
ask. Nothing is integrated step by step at run time.

Staying in the box (DodgeDrone's generator lets trajectories leave the box and its player
ping-pongs the CSV; we keep the obstacles inside instead):
    every coordinate of the free-flight centre is *folded* into the group's box with a triangle
    wave, ``fold(x) = lo + L - |((x - lo) mod 2L) - L|``, ``L = hi - lo``. This is an elastic
    reflection of the centre at the box faces (the velocity component flips, the speed is
    kept), closed form and continuous in time. The box bounds the *centre*, not the surface.

Constant-velocity group (DodgeDrone ``ccc000``):
    ``p(t) = fold(p0 + v t)``.

Random-acceleration group (DodgeDrone ``ccccr0``, white-noise acceleration in ±5 m/s²):
    the acceleration is piecewise constant, ``a_k`` held for ``knot_dt_s`` on knot interval
    ``k``; the ``a_k`` are drawn once, seeded, and *stored in the scene file*. Position inside a
    knot interval is the exact quadratic ``p_k + v_k τ + ½ a_k τ²``, with the knot states
    ``(p_k, v_k)`` accumulated once (deterministically, float64, in a fixed order) when the
    scene is built. After the last knot (the horizon, ``K · knot_dt_s``) time ping-pongs
    (``t' = fold(t)`` over ``[0, horizon]``), as DodgeDrone's playback reverses at the end of
    its CSV, then the centre is folded into the box as above.
"""
from __future__ import annotations

import numpy as np

__all__ = ["fold_into_box", "fold_time", "knot_states", "random_acceleration_centers"]


def fold_into_box(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Triangle-wave fold of ``x`` (..., 3) into ``[lo, hi]`` per axis (elastic reflection)."""
    span = hi - lo
    y = np.mod(x - lo, 2.0 * span)
    return lo + span - np.abs(y - span)


def fold_time(t_s: float | np.ndarray, horizon_s: float) -> float | np.ndarray:
    """Ping-pong time over ``[0, horizon_s]``: 0 → H → 0 → H ... (continuous, period 2H);
    element by element for an array of times."""
    if np.ndim(t_s) == 0:
        y = float(np.mod(t_s, 2.0 * horizon_s))
        return horizon_s - abs(y - horizon_s)
    return horizon_s - np.abs(np.mod(t_s, 2.0 * horizon_s) - horizon_s)


def knot_states(
    center0_ned_m: np.ndarray, vel0_ned_m_s: np.ndarray, acc_ned_m_s2: np.ndarray, knot_dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Free-flight centres and velocities at the start of every knot interval.

    ``center0_ned_m``, ``vel0_ned_m_s``: (N, 3); ``acc_ned_m_s2``: (N, K, 3).
    Returns ``(p, v)``, each (N, K + 1, 3); index ``K`` is the state at the horizon.
    """
    n, k, _ = acc_ned_m_s2.shape
    p = np.empty((n, k + 1, 3))
    v = np.empty((n, k + 1, 3))
    p[:, 0] = center0_ned_m
    v[:, 0] = vel0_ned_m_s
    dt = knot_dt_s
    for i in range(k):  # K is a few hundred: a fixed-order loop keeps the sums reproducible
        a = acc_ned_m_s2[:, i]
        p[:, i + 1] = p[:, i] + v[:, i] * dt + 0.5 * a * dt * dt
        v[:, i + 1] = v[:, i] + a * dt
    return p, v


def random_acceleration_centers(
    knot_p: np.ndarray,
    knot_v: np.ndarray,
    acc_ned_m_s2: np.ndarray,
    knot_dt_s: float,
    t_s: float | np.ndarray,
    box_min_ned_m: np.ndarray,
    box_max_ned_m: np.ndarray,
) -> np.ndarray:
    """Centres (N, 3) of the random-acceleration group at ``t_s`` (see the module docstring);
    for an array of times (T,), the centres (T, N, 3) at each, bit-identical to asking one by one."""
    n_knots = acc_ned_m_s2.shape[1]
    horizon_s = n_knots * knot_dt_s
    if np.ndim(t_s) == 0:  # the simulator's collision check asks one time at a time: kept free of the array path's
        if knot_p.shape[0] == 0:  # fancy indexing (9 µs a call on this machine)
            return np.zeros((0, 3))
        tf = fold_time(t_s, horizon_s)
        k = min(int(tf // knot_dt_s), n_knots - 1)
        tau = tf - k * knot_dt_s
        a = acc_ned_m_s2[:, k]
        p = knot_p[:, k] + knot_v[:, k] * tau + 0.5 * a * tau * tau
        return fold_into_box(p, box_min_ned_m, box_max_ned_m)
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    tf = fold_time(t, horizon_s)
    k = np.minimum((tf // knot_dt_s).astype(np.int64), n_knots - 1)
    tau = (tf - k * knot_dt_s)[:, None, None]
    a = acc_ned_m_s2[:, k].transpose(1, 0, 2)  # (T, N, 3)
    p = knot_p[:, k].transpose(1, 0, 2) + knot_v[:, k].transpose(1, 0, 2) * tau + 0.5 * a * tau * tau
    return fold_into_box(p, box_min_ned_m, box_max_ned_m)
