#!/usr/bin/env python3
"""How many held-out courses can be flown at all at this speed? The ceiling under the experts.

For each of the first N test scenes of each kind, ``policy.experts.ceiling.passable`` searches
offline, knowing the whole static scene, for a clear flight of a point mass with the stated
accelerations (module docstring); in the same worker the SPS expert flies the scene in the
in-process runner. Printed: per kind, the scenes found passable, SPS's successes, and SPS's
successes among the passable ones. A target for an expert above the share of passable scenes
cannot be met by any planner flying this vehicle model.

    .venv/bin/python tools/expert_ceiling.py --kinds static forest --flights 50 --speed-mps 17
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _scene(args: tuple) -> tuple[str, bool, float, str]:
    spec, speed, accel, beam, expert = args
    from policy.experts.ceiling import CeilingConfig, passable
    from policy.sweep import FlightSpec, run_flight
    from sitl.world import scene_from_spec

    found, x = passable(scene_from_spec(spec), CeilingConfig(speed_m_s=speed, lateral_accel_m_s2=accel, beam=beam))
    outcome = run_flight(FlightSpec(expert, spec, speed))["outcome"] if expert else ""
    return spec, found, x, outcome


def main() -> int:
    from tqdm import tqdm

    from sitl.world import seeds_for_split

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kinds", nargs="+", default=["static", "forest"], choices=("static", "forest"))
    ap.add_argument("--flights", type=int, default=50, help="test scenes per kind")
    ap.add_argument("--speed-mps", type=float, default=17.0)
    ap.add_argument("--accel", type=float, default=10.0, help="lateral acceleration limit, m/s^2 (vertical: half)")
    ap.add_argument("--beam", type=int, default=2000)
    ap.add_argument("--expert", default="sps", help="expert flown on the same scenes ('' for none)")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    jobs = [(f"{k}:{s}", a.speed_mps, a.accel, a.beam, a.expert) for k in a.kinds for s in seeds_for_split("test", a.flights)]
    with mp.get_context("spawn").Pool(max(1, a.workers)) as pool:
        results = list(tqdm(pool.imap(_scene, jobs, chunksize=1), total=len(jobs), desc="scenes"))
    print(f"ceiling at {a.speed_mps:g} m/s: point mass, lateral acceleration <= {a.accel:g} m/s^2, beam {a.beam}")
    for kind in a.kinds:
        rows = [r for r in results if r[0].startswith(kind + ":")]
        ok = [r for r in rows if r[1]]
        line = f"{kind:7s} passable {len(ok)}/{len(rows)}"
        if a.expert:
            succ = sum(r[3] == "success" for r in rows)
            succ_ok = sum(r[3] == "success" for r in ok)
            line += f"   {a.expert} success {succ}/{len(rows)}, of the passable {succ_ok}/{len(ok)}"
        blocked = [f"{r[0]} (x {r[2]:.1f} m)" for r in rows if not r[1]]
        print(line + ("   not found: " + ", ".join(blocked) if blocked else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
