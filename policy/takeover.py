"""A student that hands over to an expert at a set time, with the expert labelling in its shadow.

:class:`Takeover` flies ``student`` until the nav time ``t_switch_s``, then ``expert``. Before
the switch the expert also decides every period, in the shadow, and its command is logged next
to the student's (:meth:`Takeover.flight_summary`). Two questions about a student's failures
are answered with it (``tools/takeover``, models/README.md):

- *How late is too late?* Fly the student alone; for each collision at nav time T, fly the same
  course again with the switch at T − Δ. The flights are deterministic, so up to the switch the
  second flight is the first one. The share avoided says whether the student was trapped early
  or lost the flight in its last Δ seconds.
- *What did it do wrong there?* The shadow log gives, decision by decision, the heading the
  expert would have commanded from the state the student was in.

Decision (session 17): the expert decides in the shadow from the first decision on, not only
from the switch. Its state (continuity reference, a view-limited expert's memory) is then that
of an expert that has been watching the flight, which is what "taking over" means; its
commands before the switch are logged and never flown.
"""
from __future__ import annotations

import math
from typing import Any

from policy.interface import Command, Observation, Policy

__all__ = ["Takeover", "heading_agreement"]


class Takeover:
    name = "takeover"

    def __init__(self, student: Policy, expert: Policy, t_switch_s: float = math.inf, shadow: bool = True) -> None:
        if not t_switch_s >= 0:
            raise ValueError(f"t_switch_s must be >= 0 (inf: never switch), got {t_switch_s}")
        self.student, self.expert = student, expert
        self.t_switch_s, self.shadow = float(t_switch_s), shadow
        self._log: list[tuple[float, float, float, float, float]] = []
        self.switched_at_s = math.nan

    def reset(self, scene: Any, v_set_m_s: float) -> None:
        self.student.reset(scene, v_set_m_s)
        self.expert.reset(scene, v_set_m_s)
        self._log = []
        self.switched_at_s = math.nan

    def act(self, obs: Observation) -> Command:
        if obs.nav_t_s >= self.t_switch_s:
            if math.isnan(self.switched_at_s):
                self.switched_at_s = obs.nav_t_s
            return self.expert.act(obs)
        cmd = self.student.act(obs)
        if self.shadow:
            e = self.expert.act(obs)
            self._log.append((obs.nav_t_s, *_unit_xy(cmd), *_unit_xy(e)))
        return cmd

    def flight_summary(self) -> dict[str, Any]:
        """``switched_at_s`` (nav time of the expert's first flown decision; None if it never
        flew) and ``shadow``: the student's and the expert's unit xy headings at each decision
        before the switch, as lists (``t_s``, ``student_xy``, ``expert_xy``; JSON-ready)."""
        return {"switched_at_s": None if math.isnan(self.switched_at_s) else self.switched_at_s,
                "shadow": {"t_s": [round(r[0], 4) for r in self._log],
                           "student_xy": [[round(r[1], 5), round(r[2], 5)] for r in self._log],
                           "expert_xy": [[round(r[3], 5), round(r[4], 5)] for r in self._log]}}


def _unit_xy(cmd: Command) -> tuple[float, float]:
    vx, vy = cmd.vel_ned_m_s[0], cmd.vel_ned_m_s[1]
    n = math.hypot(vx, vy)
    return (vx / n, vy / n) if n > 1e-9 else (0.0, 0.0)


def heading_agreement(student_xy: Any, expert_xy: Any, dodge_y: float = 0.3) -> dict[str, float | int]:
    """How a student's unit xy headings (N, 2) compare with the expert's at the same decisions.

    ``n``; ``mean_angle_deg``: the mean angle between the two headings; ``dodges``: the decisions
    where the expert dodges (its lateral component |y| >= ``dodge_y``; 0.3 ≈ 17°), split into
    ``follows`` (the student's y has the same sign and at least half the size), ``too_little``
    (|y| below half the expert's, on either side) and ``other_side`` (the opposite sign, at
    least half the size); the three add up to ``dodges``."""
    import numpy as np

    s, e = np.asarray(student_xy, dtype=float).reshape(-1, 2), np.asarray(expert_xy, dtype=float).reshape(-1, 2)
    if s.shape != e.shape:
        raise ValueError(f"student_xy and expert_xy must have the same shape, got {s.shape} and {e.shape}")
    cos = np.clip(np.einsum("nk,nk->n", s, e), -1.0, 1.0)
    d = np.abs(e[:, 1]) >= dodge_y
    sy, ey = s[d, 1], e[d, 1]
    big = np.abs(sy) >= 0.5 * np.abs(ey)
    return {"n": int(len(s)), "mean_angle_deg": float(np.degrees(np.arccos(cos)).mean()) if len(s) else math.nan,
            "dodges": int(d.sum()), "follows": int(np.sum(big & (np.sign(sy) == np.sign(ey)))),
            "too_little": int(np.sum(~big)), "other_side": int(np.sum(big & (np.sign(sy) != np.sign(ey))))}
