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

import numpy as np

from policy.interface import Command, Observation, Policy

__all__ = ["Takeover", "clearance_agreement", "heading_agreement", "heading_clearance", "shadow_arrays"]


class Takeover:
    """``student`` flies until nav time ``t_switch_s`` (inf: never), ``expert`` from then on.
    ``shadow=False``: the expert decides only from the switch on and nothing is logged (session
    16's development script did this; its view-limited takeover at Δ = 2 s avoided 7 of 17
    static collisions where the shadowed expert avoids 6, models/README.md)."""

    name = "takeover"

    def __init__(self, student: Policy, expert: Policy, t_switch_s: float = math.inf, shadow: bool = True) -> None:
        if not t_switch_s >= 0:
            raise ValueError(f"t_switch_s must be >= 0 (inf: never switch), got {t_switch_s}")
        self.student, self.expert = student, expert
        self.t_switch_s, self.shadow = float(t_switch_s), shadow
        self._log: list[tuple[float, ...]] = []
        self.switched_at_s = math.nan

    @property
    def needs_frames(self) -> bool:  # the student's (policy.sweep.run_flight renders them)
        return getattr(self.student, "needs_frames", False)

    @property
    def network_size_px(self) -> int | None:
        return getattr(self.student, "network_size_px", None)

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
            self._log.append((obs.nav_t_s, *_unit_xy(cmd), *_unit_xy(e), *heading_clearance(self.expert, obs, cmd)))
        return cmd

    def flight_summary(self) -> dict[str, Any]:
        """``switched_at_s`` (nav time of the expert's first flown decision; None if it never
        flew) and ``shadow``: at each decision before the switch, the student's and the
        expert's unit xy headings and the predicted clearance of each (:func:`heading_clearance`;
        None where not finite), as lists (``t_s``, ``student_xy``, ``expert_xy``,
        ``student_clearance_m``, ``expert_clearance_m``; JSON-ready)."""
        return {"switched_at_s": None if math.isnan(self.switched_at_s) else self.switched_at_s,
                "shadow": {"t_s": [round(r[0], 4) for r in self._log],
                           "student_xy": [[round(r[1], 5), round(r[2], 5)] for r in self._log],
                           "expert_xy": [[round(r[3], 5), round(r[4], 5)] for r in self._log],
                           "student_clearance_m": [_json_float(r[5]) for r in self._log],
                           "expert_clearance_m": [_json_float(r[6]) for r in self._log]}}


def heading_clearance(expert: Any, obs: Observation, cmd: Command) -> tuple[float, float]:
    """Right after ``expert.act(obs)``: (the xy heading of ``cmd``, the expert's choice) → the
    predicted path clearance (m) that the expert's own check gives each from this state (NaN,
    NaN for an expert without ``evaluate``). The heading is checked as a waypoint at the
    distance of the expert's chosen one, at the vehicle's altitude (a student flies xy, holding
    it). A view-limited expert checks against the obstacles it sees."""
    inner = getattr(expert, "inner", expert)
    ev = getattr(inner, "last", None)
    if not hasattr(inner, "evaluate") or ev is None or ev.index < 0:
        return math.nan, math.nan
    p = np.asarray(obs.state.pos_ned_m, dtype=np.float64)
    r = float(np.linalg.norm(ev.waypoints_ned_m[ev.index] - p))
    ux, uy = _unit_xy(cmd)
    mine = inner.evaluate(obs, (p + r * np.array([ux, uy, 0.0]))[None])
    return float(mine.clearance_m[0]), float(ev.clearance_m[ev.index])


def _json_float(x: float) -> float | None:
    return round(x, 4) if math.isfinite(x) else None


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


def clearance_agreement(student_clearance_m: Any, expert_clearance_m: Any) -> dict[str, float | int]:
    """The predicted path clearances of the student's headings and of the expert's choices at
    the same decisions (:func:`heading_clearance`; NaN/None entries are left out): ``n``,
    ``student_blocked`` and ``expert_blocked`` (clearance <= 0: the path model touches an
    obstacle), ``student_blocked_expert_clear`` (the student's heading touches one where the
    expert's choice does not), and the median clearance of each."""
    s, e = _floats(student_clearance_m), _floats(expert_clearance_m)
    if s.shape != e.shape:
        raise ValueError(f"the two clearance lists must have the same length, got {s.shape} and {e.shape}")
    ok = np.isfinite(s) & np.isfinite(e)
    s, e = s[ok], e[ok]
    return {"n": int(len(s)), "student_blocked": int(np.sum(s <= 0)), "expert_blocked": int(np.sum(e <= 0)),
            "student_blocked_expert_clear": int(np.sum((s <= 0) & (e > 0))),
            "student_median_m": float(np.median(s)) if len(s) else math.nan,
            "expert_median_m": float(np.median(e)) if len(e) else math.nan}


def shadow_arrays(result: dict[str, Any]) -> dict[str, np.ndarray]:
    """A flight result's shadow log (:meth:`Takeover.flight_summary`, as a sweep result holds it)
    as arrays: ``t_s`` (N,), ``student_xy`` and ``expert_xy`` (N, 2), ``student_clearance_m`` and
    ``expert_clearance_m`` (N,) with NaN where none was logged (None, or results written before
    the clearances were). A result without a log gives N = 0."""
    sh = result.get("shadow") or {}
    t = np.asarray(sh.get("t_s", []), dtype=float)
    out = {"t_s": t}
    for k in ("student_xy", "expert_xy"):
        out[k] = np.asarray(sh.get(k, []), dtype=float).reshape(len(t), 2)
    for k in ("student_clearance_m", "expert_clearance_m"):
        out[k] = _floats(sh[k]) if k in sh else np.full(len(t), np.nan)
    return out


def _floats(xs: Any) -> np.ndarray:
    """A list of numbers and Nones (JSON) as a float array, None → NaN."""
    return np.asarray([np.nan if x is None else x for x in np.ravel(np.asarray(xs, dtype=object))], dtype=float)
