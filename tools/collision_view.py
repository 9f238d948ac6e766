#!/usr/bin/env python3
"""Was the obstacle a student hit in the camera's view before it hit it? Held-out test scenes.

Flies an exported student through the first N test scenes of one kind at one
speed in the in-process runner, and for every collision finds the obstacle hit (the static
sphere or trunk nearest to the last recorded decision's position, at most one control period
before the contact) and asks, with the view-limited expert's
rule (``policy.experts.visible.visible_masks``), whether it was inside the camera's frustum at
the decisions 0, 0.3, 0.6, 1.0 and 1.5 s before the end. A student that mostly hits obstacles it
has seen for a second fails on what it sees, which memory cannot mend; one that hits obstacles
that left the view needs memory (policy/experts/README.md, "View-limited expert").
Moving spheres are not attributed (mixed scenes: the nearest static obstacle is reported).

    .venv/bin/python tools/collision_view.py --policy models/student_fusion.onnx --scene static --flights 20
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

LAGS_S = (0.0, 0.3, 0.6, 1.0, 1.5)


def _flight(args: tuple[str, str, float]) -> tuple[str, str, list[bool] | None]:
    policy, scene_spec, speed = args
    import pandas as pd

    from policy.experts.common import FeasibilityConfig, ObstacleModel
    from policy.experts.visible import visible_masks
    from policy.runner import FlightConfig
    from policy.sweep import FlightSpec, run_flight
    from sitl.world import scene_from_spec

    spec = FlightSpec("student", scene_spec, speed, policy_kw=(("model", policy),))
    with tempfile.TemporaryDirectory() as tmp:
        r = run_flight(spec, record_dir=tmp)
        if r["outcome"] != "collision":
            return scene_spec, r["outcome"], None
        rec = pd.read_parquet(r["record"])
    m = ObstacleModel(scene_from_spec(scene_spec), FeasibilityConfig())  # x-sorted spheres and trunks
    if len(m.sr) + len(m.cr) == 0:
        return scene_spec, "collision", None  # nothing static to attribute it to
    p = rec[["x_m", "y_m", "z_m"]].to_numpy()[-1]
    d_sph = np.linalg.norm(m.sc - p, axis=1) - m.sr if len(m.sr) else np.array([np.inf])
    d_cyl = np.linalg.norm(m.cxy - p[:2], axis=1) - m.cr if len(m.cr) else np.array([np.inf])
    sphere = d_sph.min() <= d_cyl.min()
    i = int(np.argmin(d_sph if sphere else d_cyl))
    seen = []
    rate_hz = FlightConfig().control_rate_hz  # the record has one row per decision
    for lag in LAGS_S:
        row = rec.iloc[max(0, len(rec) - 1 - int(round(lag * rate_hz)))]
        masks = visible_masks(m, (row.x_m, row.y_m, row.z_m), (row.qw, row.qx, row.qy, row.qz), float(row.t_s))
        seen.append(bool(masks[0][i] if sphere else masks[1][i]))
    return scene_spec, "collision", seen


def main() -> int:
    from sitl.world import seeds_for_split

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True, type=Path, help="exported student (.onnx)")
    ap.add_argument("--scene", default="static", choices=("static", "forest", "mixed"))
    ap.add_argument("--speed-mps", type=float, default=5.0)
    ap.add_argument("--flights", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    if not a.policy.is_file():
        ap.error(f"model file not found: {a.policy}")
    jobs = [(str(a.policy.resolve()), f"{a.scene}:{s}", a.speed_mps) for s in seeds_for_split("test", a.flights)]
    with mp.get_context("spawn").Pool(max(1, a.workers)) as pool:
        results = pool.map(_flight, jobs, chunksize=1)
    seen_at = np.zeros(len(LAGS_S), int)
    n = 0
    for scene_spec, outcome, seen in results:
        print(f"{scene_spec:18s} {outcome:14s}" + ("" if seen is None else "  in view at -" + ", ".join(
            f"{lag:g} s: {'yes' if s else 'no'}" for lag, s in zip(LAGS_S, seen))))
        if seen is not None:
            n += 1
            seen_at += np.array(seen, int)
    print(f"{n} collisions in {len(results)} flights; the obstacle hit was in view "
          + ", ".join(f"{lag:g} s before in {k}" for lag, k in zip(LAGS_S, seen_at)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
