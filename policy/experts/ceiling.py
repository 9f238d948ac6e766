"""An offline ceiling for the experts: can a point mass fly the course at this speed at all?

Not a policy. Knowing the whole static scene in advance, a beam search looks for a flight from
the start (x = 0, the course altitude, at rest) to the goal line that keeps the vehicle's
sphere clear of every obstacle, the ground, the ceiling and the side walls (the scene's own
clearance query, ``sitl.world.queries``, on the obstacles near each step), with:
- the forward speed ramping up at ``forward_accel_m_s2`` to ``speed_m_s`` and then constant
  (the experts fly at v_set);
- lateral and vertical accelerations from a small set, held for ``dt_s``, at most
  ``lateral_accel_m_s2`` sideways and half of it vertically (none in the forest, whose trunks
  are taller than the box), the vertical speed inside the controller's 3 m/s up / 2 m/s down;
- clearance checked at four instants of every step (no tunnelling: at 17 m/s a step is 1.7 m
  and the smallest sphere 0.1 m across, so the check points are at most 0.43 m apart: a
  sphere smaller than that can slip between them; the answer is then optimistic, as a
  ceiling should be).
The beam keeps, for every 0.4 m cell of the cross-section (y, altitude), its state with the
most clearance so far (then the calmest), and fills up to ``beam`` states with one per cell of
0.2 m in y and z and 1 m/s in vy and vz: a gap off the centre line stays in the beam until it
is reached. A flight found is a proof that the course is passable for a
point mass with these limits; none found with a wide beam says it is very likely not.
A point mass turns at once, where the SITL's vehicle needs about 0.2 s to tilt
(policy/experts/README.md, the response model): the ceiling is an upper bound.
Moving spheres are ignored (static and forest scenes only).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sitl.world.queries import clearance_to_obstacles
from sitl.world.scene import ObstacleSnapshot

__all__ = ["CeilingConfig", "passable"]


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


def _near(scene, x_lo_m: float, x_hi_m: float, pad_m: float) -> ObstacleSnapshot:
    """The static spheres and trunks whose x extent comes within ``pad_m`` of [x_lo, x_hi]."""
    st, cy = scene.static, scene.cylinders
    s = (st.centers_ned_m[:, 0] + st.radii_m > x_lo_m - pad_m) & (st.centers_ned_m[:, 0] - st.radii_m < x_hi_m + pad_m)
    c = (cy.centers_xy_m[:, 0] + cy.radii_m > x_lo_m - pad_m) & (cy.centers_xy_m[:, 0] - cy.radii_m < x_hi_m + pad_m)
    return ObstacleSnapshot(st.centers_ned_m[s], st.radii_m[s], cy.centers_xy_m[c], cy.radii_m[c], cy.heights_m[c])


def passable(scene, cfg: CeilingConfig = CeilingConfig()) -> tuple[bool, float]:
    """(found, x reached): whether the beam found a clear flight to the goal line, and how far
    its farthest states got (the goal's x when found)."""
    a = cfg.lateral_accel_m_s2
    lat = np.array([-1.0, -0.5, 0.0, 0.5, 1.0]) * a
    vert = np.array([0.0]) if scene.kind == "forest" else np.array([-0.5, 0.0, 0.5]) * a
    controls = np.array([(ay, az) for ay in lat for az in vert])
    states = np.array([[0.0, -cfg.start_alt_m, 0.0, 0.0, np.inf]])  # y, z (NED), vy, vz, min clearance
    x, t, dt = 0.0, 0.0, cfg.dt_s
    goal = scene.course.goal_x_m
    while x < goal:
        vx0, vx1 = min(cfg.speed_m_s, cfg.forward_accel_m_s2 * t), min(cfg.speed_m_s, cfg.forward_accel_m_s2 * (t + dt))
        ax = (vx1 - vx0) / dt
        n, k = len(states), len(controls)
        y0, z0, vy0, vz0, clr = (np.repeat(states[:, i], k) for i in range(5))
        ay, az = np.tile(controls[:, 0], n), np.tile(controls[:, 1], n)
        vz1 = vz0 + az * dt
        ok = (vz1 >= -cfg.vz_up_max_m_s) & (vz1 <= cfg.vz_down_max_m_s)
        step_x = vx0 * dt + 0.5 * ax * dt * dt
        # this step's obstacles, and those up to the ranking's 0.5 m cap beyond it
        near = _near(scene, x, x + step_x, cfg.vehicle_radius_m + 0.5)
        for frac in (0.25, 0.5, 0.75, 1.0):
            s = frac * dt
            pos = np.column_stack([np.full(n * k, x + vx0 * s + 0.5 * ax * s * s), y0 + vy0 * s + 0.5 * ay * s * s,
                                   z0 + vz0 * s + 0.5 * az * s * s])
            c = clearance_to_obstacles(near, scene.course, pos, cfg.vehicle_radius_m)
            ok &= c > 0.0
            clr = np.minimum(clr, c)
        new = np.column_stack([y0 + vy0 * dt + 0.5 * ay * dt * dt, z0 + vz0 * dt + 0.5 * az * dt * dt,
                               vy0 + ay * dt, vz1, clr])[ok]
        if len(new) == 0:
            return False, x
        # most clearance first (capped: beyond 0.5 m all states are alike), then the calmest;
        # every 0.4 m cell of (y, z) keeps its best state, so the beam covers the whole cross
        # section (a gap off the centre line survives until it is needed), then the rest of the
        # beam takes one state per 0.2 m / 1 m/s cell of (y, z, vy, vz)
        order = np.lexsort((np.abs(new[:, 2]) + np.abs(new[:, 3]), -np.minimum(new[:, 4], 0.5)))
        new = new[order]
        _, coarse = np.unique(np.round(new[:, :2] / 0.4), axis=0, return_index=True)
        fine_cell = np.column_stack([np.round(new[:, :2] / 0.2), np.round(new[:, 2:4])])
        _, fine = np.unique(fine_cell, axis=0, return_index=True)
        rest = np.setdiff1d(np.sort(fine), coarse, assume_unique=True)[:max(cfg.beam - len(coarse), 0)]
        states = new[np.sort(np.concatenate([coarse, rest]))]
        x += step_x
        t += dt
    return True, x
