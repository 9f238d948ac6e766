#!/usr/bin/env python3
"""Benchmark the SITL on one core: JSBSim alone, JSBSim + controller, the full SITL in lockstep.

Real-time factor = simulated seconds per wall second. The full SITL row runs the server's own
step (physics, controller, commander, both MAVLink links encoding and sending every default
stream) back to back, i.e. lockstep with a companion that answers instantly. Peers are quoted
from their own reports (they do not run here): PX4 SITL lockstep 6-10x, gym-pybullet-drones
15.5x without vision.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.commander import NavState  # noqa: E402
from sitl.config import SitlConfig  # noqa: E402
from sitl.control import TrajectorySetpoint  # noqa: E402
from sitl.server import SitlServer  # noqa: E402
from sitl.sim import Simulation  # noqa: E402
from sitl.vehicle import JsbsimQuad, VehicleConfig  # noqa: E402


def _airborne(sim: Simulation) -> None:
    c = sim.commander
    c.takeoff(3.0, sim.state)
    c.arm(True)
    sim.run_for(3.0)
    c.offboard_setpoint(TrajectorySetpoint(vel_ned_m_s=(10.0, 0.0, 0.0)))
    c.set_mode(NavState.OFFBOARD, sim.state)


def bench_jsbsim(sim_s: float) -> float:
    q = JsbsimQuad(VehicleConfig())
    n = int(sim_s / q.dt_s)
    cmd = (0.3, 0.3, 0.3, 0.3)
    t0 = time.perf_counter()
    for _ in range(n):
        q.step(cmd)
    return sim_s / (time.perf_counter() - t0)


def bench_controller(sim_s: float) -> float:
    sim = Simulation()
    _airborne(sim)
    sp = TrajectorySetpoint(vel_ned_m_s=(10.0, 0.0, 0.0))
    n = int(sim_s / sim.dt_s)
    t0 = time.perf_counter()
    for i in range(n):
        if i % 10 == 0:
            sim.commander.offboard_setpoint(sp)
        sim.step()
    return sim_s / (time.perf_counter() - t0)


def bench_sitl(sim_s: float) -> tuple[float, int]:
    server = SitlServer(SitlConfig(instance=9, lockstep=True, zenoh=False))
    try:
        sim = server.sim
        _airborne(sim)
        sp = TrajectorySetpoint(vel_ned_m_s=(10.0, 0.0, 0.0))
        n = int(sim_s / sim.dt_s)
        tx0 = sum(link.tx_count for link in server.links)
        t0 = time.perf_counter()
        for i in range(n):
            if i % 10 == 0:
                sim.commander.offboard_setpoint(sp)
                server._lockstep_boundary()
            server._step()
        rtf = sim_s / (time.perf_counter() - t0)
        return rtf, sum(link.tx_count for link in server.links) - tx0
    finally:
        server.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sim-seconds", type=float, default=20.0)
    a = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    rtf_j = bench_jsbsim(a.sim_seconds)
    rtf_c = bench_controller(a.sim_seconds)
    rtf_s, msgs = bench_sitl(a.sim_seconds)
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{'stage (one core, 300 Hz physics)':44s} {'real-time factor':>16s}")
    print(f"{'JSBSim alone (4 writes + 12 reads / step)':44s} {rtf_j:15.1f}x")
    print(f"{'JSBSim + controller + commander':44s} {rtf_c:15.1f}x")
    print(f"{'full SITL, lockstep (+ MAVLink, 2 links)':44s} {rtf_s:15.1f}x   ({msgs / a.sim_seconds:.0f} msgs per sim-second)")
    print(f"{'target':44s} {'>= 50x':>16s}")
    print("peers (their reports, not run here): PX4 SITL lockstep 6-10x; gym-pybullet-drones 15.5x without vision")
    print(f"peak RSS {rss_mb:.0f} MB")
    print(json.dumps({"rtf_jsbsim": round(rtf_j, 1), "rtf_controller": round(rtf_c, 1), "rtf_sitl": round(rtf_s, 1), "peak_rss_mb": round(rss_mb, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
