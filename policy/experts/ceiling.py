"""A beam search over a point mass through the whole course: the offline ceiling, and the plan
the ``plan`` expert (:mod:`policy.experts.planned`) follows.

Knowing the whole scene in advance, it looks for a flight from a start state (by default x = 0,
the course altitude, at rest) to the goal line that keeps the vehicle's sphere clear of every
obstacle, the ground, the ceiling and the side walls, with:
- the forward speed ramping up at ``forward_accel_m_s2`` to ``speed_m_s`` and then constant
  (the experts fly at v_set);
- lateral and vertical accelerations from a small set, held for ``dt_s``, at most
  ``lateral_accel_m_s2`` sideways and half of it vertically (none in the forest, whose trunks
  are taller than the box, or with ``vertical=False``), the vertical speed inside the
  controller's 3 m/s up / 2 m/s down;
- every step checked as 4 straight pieces between 5 instants, with the experts' own compiled
  check (:meth:`policy.experts.common.ObstacleModel.sampled_clearance`: piece-to-obstacle
  distances, so nothing slips between samples; the parabola between two instants deviates from
  its chord by at most a·(dt/4)²/8 = 0.8 mm at 10 m/s²); moving spheres where they are at each
  instant when a start time ``t0_s`` is given (``None``: static obstacles only).
The beam keeps, for every 0.4 m cell of the cross-section (y, altitude), its state with the
most clearance so far (up to 0.5 m above the required one), then the calmest, and fills up to
``beam`` states with one per cell of 0.2 m in y and z and 1 m/s in vy and vz: a gap off the
centre line stays in the beam until it is reached. A flight found is a proof that the course is passable for a point mass with these
limits; none found with a wide beam says it is very likely not. A point mass turns at once,
where the SITL's vehicle needs about 0.2 s to tilt (policy/experts/README.md, the response
model): as a ceiling, the answer is an upper bound.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policy.experts.common import FeasibilityConfig, ObstacleModel

__all__ = ["CeilingConfig", "Plan", "PlanStart", "passable", "plan"]

_FRACTIONS = np.array([0.0, 0.25, 0.5, 0.75, 1.0])  # the check instants of a step, in dt


@dataclass(frozen=True)
class CeilingConfig:
    speed_m_s: float = 17.0
    lateral_accel_m_s2: float = 10.0
    forward_accel_m_s2: float = 10.0
    vz_up_max_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    vz_down_max_m_s: float = 2.0  # MPC_Z_VEL_MAX_DN
    start_alt_m: float = 3.0
    vehicle_radius_m: float = 0.15
    dt_s: float = 0.1
    beam: int = 2000  # 400 missed a passable static test scene that 2000 and 8000 found

    def __post_init__(self) -> None:
        if min(self.speed_m_s, self.lateral_accel_m_s2, self.forward_accel_m_s2, self.dt_s) <= 0 or self.beam < 1:
            raise ValueError("speed, accelerations and dt must be > 0 and beam >= 1")


@dataclass(frozen=True)
class PlanStart:
    """Where a search starts (NED, m and m/s); the default is the course start at rest."""
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Plan:
    """The clear flight a search found (or, when none, the one that got farthest): one row per
    step of ``dt_s`` from the start (times relative to it)."""
    found: bool
    t_s: np.ndarray  # (K,)
    pos_ned_m: np.ndarray  # (K, 3)
    vel_ned_m_s: np.ndarray  # (K, 3)

    @property
    def x_reached_m(self) -> float:
        return float(self.pos_ned_m[-1, 0])


def passable(scene, cfg: CeilingConfig = CeilingConfig()) -> tuple[bool, float]:
    """(found, x reached): whether the beam found a clear flight past the static obstacles to
    the goal line, and how far its farthest states got."""
    p = plan(scene, cfg)
    return p.found, p.x_reached_m


def _cell_keys(cells: np.ndarray) -> np.ndarray:
    """One int64 per row of small integer cells (each |value| < 2**14): np.unique on 1-D keys
    is several times faster than on rows."""
    if len(cells) and np.abs(cells).max() >= 1 << 14:
        raise ValueError(f"beam cell index {np.abs(cells).max():g} out of range (states far outside the course?)")
    key = np.zeros(len(cells), dtype=np.int64)
    for j in range(cells.shape[1]):
        key = (key << 15) | (cells[:, j].astype(np.int64) + (1 << 14))
    return key


def plan(scene, cfg: CeilingConfig = CeilingConfig(), *, min_clearance_m: float = 0.0, vertical: bool = True,
         start: PlanStart | None = None, t0_s: float | None = None, model: ObstacleModel | None = None) -> Plan:
    """The beam search of the module docstring. A step must keep more than ``min_clearance_m``
    on all its pieces; ``vertical=False`` keeps the start altitude; ``t0_s`` is the simulated
    time of the start (moving spheres are then checked where they will be; ``None``: ignored);
    ``model`` an :class:`ObstacleModel` of ``scene`` to reuse. Of the states that reach the goal
    line the one with the most clearance (then the least effort ∫ |a_y| + |a_z| dt, then the
    calmest) is traced back; when none does, the best of the farthest step."""
    if model is None:
        model = ObstacleModel(scene, FeasibilityConfig(vehicle_radius_m=cfg.vehicle_radius_m))
    a = cfg.lateral_accel_m_s2
    lat = np.array([-1.0, -0.5, 0.0, 0.5, 1.0]) * a
    vert = np.array([0.0]) if scene.kind == "forest" or not vertical else np.array([-0.5, 0.0, 0.5]) * a
    controls = np.array([(ay, az) for ay in lat for az in vert])
    if start is None:
        start = PlanStart((0.0, 0.0, -cfg.start_alt_m))
    x, y_start, z_start = (float(v) for v in start.pos_ned_m)
    vx, vy_start, vz_start = (float(v) for v in start.vel_ned_m_s)
    if len(vert) == 1:  # no vertical moves: the start altitude is kept
        vz_start = 0.0
    # y, z (NED), vy, vz, least clearance, effort (∫ |a_y| + |a_z| dt)
    states = np.array([[y_start, z_start, vy_start, vz_start, np.inf, 0.0]])
    cap = 0.5 + min_clearance_m  # clearance above this counts alike (and the check is exact up to it)
    dt = cfg.dt_s
    goal = scene.course.goal_x_m
    dynamic = t0_s is not None
    t = 0.0
    steps = [(x, vx, states, np.zeros(1, dtype=np.int64))]  # (x, vx, states, parent index)
    s = _FRACTIONS * dt
    while x < goal:
        a_dt = cfg.forward_accel_m_s2 * dt  # toward v_set, from below or from above
        vx1 = vx + min(max(cfg.speed_m_s - vx, -a_dt), a_dt)
        ax = (vx1 - vx) / dt
        n, k = len(states), len(controls)
        y0, z0, vy0, vz0, clr, effort = (np.repeat(states[:, i], k) for i in range(6))
        ay, az = np.tile(controls[:, 0], n), np.tile(controls[:, 1], n)
        vz1 = vz0 + az * dt
        ok = (vz1 >= -cfg.vz_up_max_m_s) & (vz1 <= cfg.vz_down_max_m_s)
        pos = np.empty((n * k, len(s), 3))
        pos[:, :, 0] = x + vx * s + 0.5 * ax * s * s
        pos[:, :, 1] = y0[:, None] + vy0[:, None] * s + 0.5 * ay[:, None] * s * s
        pos[:, :, 2] = z0[:, None] + vz0[:, None] * s + 0.5 * az[:, None] * s * s
        times = (t0_s if dynamic else 0.0) + t + s
        # exact up to the ranking's cap, which is all it needs
        c = model.sampled_clearance(pos, times[None, :], dynamic=dynamic, pad_m=cap + cfg.vehicle_radius_m).min(axis=1)
        ok &= c > min_clearance_m
        clr = np.minimum(clr, c)
        new = np.column_stack([pos[:, -1, 1], pos[:, -1, 2], vy0 + ay * dt, vz1, clr,
                               effort + (np.abs(ay) + np.abs(az)) * dt])
        parent = np.arange(n * k)[ok] // k
        new = new[ok]
        if len(new) == 0:
            break
        # most clearance first (capped: beyond 0.5 m more than required all states are alike),
        # then the calmest; every 0.4 m cell of (y, z) keeps its best state, so the beam covers
        # the whole cross section (a gap off the centre line survives until it is needed), then
        # the rest of the beam takes one state per 0.2 m / 1 m/s cell of (y, z, vy, vz)
        order = np.lexsort((np.abs(new[:, 2]) + np.abs(new[:, 3]), -np.minimum(new[:, 4], cap)))
        new, parent = new[order], parent[order]
        _, coarse = np.unique(_cell_keys(np.round(new[:, :2] / 0.4)), return_index=True)
        fine_cell = np.column_stack([np.round(new[:, :2] / 0.2), np.round(new[:, 2:4])])
        _, fine = np.unique(_cell_keys(fine_cell), return_index=True)
        rest = np.setdiff1d(np.sort(fine), coarse, assume_unique=True)[:max(cfg.beam - len(coarse), 0)]
        keep = np.sort(np.concatenate([coarse, rest]))
        states = new[keep]
        x += vx * dt + 0.5 * ax * dt * dt
        vx = vx1
        t += dt
        steps.append((x, vx, states, parent[keep]))
    last = steps[-1][2]
    # the flight traced back: the most clearance, then the least effort (an empty course gives
    # the straight line, not any clear one), then the calmest
    i = int(np.lexsort((np.abs(last[:, 2]) + np.abs(last[:, 3]), last[:, 5], -np.minimum(last[:, 4], cap)))[0])
    rows = []
    for xs, vxs, st, par in reversed(steps):
        rows.append((xs, vxs, st[i]))
        i = int(par[i])
    rows.reverse()
    pos = np.array([[xs, r[0], r[1]] for xs, _, r in rows])
    vel = np.array([[vxs, r[2], r[3]] for _, vxs, r in rows])
    return Plan(x >= goal, np.arange(len(rows)) * dt, pos, vel)
