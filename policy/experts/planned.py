"""The ``plan`` expert: plan the whole course once, then fly the plan with a tracker.

Not in the paper. SPS re-makes a one-second choice among 32 straight paths 30 times a second
and flies into pockets at 17 m/s (policy/experts/README.md, "The ceiling"). This expert, at
its first decision, runs the ceiling's beam search (:func:`policy.experts.ceiling.plan`) from
the vehicle's state through the whole scene, moving spheres included where they will be
when the plan passes them, keeping ``clearance_m`` (then half of it, then none, when no
such flight exists). It then tracks that plan at every decision:

    a_d   = a_plan(t + lead) + k_p (p_plan(t) − p) + k_v (v_plan(t) − v)
    v_cmd = v + response_s · a_d    (x: at most v_set + speed_margin_m_s; z: inside 3 m/s up, 2 m/s down)

where t is the time since the plan was made (``index="time"``: a vehicle that fell behind
catches up with the plan's schedule, for which the moving spheres were planned, at up to
``speed_margin_m_s`` above v_set) or the plan's time where it passes the vehicle's x
(``index="x"``). ``v_cmd`` inverts the controller's velocity loop:
its acceleration is MPC_XY_VEL_P_ACC · (v_cmd − v) − MPC_XY_VEL_D_ACC · a, so a commanded
acceleration a_d takes v_cmd = v + a_d · (1 + 0.2) / 2.6 = v + 0.46 s · a_d (sitl/params.py);
``lead_s`` = 0.14 s ≈ 1 / MC_ROLL_P is the attitude loop's lag. Commanding v_set straight away
instead of the plan's forward ramp left the vehicle too little tilt for the plan's first
dodge (development runs, README.md). Past the plan's end the plan's acceleration is taken as
zero. When the plan did not reach the goal, the expert plans again from where it is once it is
within one plan step of the plan's end (at most once per plan step).

The search runs inside the first decision (about 0.6 s of wall time at 17 m/s in a sphere
scene): fine in the in-process runner, which waits for every decision, not for a real-time
stack, which this privileged expert never flies.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from policy.experts.ceiling import CeilingConfig, Plan, PlanStart, plan
from policy.experts.common import FeasibilityConfig, ObstacleModel
from policy.interface import Command, Observation

__all__ = ["PlannedConfig", "PlannedExpert"]


@dataclass(frozen=True)
class PlannedConfig:
    accel_m_s2: float = 8.0  # the plan's lateral acceleration limit (vertical: half); README.md: 8 vs 10 vs 6
    forward_accel_m_s2: float = 10.0  # the plan's forward ramp to v_set
    clearance_m: float = 0.3  # the plan keeps this (halved, then 0, when no flight does)
    beam: int = 2000
    # the plan's time step (its accelerations are held this long); None: 1.7 m of flight at v_set,
    # within 0.1 .. 0.3 s (0.1 s at 17 m/s, 0.3 s at 5 m/s: the same successes in 2.4x less time)
    step_s: float | None = None
    vertical: bool = True  # False: plan and fly at the course altitude (vz held, as the xy student)
    dynamic: bool = True  # plan against the moving spheres where they will be (False: static only)
    index: str = "time"  # the plan's time the tracker aims at: where the vehicle's x is ("x") or the clock ("time")
    speed_margin_m_s: float = 3.0  # the x command may exceed v_set by this much (to catch up with the plan)
    replan_s: float = math.inf  # plan again from the current state this often (inf: once, see module doc)
    pos_gain_1_s2: float = 16.0  # k_p
    vel_gain_1_s: float = 8.0  # k_v
    lead_s: float = 0.14  # ≈ 1 / MC_ROLL_P
    response_s: float = 0.46  # (1 + MPC_XY_VEL_D_ACC) / MPC_XY_VEL_P_ACC
    vz_up_max_m_s: float = 3.0  # MPC_Z_VEL_MAX_UP
    vz_down_max_m_s: float = 2.0  # MPC_Z_VEL_MAX_DN

    def __post_init__(self) -> None:
        if min(self.accel_m_s2, self.forward_accel_m_s2, self.response_s) <= 0 or self.beam < 1:
            raise ValueError("accelerations and response_s must be > 0 and beam >= 1")
        if self.index not in ("x", "time"):
            raise ValueError(f"index must be 'x' or 'time', got {self.index!r}")
        if self.step_s is not None and not 0 < self.step_s <= 1.0:
            raise ValueError(f"step_s must be in (0, 1] s or None, got {self.step_s}")
        if not self.replan_s > 0:
            raise ValueError(f"replan_s must be > 0, got {self.replan_s}")
        if min(self.clearance_m, self.pos_gain_1_s2, self.vel_gain_1_s, self.lead_s) < 0:
            raise ValueError("clearance_m, the gains and lead_s must be >= 0")


class PlannedExpert:
    name = "plan"

    def __init__(self, cfg: PlannedConfig = PlannedConfig()) -> None:
        self.cfg = cfg
        self.scene: Any = None
        self.model: ObstacleModel | None = None
        self.plan: Plan | None = None
        self.plans_made = 0
        self.v_set_m_s = 0.0

    def reset(self, scene: Any, v_set_m_s: float) -> None:
        if not v_set_m_s > 0:
            raise ValueError(f"v_set_m_s must be > 0, got {v_set_m_s}")
        self.scene, self.v_set_m_s = scene, float(v_set_m_s)
        self.model = ObstacleModel(scene, FeasibilityConfig())
        self.plan, self.plans_made, self._plan_t0_s = None, 0, -math.inf

    @property
    def step_s(self) -> float:
        """The plan's time step at this flight's v_set (PlannedConfig.step_s)."""
        if self.cfg.step_s is not None:
            return self.cfg.step_s
        return min(max(1.7 / self.v_set_m_s, 0.1), 0.3)

    def _make_plan(self, obs: Observation) -> Plan:
        c = self.cfg
        ccfg = CeilingConfig(speed_m_s=self.v_set_m_s, lateral_accel_m_s2=c.accel_m_s2,
                             forward_accel_m_s2=c.forward_accel_m_s2, vz_up_max_m_s=c.vz_up_max_m_s,
                             vz_down_max_m_s=c.vz_down_max_m_s, beam=c.beam, dt_s=self.step_s)
        start = PlanStart(tuple(float(v) for v in obs.state.pos_ned_m), tuple(float(v) for v in obs.state.vel_ned_m_s))
        t0 = obs.t_s if c.dynamic and len(self.model.dr) else None
        best = None
        for clearance in dict.fromkeys((c.clearance_m, c.clearance_m / 2, 0.0)):
            p = plan(self.scene, ccfg, min_clearance_m=clearance, vertical=c.vertical, start=start, t0_s=t0,
                     model=self.model)
            if best is None or p.x_reached_m > best.x_reached_m:
                best = p
            if p.found:
                break
        self.plans_made += 1
        return best

    def act(self, obs: Observation) -> Command:
        if self.model is None:
            raise RuntimeError("plan: reset(scene, v_set) must be called before act")
        t0 = time.perf_counter()
        p = np.asarray(obs.state.pos_ned_m, dtype=np.float64)
        v = np.asarray(obs.state.vel_ned_m_s, dtype=np.float64)
        pl, step = self.plan, self.step_s
        since = obs.t_s - self._plan_t0_s
        short = pl is not None and not pl.found and p[0] >= pl.x_reached_m - self.v_set_m_s * step
        if pl is None or (short and since >= step - 1e-9) or since >= self.cfg.replan_s - 1e-9:
            pl = self.plan = self._make_plan(obs)
            self._plan_t0_s, since = obs.t_s, 0.0
        c = self.cfg
        P, V, T = pl.pos_ned_m, pl.vel_ned_m_s, pl.t_s
        t_here = float(np.interp(p[0], P[:, 0], T)) if c.index == "x" else min(since, float(T[-1]))
        k = int(math.floor((t_here + c.lead_s) / step + 1e-9))
        acc = (V[k + 1] - V[k]) / step if 0 <= k < len(T) - 1 else np.zeros(3)  # none past the plan's end
        p_ref = np.array([np.interp(t_here, T, P[:, i]) for i in range(3)])
        v_ref = np.array([np.interp(t_here, T, V[:, i]) for i in range(3)])
        a_d = acc + c.pos_gain_1_s2 * (p_ref - p) + c.vel_gain_1_s * (v_ref - v)
        cmd = v + c.response_s * a_d
        vx = min(float(cmd[0]), self.v_set_m_s + c.speed_margin_m_s)
        dt = time.perf_counter() - t0
        if not c.vertical:
            return Command((vx, float(cmd[1]), math.nan), hold_alt_m=obs.hold_alt_m, plan_time_s=dt)
        vz = min(max(float(cmd[2]), -c.vz_up_max_m_s), c.vz_down_max_m_s)
        return Command((vx, float(cmd[1]), vz), plan_time_s=dt)
