"""What SPS and the grid baseline share: obstacle model, swept-segment feasibility, the score,
margin relaxation and the velocity command. Only the candidate waypoints differ between them,
so "grid and SPS score the same candidate identically" holds by construction (one code path).

Every candidate is the flight from the vehicle position ``p`` toward a waypoint ``w``: the straight
chord (``path_model="segment"``) or the path the vehicle flies when commanded along it
(``"response"``, default; see README.md). Its clearance is the minimum, along the path, of the
distance to every obstacle surface minus the vehicle radius (and, optionally, to the course's side
walls, ground and ceiling). Static spheres and trunks are tested piece by piece, exactly; dynamic
spheres are *predicted along the path*: the vehicle is at its predicted position at time
``t + τ`` and the obstacle at ``scene.obstacles_at(t + τ)``,
sampled on a global time lattice (cached, linearly interpolated) and tested interval by interval
with the exact relative-segment distance. A candidate is feasible when its clearance exceeds the
safety margin; when none is, the margin drops by ``relax_step_m`` until one is (paper). See
README.md in this folder for the interpretation of the score.
"""
from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from policy.experts import kernels
from policy.interface import Command, Observation

__all__ = [
    "FeasibilityConfig", "ScoreConfig", "ObstacleModel", "Evaluation", "CandidateExpert",
    "score_candidates", "relax_and_select", "relax_horizon_and_select", "frame_axes", "StraightLine",
    "velocity_direction", "CONTINUITY_REFS",
]

_BROAD_PAD_M = 2.5  # broad phase: obstacles farther than this from a path's box only saturate s_safety


@dataclass(frozen=True)
class FeasibilityConfig:
    d_safety_m: float = 0.5  # initial safety margin on the clearance (after the vehicle radius)
    relax_step_m: float = 0.2  # the paper's relaxation increment
    max_relax_steps: int = 100  # then fall back to the candidate with the largest clearance
    vehicle_radius_m: float = 0.15  # SimConfig.vehicle_radius_m
    include_bounds: bool = True  # side walls (y), ground and ceiling count as obstacles
    dyn_dt_s: float = 0.1  # time lattice for predicting dynamic obstacles
    path_model: str = "response"  # "segment": the straight chord; "response": the flown path
    path_samples: int = 6  # pieces per candidate path (the "segment" chord needs only 1 against static obstacles)
    response_delay_s: float = 0.1  # closed-loop velocity response of the SITL controller
    response_tau_s: float = 0.35
    response_accel_max_m_s2: float = math.inf  # the response's acceleration limit (inf: none; README.md)
    # the controller clamps the vertical velocity setpoint to MPC_Z_VEL_MAX_UP / _DN (3 / 2 m/s
    # in the SITL): with these set, the response path flies toward the command so clamped.
    # inf / inf (default): unclamped, as before; measured in README.md
    response_vz_up_max_m_s: float = math.inf
    response_vz_down_max_m_s: float = math.inf
    # feasibility look-ahead decoupled from the waypoint distance: each candidate *direction* is
    # checked out to max(|waypoint - p|, lookahead_min_m, lookahead_time_s * speed) while the
    # command still points at the waypoint. 0 / 0: check only to the waypoint (paper-literal).
    # The grid's waypoints are all >= 8 m away, so lookahead_min_m <= 8 leaves it unchanged.
    lookahead_min_m: float = 0.0
    lookahead_time_s: float = 0.0
    lookahead_max_m: float = math.inf  # and at most this far (inf: never shorter than the waypoint)
    # when even the relaxed margin is below trapped_margin_m (every candidate blocked), command
    # trapped_speed_factor * v_set instead of v_set. 1.0: never slow down (paper).
    trapped_speed_factor: float = 1.0
    trapped_margin_m: float = 0.0
    # when no candidate keeps horizon_margin_m over its whole path, judge them over a shorter
    # horizon (the first k of path_samples pieces, k = J-1 .. 1) before relaxing the margin
    # further: an obstacle 15 m ahead can still be dodged later, one 3 m ahead cannot. False:
    # the paper's rule (relax the margin over the whole path until a command exists).
    relax_horizon: bool = True
    horizon_margin_m: float = 0.1
    # dead-end check (not in the paper; 0 = off): every candidate that keeps horizon_margin_m is
    # continued from the end of its path by a fan of flights of the same length about the
    # sampling axis, yaw (and, where vertical moves are allowed, pitch) in
    # linspace(-continuation_angle_rad, +continuation_angle_rad, 2 k + 1), k = continuation_steps;
    # the best of the fan's clearances counts as one more piece of the candidate's path.
    continuation_steps: int = 0
    continuation_angle_rad: float = math.pi / 6
    continuation_samples: int = 3
    # "numba": the compiled loops of policy/experts/kernels.py; "numpy": the matrix formulation
    # below (the reference; same clearances to rounding, tested)
    kernels: str = "numba"

    def __post_init__(self) -> None:
        if not self.relax_step_m > 0:
            raise ValueError(f"relax_step_m must be > 0, got {self.relax_step_m}")
        if self.kernels not in ("numba", "numpy"):
            raise ValueError(f"kernels must be 'numba' or 'numpy', got {self.kernels!r}")
        if self.path_model not in ("segment", "response"):
            raise ValueError(f"path_model must be 'segment' or 'response', got {self.path_model!r}")
        if self.path_samples < 1 or not self.response_tau_s > 0 or self.response_delay_s < 0:
            raise ValueError("path_samples must be >= 1, response_tau_s > 0, response_delay_s >= 0")
        if not (self.response_vz_up_max_m_s > 0 and self.response_vz_down_max_m_s > 0):
            raise ValueError("response_vz_up_max_m_s and response_vz_down_max_m_s must be > 0 (inf: unclamped)")
        if not self.response_accel_max_m_s2 > 0:
            raise ValueError(f"response_accel_max_m_s2 must be > 0 (inf: no limit), got {self.response_accel_max_m_s2}")
        if not self.lookahead_max_m > 0:
            raise ValueError(f"lookahead_max_m must be > 0, got {self.lookahead_max_m}")
        if self.lookahead_min_m < 0 or self.lookahead_time_s < 0 or not 0 < self.trapped_speed_factor <= 1:
            raise ValueError("lookahead_min_m, lookahead_time_s must be >= 0, trapped_speed_factor in (0, 1]")
        if self.continuation_steps < 0 or self.continuation_samples < 1 or not 0 < self.continuation_angle_rad < math.pi / 2:
            raise ValueError("continuation_steps must be >= 0, continuation_samples >= 1, continuation_angle_rad in (0, π/2)")
        if self.vehicle_radius_m < 0 or self.max_relax_steps < 0 or not self.dyn_dt_s > 0:
            raise ValueError("vehicle_radius_m and max_relax_steps must be >= 0, dyn_dt_s > 0")


