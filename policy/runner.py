"""In-process closed-loop flights: the SITL's own vehicle, controller and commander, no sockets.

One flight (:func:`fly`):
1. take off with the commander (NAV_TAKEOFF to the course altitude, arm) and settle in HOLD;
2. switch to OFFBOARD and call the policy at the control rate (default 30 Hz); each command
   becomes a setpoint through ``sitl.offboard`` exactly as a SET_POSITION_TARGET_LOCAL_NED would;
3. end on success (x >= goal without a collision), collision (any obstacle, checked every physics
   step), out of bounds (the CG leaves the course box), timeout or a policy error.

The flight record has one row per control period (columns in :data:`RECORD_COLUMNS`) and is
saved as Parquet (``pandas.read_parquet``). Everything is deterministic: the same scene, speed,
policy and seed give the same record bit for bit, except ``plan_time_s``, the wall time the
policy took for that decision (kept in the record because benchmarks read it).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pymavlink.dialects.v20 import common as mavlink

from policy.interface import Command, Observation, Outcome, Policy
from sitl.commander import NavState
from sitl.offboard import MASK_VELOCITY_ONLY, MASK_VELOCITY_XY_POSITION_Z, position_target_to_setpoint
from sitl.sim import SimConfig, Simulation

__all__ = ["FlightConfig", "FlightResult", "fly", "RECORD_COLUMNS"]

RECORD_COLUMNS = (
    "t_s", "nav_t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "qw", "qx", "qy", "qz",
    "ax_m_s2", "ay_m_s2", "az_m_s2", "cmd_vx_m_s", "cmd_vy_m_s", "cmd_vz_m_s", "clearance_m", "plan_time_s",
)


@dataclass(frozen=True)
class FlightConfig:
    speed_m_s: float = 5.0
    control_rate_hz: float = 30.0
    start_alt_m: float = 3.0  # evfly takes off to 3.0 m, vitfly 3.5 m (experiment.md)
    goal_x_m: float = 60.0
    timeout_s: float = 30.0  # DodgeDrone, counted from the policy taking control
    takeoff_timeout_s: float = 15.0
    sim: SimConfig = field(default_factory=SimConfig)

    def __post_init__(self) -> None:
        if not 0.5 <= self.speed_m_s <= 20.0:
            raise ValueError(f"speed_m_s must be in [0.5, 20], got {self.speed_m_s}")
        steps = self.sim.vehicle.physics_rate_hz / self.control_rate_hz
        if abs(steps - round(steps)) > 1e-9 or steps < 1:
            raise ValueError(f"control rate {self.control_rate_hz} Hz must divide the physics rate {self.sim.vehicle.physics_rate_hz} Hz")


@dataclass
class FlightResult:
    outcome: Outcome
    nav_time_s: float
    final_x_m: float
    min_clearance_m: float
    mean_acc_m_s2: float
    max_acc_m_s2: float
    mean_plan_time_s: float
    record: pd.DataFrame
    message: str = ""
    max_acc_xy_m_s2: float = 0.0  # the largest horizontal part of the acceleration (norm of ax, ay)
    max_acc_z_m_s2: float = 0.0  # the largest vertical part (|az|): where a flight's max_acc_m_s2 comes from

    def summary(self) -> dict[str, Any]:
        return {k: (v.value if isinstance(v, Outcome) else v) for k, v in self.__dict__.items() if k != "record"}

    def save_record(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        self.record.to_parquet(tmp, index=False)
        tmp.replace(path)


def _takeoff(sim: Simulation, cfg: FlightConfig) -> bool:
    c = sim.commander
    if c.takeoff(cfg.start_alt_m, sim.state) != mavlink.MAV_RESULT_ACCEPTED or c.arm(True) != mavlink.MAV_RESULT_ACCEPTED:
        return False
    deadline = sim.t_us + int(cfg.takeoff_timeout_s * 1e6)
    settled = 0
    while sim.t_us < deadline:
        sim.run_for(0.1)
        v = sim.state.vel_ned_m_s
        if c.nav_state == NavState.AUTO_LOITER and math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2) < 0.1:
            settled += 1
            if settled >= 5:
                return True
        else:
            settled = 0
    return False


def _apply(sim: Simulation, cmd: Command) -> None:
    vx, vy, vz = cmd.vel_ned_m_s
    if math.isnan(vz):
        mask, pos = MASK_VELOCITY_XY_POSITION_Z, (0.0, 0.0, -cmd.hold_alt_m)
        vel = (vx, vy, 0.0)
    else:
        mask, pos, vel = MASK_VELOCITY_ONLY, (0.0, 0.0, 0.0), (vx, vy, vz)
    if not math.isnan(cmd.yaw_rad):
        mask &= ~1024
    sp = position_target_to_setpoint(mavlink.MAV_FRAME_LOCAL_NED, mask, pos, vel, cmd.yaw_rad, 0.0, sim.state)
    sim.commander.offboard_setpoint(sp)


def fly(policy: Policy, scene: Any, cfg: FlightConfig, frame_source: Any = None) -> FlightResult:
    """Fly one course. ``frame_source(sim) -> frame`` renders perception for students."""
    sim = Simulation(cfg.sim, world=scene)
    rows: list[tuple] = []
    empty = pd.DataFrame(columns=list(RECORD_COLUMNS))
    if not _takeoff(sim, cfg):
        return FlightResult(Outcome.TAKEOFF_FAILED, 0.0, 0.0, math.inf, 0, 0, 0, empty, "take-off did not settle")
    policy.reset(scene, cfg.speed_m_s)
    hold_alt = cfg.start_alt_m
    _apply(sim, Command((0.0, 0.0, math.nan), hold_alt_m=hold_alt))
    if sim.commander.set_mode(NavState.OFFBOARD, sim.state) != mavlink.MAV_RESULT_ACCEPTED:
        return FlightResult(Outcome.TAKEOFF_FAILED, 0.0, 0.0, math.inf, 0, 0, 0, empty, "OFFBOARD refused")
    steps = round(cfg.sim.vehicle.physics_rate_hz / cfg.control_rate_hz)
    t_nav0 = sim.t_us
    course = getattr(scene, "course", None)
    sim.min_clearance_m = math.inf
    outcome, message = Outcome.TIMEOUT, ""
    while True:
        nav_t = (sim.t_us - t_nav0) / 1e6
        vs = sim.vehicle_state()
        obs = Observation(sim.t_us / 1e6, nav_t, vs, cfg.speed_m_s, cfg.goal_x_m, hold_alt,
                          frame_source(sim) if frame_source is not None else None)
        t0 = time.perf_counter()
        try:
            cmd = policy.act(obs)
            _apply(sim, cmd)
        except Exception as e:  # a policy bug ends this flight, not the sweep
            outcome, message = Outcome.POLICY_ERROR, f"{type(e).__name__}: {e}"
            break
        plan_s = cmd.plan_time_s or (time.perf_counter() - t0)
        st = sim.state
        rows.append((sim.t_us / 1e6, nav_t, *st.pos_ned_m, *st.vel_ned_m_s, *st.q_frd_to_ned, *st.acc_ned_m_s2,
                     *cmd.vel_ned_m_s, sim.clearance_m, plan_s))
        for _ in range(steps):
            sim.step()
            if sim.commander.collided:
                break
        p = sim.state.pos_ned_m
        if sim.commander.collided:
            outcome = Outcome.COLLISION
            break
        if course is not None and not course.contains(p):
            outcome = Outcome.OUT_OF_BOUNDS
            break
        if p[0] >= cfg.goal_x_m:
            outcome = Outcome.SUCCESS
            break
        if (sim.t_us - t_nav0) / 1e6 >= cfg.timeout_s:
            outcome = Outcome.TIMEOUT
            break
    rec = pd.DataFrame(rows, columns=list(RECORD_COLUMNS))
    a_ned = rec[["ax_m_s2", "ay_m_s2", "az_m_s2"]].to_numpy() if len(rec) else np.zeros((1, 3))
    acc = np.linalg.norm(a_ned, axis=1)
    end_t = (sim.collision_t_us if sim.collision_t_us is not None else sim.t_us) - t_nav0
    return FlightResult(
        outcome=outcome,
        nav_time_s=end_t / 1e6,
        final_x_m=sim.state.pos_ned_m[0],
        min_clearance_m=float(sim.min_clearance_m),
        mean_acc_m_s2=float(acc.mean()),
        max_acc_m_s2=float(acc.max()),
        mean_plan_time_s=float(rec["plan_time_s"].mean()) if len(rec) else 0.0,
        record=rec,
        message=message,
        max_acc_xy_m_s2=float(np.hypot(a_ned[:, 0], a_ned[:, 1]).max()),
        max_acc_z_m_s2=float(np.abs(a_ned[:, 2]).max()),
    )
