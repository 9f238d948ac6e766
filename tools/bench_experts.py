#!/usr/bin/env python3
"""The paper's expert experiment: SPS versus the 16 × 16 planar grid on held-out test seeds.

Scenes forest / static / mixed × speeds 5, 9, 13, 17 m/s, ``--flights`` test seeds per cell
(default 50), every expert on the same seeds (paired). Besides the paper's two, ``plan``
(not in the paper, policy/experts/planned.py: the whole course planned once, then tracked)
flies the same cells; ``--experts sps,grid`` leaves it out. Reports per cell: success rate with a 95 %
Wilson interval, mean of the per-flight mean and max acceleration (every flight, crashed ones
included, over its OFFBOARD part; in the 17 m/s static cell also the maxima of its horizontal and
vertical parts), mean planning time per decision. Writes ``experts.md`` and
PNG plots under ``--out``; results are appended to ``--out/results.jsonl`` as they arrive, so an
interrupted run resumes. Last line of stdout: one JSON object (keys in the issue).

    tools/bench experts [--flights N] [--workers W] [--out DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy.sweep import FlightSpec, run_sweep, wilson_interval  # noqa: E402

SCENES = ("forest", "static", "mixed")
SPEEDS = (5.0, 9.0, 13.0, 17.0)
POLICIES = ("sps", "grid", "plan")
PAPER_POLICIES = ("sps", "grid")
LABELS = {"sps": "SPS", "grid": "16×16 grid", "plan": "plan (not in the paper)"}
COLOURS = {"sps": "tab:blue", "grid": "tab:red", "plan": "tab:green"}
PAPER_17 = {"sps": {"forest": 0.80, "static": 0.88, "mixed": 0.84}, "grid": {"forest": 0.38, "static": 0.68, "mixed": 0.68}}
PAPER_ACC = "SPS max 131.98 m/s², mean 19.45 m/s² in a 17 m/s static scene: ~72 % / ~80 % below the grid"


def _mean_or_none(rs: list[dict[str, Any]], field: str) -> float | None:
    """The mean of ``field`` over the flights, or None when one of them lacks it (a results.jsonl
    resumed from before session 21 has no acceleration split): no figure for what was not measured."""
    vals = [r.get(field) for r in rs]
    return None if not vals or any(v is None for v in vals) else sum(vals) / len(vals)


def aggregate(results: list[dict[str, Any]]) -> dict[tuple[str, str, float], dict[str, Any]]:
    cells: dict[tuple[str, str, float], list[dict[str, Any]]] = defaultdict(list)
    for r in results:
        cells[(r["policy"], r["scene"].split(":")[0], float(r["speed_m_s"]))].append(r)
    out = {}
    for key, rs in cells.items():
        n = len(rs)
        k = sum(r["outcome"] == "success" for r in rs)
        lo, hi = wilson_interval(k, n)
        nd = sum(r.get("n_decisions", 0) for r in rs)
        outcomes: dict[str, int] = defaultdict(int)
        for r in rs:
            outcomes[r["outcome"]] += 1
        out[key] = dict(
            n=n, success=k, rate=k / n if n else 0.0, lo=lo, hi=hi,
            acc_mean=sum(r.get("mean_acc_m_s2") or 0.0 for r in rs) / n,
            acc_max=sum(r.get("max_acc_m_s2") or 0.0 for r in rs) / n,
            acc_max_xy=_mean_or_none(rs, "max_acc_xy_m_s2"),
            acc_max_z=_mean_or_none(rs, "max_acc_z_m_s2"),
            plan_s=sum((r.get("mean_plan_time_s") or 0.0) * r.get("n_decisions", 0) for r in rs) / max(nd, 1),
            decisions=nd, sim_s=sum(r.get("sim_s") or 0.0 for r in rs), wall_s=sum(r.get("wall_s") or 0.0 for r in rs),
            outcomes=dict(outcomes),
        )
    return out


def markdown(cells: dict, scenes: tuple[str, ...], speeds: tuple[float, ...], policies: tuple[str, ...] = POLICIES) -> str:
    lines = ["| scene | speed m/s | expert | success | 95 % Wilson | mean acc m/s² | max acc m/s² | plan µs/decision | outcomes |",
             "|---|---|---|---|---|---|---|---|---|"]
    for s in scenes:
        for v in speeds:
            for p in policies:
                c = cells.get((p, s, v))
                if c is None:
                    continue
                oc = ", ".join(f"{k} {n}" for k, n in sorted(c["outcomes"].items()))
                lines.append(f"| {s} | {v:g} | {p} | {c['success']}/{c['n']} ({100 * c['rate']:.0f} %) | "
                             f"{100 * c['lo']:.0f}–{100 * c['hi']:.0f} % | {c['acc_mean']:.1f} | {c['acc_max']:.1f} | "
                             f"{1e6 * c['plan_s']:.0f} | {oc} |")
    return "\n".join(lines)


def plots(cells: dict, scenes: tuple[str, ...], speeds: tuple[float, ...], out: Path, results: list[dict],
          policies: tuple[str, ...] = POLICIES) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from policy.experts import make_policy
    from policy.runner import FlightConfig, fly
    from sitl.world import scene_from_spec

    files = []
    fig, axs = plt.subplots(1, len(scenes), figsize=(4.2 * len(scenes), 3.6), sharey=True, squeeze=False)
    for ax, s in zip(axs[0], scenes):
        for p in policies:
            col = COLOURS[p]
            vs = [v for v in speeds if (p, s, v) in cells]
            rate = np.array([cells[(p, s, v)]["rate"] for v in vs])
            lo = np.array([cells[(p, s, v)]["lo"] for v in vs])
            hi = np.array([cells[(p, s, v)]["hi"] for v in vs])
            ax.errorbar(vs, 100 * rate, yerr=[100 * np.maximum(rate - lo, 0.0), 100 * np.maximum(hi - rate, 0.0)], marker="o", capsize=3, color=col,
                        label=LABELS[p])
            if 17.0 in speeds and p in PAPER_17:
                ax.plot([17.0], [100 * PAPER_17[p][s]], marker="x", ls="", color=col, ms=9)
        ax.set_title(f"{s} (x: paper @17 m/s)")
        ax.set_xlabel("speed (m/s)")
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    axs[0][0].set_ylabel("success (%) with 95 % Wilson interval")
    axs[0][0].legend()
    fig.tight_layout()
    fig.savefig(out / "success_vs_speed.png", dpi=120)
    plt.close(fig)
    files.append("success_vs_speed.png")

    # one 17 m/s static scene: the first test seed SPS flew to success (else the first seed)
    st = sorted((r for r in results if r["policy"] == "sps" and r["scene"].startswith("static:") and r["speed_m_s"] == 17.0),
                key=lambda r: int(r["scene"].split(":")[1]))
    if not st:
        return files
    spec = next((r["scene"] for r in st if r["outcome"] == "success"), st[0]["scene"])
    scene = scene_from_spec(spec)
    flights = {p: fly(make_policy(p), scene, FlightConfig(speed_m_s=17.0)) for p in policies}
    fig, ax = plt.subplots(figsize=(11, 4.2))
    snap = scene.obstacles_at(0.0)
    for c, r in zip(snap.sphere_centers_ned_m, snap.sphere_radii_m):
        alt = -c[2]
        near = abs(alt - 3.0) < r + 1.0  # spheres within reach of the course altitude are darker
        ax.add_patch(plt.Circle((c[0], c[1]), r, color="0.35" if near else "0.8", alpha=0.6 if near else 0.35, lw=0))
    for p in policies:
        rec = flights[p].record
        ax.plot(rec["x_m"], rec["y_m"], color=COLOURS[p], lw=1.8, label=f"{LABELS[p]}: {flights[p].outcome.value}")
    ax.set_xlim(-2, 62)
    ax.set_ylim(-10, 10)
    ax.set_aspect("equal")
    ax.set_xlabel("x north (m)")
    ax.set_ylabel("y east (m)")
    ax.set_title(f"top view, {spec} at 17 m/s (dark: spheres reaching the 3 m course altitude ±1 m)")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "trajectories_static_17.png", dpi=120)
    plt.close(fig)
    files.append("trajectories_static_17.png")
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for p in policies:
        rec = flights[p].record
        acc = np.linalg.norm(rec[["ax_m_s2", "ay_m_s2", "az_m_s2"]].to_numpy(), axis=1)
        ax.plot(rec["nav_t_s"], acc, color=COLOURS[p], lw=1.2,
                label=f"{LABELS[p]}: mean {acc.mean():.1f}, max {acc.max():.1f} m/s²")
    ax.set_xlabel("time since OFFBOARD (s)")
    ax.set_ylabel("|acceleration| (m/s²)")
    ax.set_title(f"{spec} at 17 m/s")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "acceleration_static_17.png", dpi=120)
    plt.close(fig)
    files.append("acceleration_static_17.png")
    return files


def kernel_baseline(seeds: list[int], speed_m_s: float = 17.0) -> dict[str, float]:
    """The same flights with the compiled kernels (the default) and the numpy reference: mean
    plan time per decision (µs) and real-time factor per expert, in this run, on one core."""
    import time

    from policy.experts import make_policy
    from policy.runner import FlightConfig, fly
    from sitl.world import scene_from_spec

    out: dict[str, float] = {}
    fly(make_policy("sps"), scene_from_spec(f"mixed:{seeds[0]}"), FlightConfig(speed_m_s=speed_m_s))  # load the JIT cache
    for kern in ("numba", "numpy"):
        for p in PAPER_POLICIES:
            plan = n = sim = wall = 0.0
            for kind in ("static", "mixed", "forest"):
                for seed in seeds:
                    t0 = time.perf_counter()
                    res = fly(make_policy(p, kernels=kern), scene_from_spec(f"{kind}:{seed}"), FlightConfig(speed_m_s=speed_m_s))
                    wall += time.perf_counter() - t0
                    s = res.summary()
                    k = len(res.record)
                    sim_s = float(res.record["t_s"].iloc[-1]) + 1.0 / 30.0 if k else 0.0  # as policy.sweep
                    plan, n, sim = plan + s["mean_plan_time_s"] * k, n + k, sim + sim_s
            out[f"plan_us_{p}_{kern}"] = 1e6 * plan / max(n, 1)
            out[f"rtf_{p}_{kern}"] = sim / max(wall, 1e-9)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=50, help="test seeds per (scene, speed) cell (default 50)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="worker processes (default: all cores)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_experts"), help="output folder (results.jsonl, experts.md, PNGs)")
    ap.add_argument("--scenes", default=",".join(SCENES))
    ap.add_argument("--speeds", default=",".join(f"{v:g}" for v in SPEEDS), help="m/s, comma separated")
    ap.add_argument("--baseline-seeds", type=int, default=5,
                    help="seeds per scene flown again at 17 m/s with the numpy reference kernels, in this run (0: skip)")
    ap.add_argument("--experts", default=",".join(POLICIES), help="comma separated; sps and grid are required")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    if a.flights < 1:
        ap.error("--flights must be >= 1")
    policies = tuple(p for p in a.experts.split(",") if p)
    if not set(PAPER_POLICIES) <= set(policies) or not set(policies) <= set(POLICIES):
        ap.error(f"--experts must hold sps and grid and may add plan, got {a.experts!r}")
    scenes = tuple(s for s in a.scenes.split(",") if s)
    speeds = tuple(float(v) for v in a.speeds.split(",") if v)
    from sitl.world import seeds_for_split

    seeds = seeds_for_split("test", a.flights)
    specs = [FlightSpec(p, f"{s}:{seed}", v, seed=seed) for s in scenes for seed in seeds for v in speeds for p in policies]
    a.out.mkdir(parents=True, exist_ok=True)
    summary = run_sweep(specs, a.out / "results.jsonl", workers=a.workers, progress=not a.no_progress)
    results = [r for r in summary.results if r.get("outcome") != "error"]
    errors = [r for r in summary.results if r.get("outcome") == "error"]
    cells = aggregate(results)
    table = markdown(cells, scenes, speeds, policies)
    paper = ("Paper (17 m/s success): SPS forest 80 %, static 88 %, dynamic (mixed) 84 %; "
             "16×16 grid forest 38 %, static 68 %, dynamic 68 %. " + PAPER_ACC + ".")

    def plan(p: str) -> float:
        cs = [c for (pp, _, _), c in cells.items() if pp == p]
        return sum(c["plan_s"] * c["decisions"] for c in cs) / max(sum(c["decisions"] for c in cs), 1)

    def rtf(ps: tuple[str, ...]) -> float:
        cs = [c for (pp, _, _), c in cells.items() if pp in ps]
        return sum(c["sim_s"] for c in cs) / max(sum(c["wall_s"] for c in cs), 1e-9)

    s17 = {s: cells[("sps", s, 17.0)]["rate"] for s in scenes if ("sps", s, 17.0) in cells}
    g17 = {s: cells[("grid", s, 17.0)]["rate"] for s in scenes if ("grid", s, 17.0) in cells}
    cs, cg = cells.get(("sps", "static", 17.0)), cells.get(("grid", "static", 17.0))
    key = {
        "sps_success_17": s17,
        "grid_success_17": g17,
        "plan_speedup": plan("grid") / max(plan("sps"), 1e-12),
        "accel_max_ratio": cs["acc_max"] / cg["acc_max"] if cs and cg else None,
        "accel_mean_ratio": cs["acc_mean"] / cg["acc_mean"] if cs and cg else None,
        # where the per-flight maxima come from: their horizontal and vertical parts (means over flights)
        # plan (when flown): the whole-course plan of least manoeuvring (∫|a| dt), tracked by the same
        # controller, as a reference for how little acceleration these courses need at 17 m/s
        "accel_static_17_m_s2": {p: {k: None if c[f"acc_{k}"] is None else round(c[f"acc_{k}"], 2) for k in ("mean", "max", "max_xy", "max_z")}
                                 for p in policies if (c := cells.get((p, "static", 17.0)))},
        "rtf_expert": rtf(PAPER_POLICIES),
        "rtf_sps": rtf(("sps",)),
        "rtf_grid": rtf(("grid",)),
        "plan_us_sps": 1e6 * plan("sps"),
        "plan_us_grid": 1e6 * plan("grid"),
        "flights": len(results),
        **({"plan_success_17": {s: cells[("plan", s, 17.0)]["rate"] for s in scenes if ("plan", s, 17.0) in cells},
            "rtf_plan": rtf(("plan",)), "plan_us_plan": 1e6 * plan("plan")} if "plan" in policies else {}),
        "errors": len(errors),
    }
    if a.baseline_seeds > 0:
        key["kernel_baseline_17"] = kernel_baseline(list(seeds)[: a.baseline_seeds])
    files = [] if a.no_plots else plots(cells, scenes, speeds, a.out, results, policies)
    doc = [f"# Expert experiment: SPS vs 16×16 grid ({a.flights} test seeds per cell)", "", table, "", paper, "",
           "accel ratios = SPS / grid in the 17 m/s static cell (mean over flights of per-flight max / mean |a|); "
           "accel_static_17_m_s2 = those means for each expert flown (plan: the least-manoeuvring whole-course plan, a reference), with the per-flight maxima of the horizontal (ax, ay) and vertical (az) parts; "
           "plan_speedup = grid / SPS mean wall time per decision over all cells; rtf = simulated s per wall s per worker "
           "(rtf_expert: SPS and grid); plan = not in the paper: the whole course planned at the first decision "
           "(a beam search over a point mass, privileged, moving spheres included) and tracked (policy/experts/planned.py); "
           "kernel_baseline_17 = the same 17 m/s flights with the compiled clearance kernels (default) and the numpy reference, on one core.",
           "", "```json", json.dumps(key, indent=1), "```", ""] + [f"![{f}]({f})" for f in files]
    (a.out / "experts.md").write_text("\n".join(doc) + "\n")
    print(table)
    print()
    print(paper)
    if errors:
        print(f"{len(errors)} flights failed to run, e.g. {errors[0]['key']}: {errors[0]['message']}")
    print(f"wrote {a.out / 'experts.md'}" + (f" and {', '.join(files)}" if files else ""))
    print(json.dumps(key))
    return 0


if __name__ == "__main__":
    sys.exit(main())