CONTINUITY_REFS = ("previous", "velocity")


@dataclass(frozen=True)
class ScoreConfig:
    """score = w_goal s_goal + w_safety s_safety + w_x_offset (1 - x_off) - w_y_offset κ y_off
    [+ w_continuity s_cont].

    s_goal = (1 + cos∠(d, goal direction)) / 2; s_safety = clip(clearance / safety_norm_m, 0, 1);
    x_off = |waypoint y| / lateral_norm_m (lateral deviation from the course centre line);
    y_off = |waypoint altitude - course altitude| / vertical_norm_m (longitudinal-plane
    deviation); κ = turn_factor for a candidate that turns off the sampling axis, else 1.
    The paper's weights are 0.2 / 0.4 / 0.4 and its formula adds s_y,offset unweighted (1.0).
    Not in the paper: s_cont = (1 + cos∠(d, d_prev)) / 2, d_prev the direction chosen at the
    previous decision (0.5 for every candidate at the first one), so that a plan re-made 30 times
    a second does not swap between two near-equal dodges; ``w_continuity`` = 0 (the paper) is off
    (measured in README.md). ``continuity_ref="velocity"`` takes d_prev from the vehicle's
    measured velocity instead (horizontal speed over 0.5 m/s, else no term): the tie-break then
    depends only on the observed state, which a student also gets, so its labels keep to the side
    the vehicle is already moving to without hidden memory (policy/experts/README.md)."""

    w_goal: float = 0.2
    w_safety: float = 0.4
    w_x_offset: float = 0.4
    w_y_offset: float = 1.0
    turn_factor: float = 1.2
    safety_norm_m: float = 2.0
    lateral_norm_m: float = 10.0  # course half-width
    vertical_norm_m: float = 5.0  # half the course's altitude range
    w_continuity: float = 0.0  # not in the paper (0 = off): the previous decision's direction
    continuity_ref: str = "previous"  # or "velocity": d_prev from the measured velocity

    def __post_init__(self) -> None:
        if min(self.safety_norm_m, self.lateral_norm_m, self.vertical_norm_m) <= 0:
            raise ValueError("score normalisation distances must be > 0")
        if self.continuity_ref not in CONTINUITY_REFS:
            raise ValueError(f"continuity_ref must be one of {CONTINUITY_REFS}, got {self.continuity_ref!r}")


def velocity_direction(vel_ned_m_s: np.ndarray, min_speed_m_s: float = 0.5) -> np.ndarray:
    """The velocity's 3-D unit direction, or zeros below ``min_speed_m_s`` horizontally
    (hovering: the direction is noise). As a continuity reference, zeros give every candidate
    s_cont = 0.5, which leaves the choice unchanged."""
    v = np.asarray(vel_ned_m_s, dtype=np.float64)
    n = float(np.linalg.norm(v))
    return v / n if math.hypot(v[0], v[1]) > min_speed_m_s else np.zeros(3)


def frame_axes(axis_ned: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, lateral, vertical) unit vectors of a sampling frame: lateral = ẑ × forward
    (east for a north axis), vertical = forward × lateral (down for a level axis)."""
    x, y, z = (float(c) for c in axis_ned)
    n = math.sqrt(x * x + y * y + z * z)
    x, y, z = x / n, y / n, z / n
    h = math.hypot(x, y)  # ẑ × a = (-y, x, 0)
    ly, lx = (1.0, 0.0) if h < 1e-9 else (x / h, -y / h)
    # forward × lateral, with lateral = (lx, ly, 0)
    return (np.array([x, y, z]), np.array([lx, ly, 0.0]), np.array([-z * ly, z * lx, x * ly - y * lx]))


COURSE_AXIS = np.array([1.0, 0.0, 0.0])  # the sampling axis of axis="course" (read-only, shared)
COURSE_AXIS.flags.writeable = False
COURSE_FRAME = frame_axes(COURSE_AXIS)
for _a in COURSE_FRAME:
    _a.flags.writeable = False


def _response_k(s: np.ndarray, e0: np.ndarray, tau_s: float, a_max: float) -> np.ndarray:
    """:func:`kernels.response_k`, vectorised (the numpy reference)."""
    plain = tau_s * (1.0 - np.exp(-s / tau_s))
    if not math.isfinite(a_max):
        return plain
    limited = e0 > a_max * tau_s
    e = np.where(limited, e0, 1.0)
    t1 = np.where(limited, (e0 - a_max * tau_s) / a_max, 0.0)
    lin = s - 0.5 * a_max * s * s / e
    tail = t1 - 0.5 * a_max * t1 * t1 / e + (a_max * tau_s / e) * tau_s * (1.0 - np.exp(-np.maximum(s - t1, 0.0) / tau_s))
    return np.where(limited, np.where(s <= t1, lin, tail), plain)


def _pieces_point_dist(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distance (M, N) from points ``c`` (N, k) to line pieces ``a -> b`` ((M, k) each), by two
    matrix products (no (M, N, k) temporaries)."""
    g = b - a
    ln = np.sqrt(np.einsum("mk,mk->m", g, g))
    u = g / np.maximum(ln, 1e-12)[:, None]
    proj = u @ c.T - np.einsum("mk,mk->m", u, a)[:, None]  # (c - a)·u
    t = np.clip(proj, 0.0, ln[:, None])
    ac2 = np.einsum("mk,mk->m", a, a)[:, None] - 2.0 * (a @ c.T) + np.einsum("nk,nk->n", c, c)[None, :]
    return np.sqrt(np.maximum(ac2 - 2.0 * t * proj + t * t, 0.0))


