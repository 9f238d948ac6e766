#!/usr/bin/env python3
"""Fit the experts' response path model to the SITL's own turns.

Flies the in-process SITL (policy.runner's vehicle and OFFBOARD path) straight at each speed,
then commands a turn of each angle and records the position for 1.2 s (the span of one planning
decision's paths). Prints, per (speed, angle), the worst horizontal error of the path model
(``ObstacleModel.predicted_path``) with the default settings and with the best of a grid of
(delay, τ, acceleration limit), and that best setting.

    .venv/bin/python tools/fit_response.py [--speeds 5,9,13,17] [--angles 10,20,30]
"""
from __future__ import annotations

import argparse
import itertools
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy.experts.common import FeasibilityConfig, ObstacleModel  # noqa: E402
from policy.interface import Command  # noqa: E402
from policy.runner import FlightConfig, _apply, _takeoff  # noqa: E402
from sitl.commander import NavState  # noqa: E402
from sitl.sim import Simulation  # noqa: E402
from sitl.world import Scene  # noqa: E402

DELAYS_S = (0.1, 0.15, 0.2, 0.25)
TAUS_S = (0.15, 0.2, 0.25, 0.35)
ACCEL_MAX_M_S2 = (10.0, 12.0, 15.0, 17.0, math.inf)


def turn(speed_m_s: float, angle_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(times s, flown xy (T, 2) m, velocity at the command (3,), unit command direction (3,))."""
    cfg = FlightConfig(speed_m_s=speed_m_s)
    sim = Simulation(cfg.sim, world=Scene(kind="static"))
    if not _takeoff(sim, cfg):
        raise RuntimeError("take-off did not settle")
    _apply(sim, Command((0.0, 0.0, math.nan), hold_alt_m=cfg.start_alt_m))
    sim.commander.set_mode(NavState.OFFBOARD, sim.state)
    steps = round(cfg.sim.vehicle.physics_rate_hz / cfg.control_rate_hz)
    for k in range(round(3.0 * cfg.sim.vehicle.physics_rate_hz)):
        if k % steps == 0:
            _apply(sim, Command((speed_m_s, 0.0, math.nan), hold_alt_m=cfg.start_alt_m))
        sim.step()
    a = math.radians(angle_deg)
    d = np.array([math.cos(a), math.sin(a), 0.0])
    p0, v0 = np.array(sim.state.pos_ned_m), np.array(sim.state.vel_ned_m_s)
    ts, xy = [], []
    for k in range(round(1.2 * cfg.sim.vehicle.physics_rate_hz)):
        if k % steps == 0:
            _apply(sim, Command((speed_m_s * d[0], speed_m_s * d[1], math.nan), hold_alt_m=cfg.start_alt_m))
        sim.step()
        if (k + 1) % (steps // 2 or 1) == 0:
            ts.append((k + 1) / cfg.sim.vehicle.physics_rate_hz)
            xy.append(np.array(sim.state.pos_ned_m[:2]) - p0[:2])
    return np.array(ts), np.array(xy), v0, d


def worst_error_m(flight, speed_m_s: float, feas: FeasibilityConfig) -> float:
    ts, xy, v0, d = flight
    model = ObstacleModel(Scene(kind="static"), feas)
    _, pos = model.predicted_path(np.zeros(3), v0, np.repeat(d[None], len(ts), axis=0), speed_m_s * ts, speed_m_s,
                                  samples=1)
    return float(np.abs(pos[:, -1, :2] - xy).max())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="5,9,13,17", help="m/s, comma separated")
    ap.add_argument("--angles", default="10,20,30", help="turn angles, degrees, comma separated")
    a = ap.parse_args()
    cases = [(float(v), float(g)) for v in a.speeds.split(",") for g in a.angles.split(",")]
    flights = {c: turn(*c) for c in cases}

    def errors(feas: FeasibilityConfig) -> np.ndarray:
        return np.array([worst_error_m(flights[c], c[0], feas) for c in cases])

    default = errors(FeasibilityConfig())
    grid = [FeasibilityConfig(response_delay_s=dl, response_tau_s=tc, response_accel_max_m_s2=am)
            for dl, tc, am in itertools.product(DELAYS_S, TAUS_S, ACCEL_MAX_M_S2)]
    best = min(grid, key=lambda f: errors(f).mean())
    fitted = errors(best)
    print(f"{'speed m/s':>9} {'turn °':>6} {'default m':>10} {'fitted m':>9}")
    for (v, g), e0, e1 in zip(cases, default, fitted):
        print(f"{v:9g} {g:6g} {e0:10.2f} {e1:9.2f}")
    print(f"mean worst error: default {default.mean():.3f} m (delay {FeasibilityConfig().response_delay_s} s, "
          f"tau {FeasibilityConfig().response_tau_s} s, no limit); fitted {fitted.mean():.3f} m (delay "
          f"{best.response_delay_s} s, tau {best.response_tau_s} s, accel max {best.response_accel_max_m_s2} m/s²)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