class ObstacleModel:
    """Privileged obstacle knowledge of one scene, laid out for fast candidate checks."""

    def __init__(self, scene: Any, cfg: FeasibilityConfig) -> None:
        self.cfg = cfg
        self.compiled = cfg.kernels == "numba"
        self.course = getattr(scene, "course", None)
        snap = scene.obstacles_at(0.0)
        self.scene = scene
        n_dyn = 0
        if getattr(scene, "has_dynamic", False):
            n_dyn = len(scene.constant_velocity.radii_m) + len(scene.random_acceleration.radii_m)
        self.n_static = len(snap.sphere_radii_m) - n_dyn
        c, r = snap.sphere_centers_ned_m[: self.n_static], snap.sphere_radii_m[: self.n_static]
        order = np.argsort(c[:, 0], kind="stable")
        self.sc, self.sr = c[order], r[order]
        self.sx = self.sc[:, 0].copy()
        self.sr_max = float(r.max()) if len(r) else 0.0
        cxy, cr, ch = snap.cylinder_centers_xy_m, snap.cylinder_radii_m, snap.cylinder_heights_m
        order = np.argsort(cxy[:, 0], kind="stable")
        self.cxy, self.cr, self.ch = cxy[order], cr[order], ch[order]
        self.cx = self.cxy[:, 0].copy()
        self.cr_max = float(cr.max()) if len(cr) else 0.0
        self.dr = snap.sphere_radii_m[self.n_static:]
        b = self.course
        self._bounds = np.array([b.y_min_m, b.y_max_m, b.alt_min_m, b.alt_max_m] if b is not None else [0.0] * 4)
        self.sc, self.sx, self.cxy, self.cx = (np.ascontiguousarray(x, dtype=np.float64)
                                               for x in (self.sc, self.sx, self.cxy, self.cx))
        self.sr, self.cr, self.ch = (np.ascontiguousarray(x, dtype=np.float64) for x in (self.sr, self.cr, self.ch))
        self._lat = np.zeros((0, len(self.dr), 3))
        self._parent: ObstacleModel | None = None  # set on a subset() view
        self._dyn_mask = np.zeros(0, bool)
        self._forest = len(self.cr) > 0 and len(self.sr) + len(self.dr) == 0

    @property
    def forest(self) -> bool:
        """A forest scene (trunks only); a :meth:`subset` keeps its scene's answer."""
        return self._forest

    def subset(self, static: np.ndarray, trunks: np.ndarray, moving: np.ndarray) -> ObstacleModel:
        """A model that knows only the obstacles of the boolean masks (static spheres and trunks
        in this model's x-sorted order, moving spheres in scene order; policy.experts.visible).
        It shares this model's dynamic lattice and keeps its scene kind and course bounds;
        ``sr_max``/``cr_max`` stay this model's (an upper bound keeps the broad phase exact)."""
        view = copy.copy(self)
        c = np.ascontiguousarray
        view.sc, view.sr, view.sx = c(self.sc[static]), c(self.sr[static]), c(self.sx[static])
        view.cxy, view.cr, view.ch, view.cx = c(self.cxy[trunks]), c(self.cr[trunks]), c(self.ch[trunks]), c(self.cx[trunks])
        view.dr = c(self.dr[moving])
        view._parent, view._dyn_mask = self, np.asarray(moving, bool)
        view._lat = c(self._lat[:, view._dyn_mask])
        return view

    def with_points(self, centers_ned_m: np.ndarray, radius_m: float) -> ObstacleModel:
        """A model whose only obstacles are spheres of ``radius_m`` at ``centers_ned_m`` (N, 3): no
        trunks, no moving spheres, this model's scene kind and course bounds
        (policy.experts.visible, ``view="depth"``)."""
        view = self.subset(np.zeros(len(self.sr), bool), np.zeros(len(self.cr), bool), np.zeros(len(self.dr), bool))
        c = np.asarray(centers_ned_m, dtype=np.float64).reshape(-1, 3)
        if np.any(c[1:, 0] < c[:-1, 0]):  # the kernels' broad phase needs them by x; cube centres come so
            c = c[np.argsort(c[:, 0], kind="stable")]
        c = np.ascontiguousarray(c)
        view.sc, view.sx = c, np.ascontiguousarray(c[:, 0])
        view.sr, view.sr_max = np.full(len(c), float(radius_m)), float(radius_m)
        return view

    def kernel_args(self) -> tuple:
        """The obstacle arguments of :func:`kernels.decide` and :func:`kernels.decide_state`, in
        their order (the lattice as it is now: read again after :meth:`ensure_lattice`)."""
        return (self.sx, self.sc, self.sr, self.sr_max, self.cx, self.cxy, self.cr, self.ch, self.cr_max, self._bounds,
                self._lat, self.dr)

    # ------------------------------------------------------------------ dynamic prediction
    def ensure_lattice(self, rows: int) -> np.ndarray:
        """The dynamic sphere centres (K >= rows, N, 3) at lattice steps 0 .. K−1 (``dyn_dt_s``
        apart), from ``scene.obstacles_at``; grown in chunks as the flight goes on, never recomputed."""
        if self._parent is not None:  # a subset: grow the full model's lattice, take our columns
            if rows > len(self._lat):
                self._lat = np.ascontiguousarray(self._parent.ensure_lattice(rows)[:, self._dyn_mask])
            return self._lat
        have = len(self._lat)
        if rows > have:
            k = np.arange(have, max(rows, 2 * have, 64))
            new = self.scene.dynamic_centers_at(k * self.cfg.dyn_dt_s)  # = obstacles_at(k dt), row by row
            self._lat = np.ascontiguousarray(np.concatenate([self._lat, new]), dtype=np.float64)
        return self._lat

    def sampled_clearance(self, pos_ned_m: np.ndarray, t_s: np.ndarray, dynamic: bool = True,
                          pad_m: float = _BROAD_PAD_M) -> np.ndarray:
        """Piece clearances (C, J) of sampled paths (C, J+1, 3) at times ``t_s`` (broadcast to
        (C, J+1)): every obstacle (the moving spheres where they are at those times, unless
        ``dynamic`` is False), minus the vehicle radius, and with ``include_bounds`` the course
        walls, ground and ceiling. Obstacles whose surface is farther than ``pad_m`` from a piece's
        box are left out, so the result is exact below ``pad_m`` − vehicle radius and at least
        that above it (compiled: kernels.sampled_pieces; policy.experts.ceiling)."""
        pos = np.ascontiguousarray(pos_ned_m, dtype=np.float64)
        if pos.ndim != 3 or pos.shape[1] < 2 or pos.shape[2] != 3:
            raise ValueError(f"pos_ned_m must have shape (C, J+1 >= 2, 3), got {pos.shape}")
        t = np.broadcast_to(np.asarray(t_s, dtype=np.float64), pos.shape[:2])
        dr = self.dr if dynamic else self.dr[:0]
        if len(dr):
            self.dynamic_lattice(float(t.min()), float(t.max()))  # the lattice rows these times need
        out = np.empty((pos.shape[0], pos.shape[1] - 1))
        kernels.sampled_pieces(pos, np.ascontiguousarray(t / self.cfg.dyn_dt_s), self.sx, self.sc, self.sr, self.sr_max,
                               self.cx, self.cxy, self.cr, self.ch, self.cr_max, self._lat, dr, float(pad_m),
                               self.cfg.vehicle_radius_m, self._bounds,
                               self.cfg.include_bounds and self.course is not None, out)
        return out

    def dynamic_centers(self, t_s: np.ndarray, subset: np.ndarray | None = None) -> np.ndarray:
        """Dynamic sphere centres (..., N, 3) at times ``t_s`` (any shape): ``scene.obstacles_at``
        on a lattice of ``dyn_dt_s``, cached, linearly interpolated in between."""
        t = np.asarray(t_s, dtype=np.float64)
        k0, table = self.dynamic_lattice(float(t.min()), float(t.max()))
        return self._interpolate(k0, table if subset is None else table[:, subset], t)

    def _interpolate(self, k0: int, table: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Centres (..., N, 3) at times ``t`` from the lattice ``table`` (K, N, 3) starting at step k0."""
        x = t / self.cfg.dyn_dt_s
        k = np.floor(x + 1e-9).astype(np.int64)
        frac = (x - k)[..., None, None]
        return (1.0 - frac) * table[k - k0] + frac * table[k - k0 + 1]

    def dynamic_lattice(self, t0_s: float, t1_s: float) -> tuple[int, np.ndarray]:
        """(k0, centres (K, N, 3)) of every dynamic sphere at the lattice steps k0 .. k0+K−1
        that bracket [t0, t1] (the last one past t1, for interpolation)."""
        dt = self.cfg.dyn_dt_s
        k0, k1 = math.floor(t0_s / dt + 1e-9), math.floor(t1_s / dt + 1e-9)
        if k0 < 0:
            raise ValueError(f"dynamic obstacles are predicted from t = 0 on, asked for t = {t0_s} s")
        return k0, self.ensure_lattice(k1 + 2)[k0:k1 + 2]

    # ------------------------------------------------------------------ the swept-path test
    def predicted_path(self, p: np.ndarray, v0: np.ndarray, d: np.ndarray, length: np.ndarray,
                       speed_m_s: float, samples: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(times (C, J+1) s from now, positions (C, J+1, 3)) of the flight toward each waypoint.

        ``segment``: the straight chord ``p + d·v·τ``. ``response``: the velocity relaxes from
        ``v0`` to ``v·d`` (its vertical part clamped to the controller's limits,
        ``response_vz_*_max_m_s``) after ``response_delay_s`` with time constant ``response_tau_s``
        (the closed-loop response of our controller, measured), so the path bends out of the
        current motion instead of jumping onto the chord. ``p`` and ``v0`` are (3,) or one per
        candidate (C, 3); ``samples`` overrides ``path_samples``."""
        cfg = self.cfg
        samples = cfg.path_samples if samples is None else samples
        tau = (length / speed_m_s)[:, None] * np.linspace(0.0, 1.0, samples + 1)[None, :]
        u = (speed_m_s * d)[:, None, :]
        p = p[:, None, :] if p.ndim == 2 else p  # one start per candidate, or one for all
        v0 = v0[:, None, :] if v0.ndim == 2 else v0
        if cfg.path_model == "segment":
            return tau, p + tau[..., None] * u
        dl, tc, am = cfg.response_delay_s, cfg.response_tau_s, cfg.response_accel_max_m_s2
        u = self._clamped(u)
        s = np.maximum(tau - dl, 0.0)[..., None]
        early = np.minimum(tau, dl)[..., None]
        e0 = np.sqrt(((v0 - u) ** 2).sum(axis=-1, keepdims=True))
        pos = p + early * v0 + s * u + (v0 - u) * _response_k(s, e0, tc, am)
        return tau, pos

    def _clamped(self, u: np.ndarray) -> np.ndarray:
        """The commanded velocities ``u`` (..., 3) with the vertical part clamped as the controller does."""
        u = u.copy()
        u[..., 2] = np.clip(u[..., 2], -self.cfg.response_vz_up_max_m_s, self.cfg.response_vz_down_max_m_s)
        return u

    def end_velocity(self, v0: np.ndarray, d: np.ndarray, length: np.ndarray, speed_m_s: float) -> np.ndarray:
        """Velocity (C, 3) at the end of :meth:`predicted_path` (where the continuation starts)."""
        u = speed_m_s * d
        if self.cfg.path_model == "segment":
            return u
        cfg = self.cfg
        u = self._clamped(u)
        s = np.maximum(length / speed_m_s - cfg.response_delay_s, 0.0)[:, None]
        e0 = np.sqrt(((v0 - u) ** 2).sum(axis=-1, keepdims=True))
        tc, am = cfg.response_tau_s, cfg.response_accel_max_m_s2
        if not math.isfinite(am):
            return u + (v0 - u) * np.exp(-s / tc)
        t1 = np.maximum(e0 - am * tc, 0.0) / am  # the linear (acceleration-limited) phase
        lin = np.where(e0 > 0, 1.0 - am * np.minimum(s, t1) / np.maximum(e0, 1e-12), 1.0)
        return u + (v0 - u) * lin * np.exp(-np.maximum(s - t1, 0.0) / tc)

    def path_clearance(self, p: np.ndarray, v0: np.ndarray, d: np.ndarray, length: np.ndarray,
                       t_s: float, speed_m_s: float) -> np.ndarray:
        """Clearance (C,) of the flight toward waypoints ``p + length·d`` (d unit, (C, 3))."""
        return self.piece_clearance(p, v0, d, length, t_s, speed_m_s).min(axis=1)

    def piece_clearance(self, p: np.ndarray, v0: np.ndarray, d: np.ndarray, length: np.ndarray,
                        t_s: float | np.ndarray, speed_m_s: float, samples: int | None = None) -> np.ndarray:
        """Clearance (C, J) of each of the ``path_samples`` (or ``samples``) pieces of every
        candidate's flight; ``p``, ``v0`` (3,) or (C, 3) and ``t_s`` scalar or (C,) are where,
        how fast and when each flight starts."""
        cfg = self.cfg
        speed = max(speed_m_s, 0.5)
        if self.compiled:
            return self._piece_clearance_compiled(p, v0, d, length, t_s, speed, samples)
        tau, pos = self.predicted_path(np.asarray(p, dtype=np.float64), np.asarray(v0, dtype=np.float64),
                                       d, length, speed, samples)
        C, J = len(d), pos.shape[1] - 1
        a, b = pos[:, :-1].reshape(-1, 3), pos[:, 1:].reshape(-1, 3)
        lo, hi = pos.reshape(-1, 3).min(axis=0), pos.reshape(-1, 3).max(axis=0)
        best = np.full((C, J), np.inf)
        pad = _BROAD_PAD_M
        if len(self.sr):
            i0, i1 = np.searchsorted(self.sx, (lo[0] - pad - self.sr_max, hi[0] + pad + self.sr_max))
            c, r = self.sc[i0:i1], self.sr[i0:i1]
            near = np.all((c > lo - pad - r[:, None]) & (c < hi + pad + r[:, None]), axis=1)
            if near.any():
                dist = _pieces_point_dist(a, b, c[near]) - r[near]
                best = dist.min(axis=1).reshape(C, J)
        if len(self.cr):
            i0, i1 = np.searchsorted(self.cx, (lo[0] - pad - self.cr_max, hi[0] + pad + self.cr_max))
            c, r, h = self.cxy[i0:i1], self.cr[i0:i1], self.ch[i0:i1]
            near = np.all((c > lo[:2] - pad - r[:, None]) & (c < hi[:2] + pad + r[:, None]), axis=1)
            if near.any():
                dist = _pieces_point_dist(a[:, :2], b[:, :2], c[near]) - r[near]
                # a piece entirely above a trunk's top clears it by the height difference
                above = np.minimum(-a[:, 2], -b[:, 2])[:, None] - h[near][None, :]
                dist = np.where(above > 0, np.hypot(np.maximum(dist, 0.0), above), dist)
                best = np.minimum(best, dist.min(axis=1).reshape(C, J))
        if len(self.dr):
            best = np.minimum(best, self._dynamic_clearance(pos, np.reshape(t_s, (-1, 1)) + tau, lo, hi))
        best = best - cfg.vehicle_radius_m
        if cfg.include_bounds and self.course is not None:
            m = self.bounds_clearance_samples(pos)
            best = np.minimum(best, np.minimum(m[:, :-1], m[:, 1:]))
        return best

    def _piece_clearance_compiled(self, p, v0, d, length, t_s, speed: float, samples: int | None) -> np.ndarray:
        """:meth:`piece_clearance` through :func:`kernels.response_paths` and :meth:`sampled_clearance`."""
        cfg = self.cfg
        C, J = len(d), cfg.path_samples if samples is None else samples
        p = np.ascontiguousarray(np.broadcast_to(np.asarray(p, dtype=np.float64), (C, 3)))
        v0 = np.ascontiguousarray(np.broadcast_to(np.asarray(v0, dtype=np.float64), (C, 3)))
        tau, pos = np.empty((C, J + 1)), np.empty((C, J + 1, 3))
        kernels.response_paths(p, v0, np.ascontiguousarray(d, dtype=np.float64), np.asarray(length, dtype=np.float64),
                               float(speed), cfg.response_delay_s, cfg.response_tau_s, cfg.response_accel_max_m_s2,
                               cfg.response_vz_up_max_m_s, cfg.response_vz_down_max_m_s, cfg.path_model == "segment",
                               tau, pos)
        return self.sampled_clearance(pos, np.reshape(t_s, (-1, 1)) + tau)

    def continuation_clearance(self, p: np.ndarray, v0: np.ndarray, d: np.ndarray, length: np.ndarray,
                               t_s: float, speed_m_s: float, fan: np.ndarray, todo: np.ndarray) -> np.ndarray:
        """Per candidate (C,): the best clearance over the fan (K, 3 unit) of flights that
        continue from the end of its path, for the candidates in ``todo`` (bool (C,)); +inf for
        the others (see ``FeasibilityConfig.continuation_steps``)."""
        out = np.full(len(d), np.inf)
        idx = np.flatnonzero(todo)
        if len(idx) == 0:
            return out
        speed = max(speed_m_s, 0.5)
        v0 = np.asarray(v0, dtype=np.float64)
        _, pos = self.predicted_path(np.asarray(p, dtype=np.float64), v0, d[idx], length[idx], speed, samples=1)
        v_end = self.end_velocity(v0, d[idx], length[idx], speed)
        K = len(fan)
        c = self.piece_clearance(np.repeat(pos[:, -1], K, axis=0), np.repeat(v_end, K, axis=0),
                                 np.tile(fan, (len(idx), 1)), np.repeat(length[idx], K),
                                 t_s + np.repeat(length[idx] / speed, K), speed, self.cfg.continuation_samples)
        out[idx] = c.min(axis=1).reshape(len(idx), K).max(axis=1)
        return out

    def _dynamic_clearance(self, pos: np.ndarray, t_abs: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Per piece (C, J), the numpy reference of :func:`kernels.dynamic_pieces`: vehicle and
        obstacle both move linearly between samples, so the closest approach is the distance of
        the relative segment to the origin (exact)."""
        pad = _BROAD_PAD_M
        k0, table = self.dynamic_lattice(float(t_abs.min()), float(t_abs.max()))  # one lattice per call
        cmin, cmax = table.min(axis=0), table.max(axis=0)  # the swept box of each centre
        r = self.dr
        near = np.flatnonzero(np.all((cmax > lo - pad - r[:, None]) & (cmin < hi + pad + r[:, None]), axis=1))
        if len(near) == 0:
            return np.full((len(pos), pos.shape[1] - 1), np.inf)
        cen, r = self._interpolate(k0, table[:, near], t_abs), r[near]  # (C, J+1, N, 3)
        e = pos[:, :-1, None, :] - cen[:, :-1]  # (C, J, N, 3) relative at interval start
        g = pos[:, 1:, None, :] - cen[:, 1:] - e
        gg = np.einsum("cjnk,cjnk->cjn", g, g)
        s = np.clip(-np.einsum("cjnk,cjnk->cjn", e, g) / np.maximum(gg, 1e-12), 0.0, 1.0)
        q = e + s[..., None] * g
        return (np.sqrt(np.einsum("cjnk,cjnk->cjn", q, q)) - r).min(axis=2)

    def bounds_clearance_samples(self, pos: np.ndarray) -> np.ndarray:
        """Distance (C, J+1) from the path samples (C, J+1, 3) to the side walls, ground and
        ceiling, minus the vehicle radius. The x faces are not walls to the planner: waypoints
        may lie past the goal. (The walls are planes, so a piece's minimum is at an end.)"""
        b = self.course
        y, alt = pos[..., 1], -pos[..., 2]
        m = np.minimum(np.minimum(y - b.y_min_m, b.y_max_m - y), np.minimum(alt - b.alt_min_m, b.alt_max_m - alt))
        return m - self.cfg.vehicle_radius_m


def score_candidates(p: np.ndarray, d: np.ndarray, length: np.ndarray, clearance: np.ndarray,
                     axis: np.ndarray, goal_ned: np.ndarray, course_alt_m: float,
                     cfg: ScoreConfig, prev_dir: np.ndarray | None = None) -> np.ndarray:
    """The paper's weighted score (C,) for candidate segments (see :class:`ScoreConfig`);
    ``prev_dir`` the continuity term's unit reference direction, the previous decision's or the
    velocity's (``CandidateExpert.continuity_direction``; None or zeros: none, s_cont = 0.5)."""
    w = p + d * length[:, None]
    g = goal_ned - p
    g = g / max(math.sqrt(float(g @ g)), 1e-9)
    s_goal = 0.5 * (1.0 + d @ g)
    s_safety = np.clip(clearance / cfg.safety_norm_m, 0.0, 1.0)
    x_off = np.abs(w[:, 1]) / cfg.lateral_norm_m
    y_off = np.abs(-w[:, 2] - course_alt_m) / cfg.vertical_norm_m
    turning = d @ axis < math.cos(1e-6)
    kappa = np.where(turning, cfg.turn_factor, 1.0)
    prev = np.zeros(3) if prev_dir is None else np.asarray(prev_dir, dtype=np.float64)
    s_cont = 0.5 * (1.0 + d @ prev)
    return (cfg.w_goal * s_goal + cfg.w_safety * s_safety + cfg.w_x_offset * (1.0 - x_off)
            - cfg.w_y_offset * kappa * y_off + cfg.w_continuity * s_cont)


def relax_and_select(clearance: np.ndarray, score: np.ndarray, cfg: FeasibilityConfig) -> tuple[int, float, int]:
    """(index, margin used, relaxation steps): the best-scoring candidate whose clearance exceeds
    the margin, relaxing it by ``relax_step_m`` until one does."""
    best = float(clearance.max())
    k = 0 if best > cfg.d_safety_m else int(math.floor((cfg.d_safety_m - best) / cfg.relax_step_m))
    k = max(k - 1, 0)  # start one step early: guards against rounding in the floor above
    while k <= cfg.max_relax_steps:
        margin = cfg.d_safety_m - k * cfg.relax_step_m
        feasible = clearance > margin
        if feasible.any():
            return int(np.argmax(np.where(feasible, score, -np.inf))), margin, k
        k += 1
    return int(np.argmax(clearance)), cfg.d_safety_m - cfg.max_relax_steps * cfg.relax_step_m, cfg.max_relax_steps


def relax_horizon_and_select(pieces: np.ndarray, score: np.ndarray, score_of, cfg: FeasibilityConfig
                             ) -> tuple[int, float, int, int]:
    """(index, margin, relaxation steps, horizon in pieces). When some candidate keeps
    ``horizon_margin_m`` over its whole path (C, J pieces), exactly :func:`relax_and_select`.
    Otherwise the candidates are judged over the longest horizon of the first k < J pieces
    that some candidate keeps that margin over (k = 1 when none does), rescored with that
    horizon's clearance by ``score_of``, then :func:`relax_and_select`."""
    whole = pieces.min(axis=1)
    J = pieces.shape[1]
    if float(whole.max()) > cfg.horizon_margin_m:
        return (*relax_and_select(whole, score, cfg), J)
    cum = np.minimum.accumulate(pieces, axis=1)
    k = J - 1
    while k > 1 and float(cum[:, k - 1].max()) <= cfg.horizon_margin_m:
        k -= 1
    clear = cum[:, k - 1]
    return (*relax_and_select(clear, score_of(clear), cfg), k)


def decision_params(feas: FeasibilityConfig, score: ScoreConfig, has_course: bool) -> np.ndarray:
    """The scalar settings of :func:`kernels.decide`, packed at its ``P_*`` indices."""
    K = kernels
    prm = np.zeros(K.N_PARAMS)
    for i, v in ((K.P_DELAY, feas.response_delay_s), (K.P_TAU, feas.response_tau_s), (K.P_AMAX, feas.response_accel_max_m_s2),
                 (K.P_VZ_UP, feas.response_vz_up_max_m_s), (K.P_VZ_DN, feas.response_vz_down_max_m_s),
                 (K.P_SEGMENT, feas.path_model == "segment"), (K.P_PAD, _BROAD_PAD_M), (K.P_VR, feas.vehicle_radius_m),
                 (K.P_BOUNDS, feas.include_bounds and has_course), (K.P_LOOK_MIN, feas.lookahead_min_m),
                 (K.P_LOOK_TIME, feas.lookahead_time_s), (K.P_LOOK_MAX, feas.lookahead_max_m), (K.P_DYN_DT, feas.dyn_dt_s),
                 (K.P_W_GOAL, score.w_goal), (K.P_W_SAFETY, score.w_safety), (K.P_W_X, score.w_x_offset),
                 (K.P_W_Y, score.w_y_offset), (K.P_SAFETY_NORM, score.safety_norm_m), (K.P_LAT_NORM, score.lateral_norm_m),
                 (K.P_VERT_NORM, score.vertical_norm_m), (K.P_TURN, score.turn_factor), (K.P_D_SAFETY, feas.d_safety_m),
                 (K.P_RELAX_STEP, feas.relax_step_m), (K.P_MAX_RELAX, feas.max_relax_steps),
                 (K.P_RELAX_HORIZON, feas.relax_horizon), (K.P_HORIZON_MARGIN, feas.horizon_margin_m),
                 (K.P_W_CONT, score.w_continuity)):
        prm[i] = float(v)
    return prm


@dataclass
class Evaluation:
    """One planning decision, kept on the expert as ``last`` for tests, plots and debugging."""

    waypoints_ned_m: np.ndarray  # (C, 3)
    clearance_m: np.ndarray  # (C,) over the whole path
    score: np.ndarray  # (C,)
    index: int = -1
    margin_m: float = math.nan
    relax_steps: int = 0
    piece_clearance_m: np.ndarray | None = None  # (C, J) per path piece
    horizon_pieces: int = 0  # pieces the choice was judged over (J: the whole path)
    rescore: Callable[[np.ndarray], np.ndarray] | None = None  # score of these candidates for another clearance


class CandidateExpert:
    """Base of SPS and the grid: subclasses provide :meth:`waypoints`; everything else is shared."""

    name = "candidate"

    def __init__(self, feasibility: FeasibilityConfig, score: ScoreConfig, axis: str,
                 launch_accel_m_s2: float) -> None:
        if axis not in ("course", "velocity"):
            raise ValueError(f"axis must be 'course' or 'velocity', got {axis!r}")
        self.feas, self.score_cfg, self.axis_mode = feasibility, score, axis
        self.launch_accel_m_s2 = launch_accel_m_s2
        self.model: ObstacleModel | None = None
        self.v_set_m_s = 0.0
        self._last: Evaluation | None = None
        self._last_raw: tuple | None = None  # kernels.decide_state's result, until ``last`` is read
        self._state_path = False  # act through kernels.decide_state (set by reset)
        self._bufs: tuple | None = None
        self._wp_axes: tuple | None = None
        self.prev_dir = np.zeros(3)

    # subclasses ------------------------------------------------------------------
    def waypoint_offsets(self, axes: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
        """The candidate waypoints (C, 3) relative to the vehicle in the sampling frame ``axes``."""
        raise NotImplementedError

    def vertical_allowed(self) -> bool:
        return True

    def coinciding(self) -> np.ndarray | None:
        """For :meth:`waypoints`' candidates: the index of the first one that is always the same
        waypoint as each (``evaluate``'s ``first``), or None when none coincide."""
        return None

    # shared ----------------------------------------------------------------------
    def waypoints(self, p: np.ndarray, axes: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
        """The candidate waypoints (C, 3) from position ``p``; the offsets are kept while the
        sampling frame is the same object (on the course axis: the whole flight)."""
        return p + self._offsets(axes)

    def _offsets(self, axes: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
        """:meth:`waypoint_offsets` for ``axes``, cached while the frame is the same object (on the
        course axis: the whole flight)."""
        if axes is not self._wp_axes:
            self._wp_axes, self._wp_off = axes, self.waypoint_offsets(axes)
        return self._wp_off

    def reset(self, scene: Any, v_set_m_s: float) -> None:
        if not v_set_m_s > 0:
            raise ValueError(f"v_set_m_s must be > 0, got {v_set_m_s}")
        self.model = ObstacleModel(scene, self.feas)
        self.v_set_m_s = float(v_set_m_s)
        self.last = None
        self._prm = decision_params(self.feas, self.score_cfg, self.model.course is not None)
        self._first: np.ndarray | None = None  # subclasses: self.coinciding() once their waypoints are set
        self._wp_axes: tuple | None = None  # the frame the cached waypoint offsets are for
        self._bufs: tuple | None = None  # _act_state's output buffers, for this flight's candidates
        self.prev_dir = np.zeros(3)  # unit direction of the last decision (continuity_direction)
        self._state_path = self._compiled_act()
        if self._state_path:
            self._load_kernel()

    def continuity_direction(self, vel_ned_m_s: np.ndarray) -> np.ndarray:
        """d_prev of the continuity term (ScoreConfig): the last decision's direction, or with
        ``continuity_ref="velocity"`` the measured velocity's (:func:`velocity_direction`)."""
        if self.score_cfg.continuity_ref == "velocity":
            return velocity_direction(vel_ned_m_s)
        return self.prev_dir

    def sampling_axis(self, vel_ned_m_s: np.ndarray) -> np.ndarray:
        if self.axis_mode == "velocity":
            v = np.asarray(vel_ned_m_s, dtype=np.float64)
            if np.linalg.norm(v[:2]) > 1.0:
                return v / np.linalg.norm(v)
        return COURSE_AXIS

    def commanded_speed(self, obs: Observation) -> float:
        return min(self.v_set_m_s, 1.0 + self.launch_accel_m_s2 * obs.nav_t_s)

    def evaluate(self, obs: Observation, waypoints_ned_m: np.ndarray, first: np.ndarray | None = None) -> Evaluation:
        """Clearance and score of arbitrary waypoints from the observed state. With the compiled
        kernels (and no dead-end check) the choice among them is made too (``index >= 0``):
        :func:`kernels.decide`, the same rules as :meth:`select` in one call, which checks only
        the candidates c with ``first[c] == c`` and copies the others from ``first[c]`` (for
        waypoints known to coincide; default: every candidate is checked)."""
        if self.model is None:
            raise RuntimeError(f"{self.name}: reset(scene, v_set) must be called before act/evaluate")
        p = np.asarray(obs.state.pos_ned_m, dtype=np.float64)
        v0 = np.asarray(obs.state.vel_ned_m_s, dtype=np.float64)
        wp = np.asarray(waypoints_ned_m, dtype=np.float64).reshape(-1, 3)
        if first is not None:
            first = np.asarray(first, dtype=np.int64)
            if first.shape != (len(wp),) or np.any(first > np.arange(len(wp))) or np.any(first[first] != first):
                raise ValueError("first[c] must be the index (<= c) of a candidate c coincides with, itself its own first")
        return self._evaluate(obs, p, v0, self.sampling_axis(v0), wp, first)

    def _evaluate(self, obs: Observation, p: np.ndarray, v0: np.ndarray, axis: np.ndarray, wp: np.ndarray,
                  first: np.ndarray | None) -> Evaluation:
        speed = max(self.commanded_speed(obs), self.feas_speed_floor())
        prev = self.continuity_direction(v0)
        if self.model.compiled and self.feas.continuation_steps == 0:
            return self._decide(obs, p, v0, wp, speed, axis, np.arange(len(wp)) if first is None else first, prev)
        seg = wp - p
        length = np.sqrt(np.einsum("ck,ck->c", seg, seg))
        d = seg / np.maximum(length, 1e-9)[:, None]
        check = length
        if self.feas.lookahead_min_m > 0 or self.feas.lookahead_time_s > 0:
            check = np.maximum(length, max(self.feas.lookahead_min_m, self.feas.lookahead_time_s * speed))
        if math.isfinite(self.feas.lookahead_max_m):
            check = np.minimum(check, self.feas.lookahead_max_m)
        pieces = self.model.piece_clearance(p, v0, d, check, obs.t_s, speed)
        if self.feas.continuation_steps > 0:
            cont = self.model.continuation_clearance(p, v0, d, check, obs.t_s, speed, self.continuation_fan(axis),
                                                     pieces.min(axis=1) > self.feas.horizon_margin_m)
            pieces = np.concatenate([pieces, cont[:, None]], axis=1)
        clear = pieces.min(axis=1)
        goal = np.array([max(obs.goal_x_m, p[0] + float(length.max())), 0.0, -obs.hold_alt_m])
        def rescore(c: np.ndarray) -> np.ndarray:
            return score_candidates(p, d, length, c, axis, goal, obs.hold_alt_m, self.score_cfg, prev)

        return Evaluation(wp, clear, rescore(clear), piece_clearance_m=pieces, horizon_pieces=pieces.shape[1],
                          rescore=rescore)

    def _decide(self, obs: Observation, p: np.ndarray, v0: np.ndarray, wp: np.ndarray, speed: float,
                axis: np.ndarray, first: np.ndarray, prev: np.ndarray) -> Evaluation:
        m = self.model
        if obs.t_s < 0 and len(m.dr):
            raise ValueError(f"dynamic obstacles are predicted from t = 0 on, asked for t = {obs.t_s} s")
        while True:
            pieces, clear, score, i, margin, k, h, rows = kernels.decide(
                p, v0, wp, first, speed, obs.t_s, obs.goal_x_m, obs.hold_alt_m, axis, self._prm, prev,
                self.feas.path_samples, *m.kernel_args())
            if i >= 0:
                return Evaluation(wp, clear, score, i, margin, k, pieces, h)
            m.ensure_lattice(rows)  # the paths reach past the dynamic-obstacle lattice

    def select(self, ev: Evaluation) -> None:
        """Fill ``ev.index``/``margin_m``/``relax_steps``/``horizon_pieces`` (see FeasibilityConfig)."""
        if ev.index >= 0:  # chosen already (kernels.decide)
            return
        if not self.feas.relax_horizon or ev.piece_clearance_m is None or ev.rescore is None:
            ev.index, ev.margin_m, ev.relax_steps = relax_and_select(ev.clearance_m, ev.score, self.feas)
            return
        ev.index, ev.margin_m, ev.relax_steps, ev.horizon_pieces = relax_horizon_and_select(
            ev.piece_clearance_m, ev.score, ev.rescore, self.feas)

    def continuation_fan(self, axis_ned: np.ndarray) -> np.ndarray:
        """Unit directions (K, 3) of the dead-end check's continuation flights about ``axis_ned``."""
        k, a = self.feas.continuation_steps, self.feas.continuation_angle_rad
        yaw = np.linspace(-a, a, 2 * k + 1)
        pitch = yaw if self.vertical_allowed() and not self.model.forest else np.zeros(1)
        yy, pp = (g.ravel() for g in np.meshgrid(yaw, pitch))
        fwd, lat, vert = frame_axes(axis_ned)
        local = np.stack([np.cos(pp) * np.cos(yy), np.cos(pp) * np.sin(yy), np.sin(pp)], axis=1)
        return local @ np.stack([fwd, lat, vert])

    def feas_speed_floor(self) -> float:
        return 1.0

    @property
    def last(self) -> Evaluation | None:
        """The last decision (tests, plots, debugging). A compiled decision leaves its results in
        the expert's buffers; the Evaluation (with copies of them) is built when first read."""
        if self._last_raw is not None:
            p, i, margin, k, h = self._last_raw
            pieces, clear, score = self._bufs
            self._last = Evaluation(self._wp_off + np.array(p), clear.copy(), score.copy(), i, margin, k,
                                    pieces.copy(), h)
            self._last_raw = None
        return self._last

    @last.setter
    def last(self, ev: Evaluation | None) -> None:
        self._last, self._last_raw = ev, None

    @property
    def prev_dir(self) -> np.ndarray:
        """Unit direction of the last decision (continuity_direction). Compiled decisions update
        this array in place; setting it stores a copy of the value given."""
        return self._prev

    @prev_dir.setter
    def prev_dir(self, value) -> None:
        self._prev = np.array(value, dtype=np.float64).reshape(3)

    def _compiled_act(self) -> bool:
        """Whether :meth:`act` can decide in one compiled call (:func:`kernels.decide_state`): the
        compiled kernels, no dead-end check, the course axis and the previous decision as the
        continuity reference; otherwise it goes through :meth:`_evaluate` and :meth:`select`."""
        return (self.model.compiled and self.feas.continuation_steps == 0 and self.axis_mode == "course"
                and self.score_cfg.continuity_ref == "previous")

    def _load_kernel(self) -> None:
        """One :func:`kernels.decide_state` call on a trivial problem (one waypoint 5 m ahead, at
        t = 0) with this expert's own scene arrays and settings, so with the argument types of
        :meth:`_act_state`: numba loads the compiled code from its disk cache (or compiles it)
        now. That takes 0.2-0.4 s on this machine, once per process and signature, and would
        otherwise fall on the flight's first decision: a stalled control loop, and a planning
        time that counts the load."""
        m = self.model
        J = self.feas.path_samples
        kernels.decide_state(0.0, 0.0, -1.0, 0.0, 0.0, 0.0, np.array([[5.0, 0.0, 0.0]]), np.zeros(1, dtype=np.int64), 1.0,
                             0.0, 0.0, 1.0, COURSE_AXIS, self._prm, np.zeros(3), J, *m.kernel_args(),
                             np.empty((1, J)), np.empty(1), np.empty(1))

    def _act_state(self, obs: Observation, speed: float) -> tuple[float, float, float, float]:
        """One decision in one compiled call, at the commanded ``speed``: the unit direction to
        the chosen waypoint and its clearance. The same arithmetic as :meth:`_evaluate` then
        :meth:`select` (tested). The Python here is kept to a few attribute reads: between
        simulator steps it runs with cold caches, and each numpy call would add microseconds
        to the planning time."""
        m, st = self.model, obs.state
        off = self._offsets(COURSE_FRAME)
        if self._bufs is None:  # piece clearances, clearances, scores: kernels.decide_state's outputs
            C, J = len(off), self.feas.path_samples
            self._bufs = (np.empty((C, J)), np.empty(C), np.empty(C))
        if self._first is None:
            self._first = np.arange(len(off))
        if obs.t_s < 0 and len(m.dr):
            raise ValueError(f"dynamic obstacles are predicted from t = 0 on, asked for t = {obs.t_s} s")
        (px, py, pz), (vx, vy, vz) = st.pos_ned_m, st.vel_ned_m_s
        px, py, pz = float(px), float(py), float(pz)
        speed = max(speed, self.feas_speed_floor())
        pieces, clear, score = self._bufs
        while True:
            i, margin, k, h, rows, ux, uy, uz = kernels.decide_state(
                px, py, pz, float(vx), float(vy), float(vz), off, self._first, speed, float(obs.t_s),
                float(obs.goal_x_m), float(obs.hold_alt_m), COURSE_AXIS, self._prm, self._prev, self.feas.path_samples,
                *m.kernel_args(), pieces, clear, score)
            if i >= 0:
                break
            m.ensure_lattice(rows)  # the paths reach past the dynamic-obstacle lattice
        self._last_raw = ((px, py, pz), i, margin, k, h)
        return ux, uy, uz, (clear[i] if self.feas.trapped_speed_factor < 1.0 else math.inf)

    def _act_general(self, obs: Observation) -> tuple[float, float, float, float]:
        p = np.array(obs.state.pos_ned_m, dtype=np.float64)
        v0 = np.array(obs.state.vel_ned_m_s, dtype=np.float64)
        axis = self.sampling_axis(v0)
        axes = COURSE_FRAME if axis is COURSE_AXIS else frame_axes(axis)
        ev = self._evaluate(obs, p, v0, axis, self.waypoints(p, axes), self._first)
        self.select(ev)
        self.last = ev
        dx, dy, dz = (ev.waypoints_ned_m[ev.index] - p).tolist()
        n = max(math.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
        self.prev_dir = np.array([dx / n, dy / n, dz / n])
        return dx / n, dy / n, dz / n, ev.clearance_m[ev.index]

    def act(self, obs: Observation) -> Command:
        t0 = time.perf_counter()
        speed = self.commanded_speed(obs)
        ux, uy, uz, clear = self._act_state(obs, speed) if self._state_path else self._act_general(obs)
        if self.feas.trapped_speed_factor < 1.0 and clear <= self.feas.trapped_margin_m:
            speed *= self.feas.trapped_speed_factor
        if not self.vertical_allowed():  # xy-only: fly the horizontal direction, hold the course altitude
            h = speed / max(math.hypot(ux, uy), 1e-9)
            return Command((ux * h, uy * h, math.nan), hold_alt_m=obs.hold_alt_m, plan_time_s=time.perf_counter() - t0)
        return Command((speed * ux, speed * uy, speed * uz), plan_time_s=time.perf_counter() - t0)


class StraightLine:
    """Flies +x at v_set holding the course altitude: a test dummy and a lower bound."""

    name = "straight"

    def __init__(self, **_: Any) -> None:
        self.v_set_m_s = 0.0

    def reset(self, scene: Any, v_set_m_s: float) -> None:
        self.v_set_m_s = float(v_set_m_s)

    def act(self, obs: Observation) -> Command:
        return Command((self.v_set_m_s, 0.0, math.nan), hold_alt_m=obs.hold_alt_m)
