#!/usr/bin/env python3
"""Benchmark the deployed stack on loopback: frame-to-setpoint latency, companion cost, lockstep speed.

1. Real time: SITL + perception + companion fly a course; the SITL logs, for every stamped
   setpoint, its arrival on the continuous simulated clock and the flight mode; latency = first
   arrival for a stamp - the frame's capture time (the stamp). Includes rendering, Zenoh,
   inference and MAVLink. The headline p50/p99 count the frames flown in OFFBOARD, where the
   policy runs on each (session 9; before, take-off's hold setpoints, answered without
   inference, were counted too: they are still printed, as "every frame").
   The flight ends by the course rules (collision, out of bounds, the goal; tools/stack.py
   FlightWatch) or after ``--seconds``; only the frames until then count. Flights of the same
   course repeat until ``--min-frames`` OFFBOARD frames are pooled (session 9: the student
   often collides within 3 s, and a p99 over 89 frames is their largest but one).
2. The companion's CPU per decision (it prints it) and its peak resident memory (VmHWM).
3. Lockstep: the whole stack's real-time factor, ``rtf_full_stack`` = simulated seconds per wall
   second while the companion flies in OFFBOARD (wall clock from the arrival of the SITL's Zenoh
   states, the record's ``wall_s``); ``rtf_end_to_end`` also counts process start-up, take-off
   and writing the flight folder. The runs are the same flight: ``lockstep_spread_m`` is the
   largest distance between their positions at the same simulated instant (0 when deterministic).
4. The chain's floor on this machine (``tools/latency_floor.py``, after the flights, with the
   machine otherwise idle): the two Zenoh hops (a state, a frame), one frame render and one
   policy call, each alone and paced at 30 Hz; their sum, printed beside the p50, is less than
   a frame can take here (no events, BEM, MAVLink or waiting counted). A failure there is
   printed and the flights' figures still are.
Peer for reference (their report, not run here): gym-pybullet-drones 10.8x with 64x48 vision,
without events or a learned policy. Last line: one JSON object.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _bootstrap  # noqa: E402

_bootstrap.ensure_venv()

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from latency_floor import measure as measure_floor  # noqa: E402
from latency_floor import print_table as print_floor  # noqa: E402
from stack import FlightWatch, Stack  # noqa: E402

from sitl.commander import NavState  # noqa: E402
from sitl.world import scene_from_spec  # noqa: E402

ROOT = _bootstrap.ROOT


def _vm_hwm_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def realtime(model: Path, scene: str, speed: float, seconds: float, tmp: Path, render_threads: int,
             max_subframes: int = 0, perception_args: tuple[str, ...] = (), companion_args: tuple[str, ...] = ()) -> dict:
    """One real-time flight in ``tmp``: its frames (latency_samples), the companion's CPU and
    peak memory, and how the flight ended. ``*_args``: more command-line options of that process."""
    from policy.runtime import OnnxPolicyRuntime

    tmp.mkdir(parents=True, exist_ok=True)
    lat_csv = tmp / "latency.csv"
    stack = Stack(tmp, instance=6)
    stack.start_sitl(scene, "--latency-log", str(lat_csv))
    stack.start_perception(OnnxPolicyRuntime(model).image_size_px, "--render-threads", str(render_threads),
                           "--max-subframes", str(max_subframes), *perception_args, "-v")
    stack.start_companion(model, speed, *companion_args)
    procs = stack.procs
    watch = FlightWatch(stack, scene_from_spec(scene).course)
    rss = float("nan")
    t_end = time.monotonic() + seconds
    ended, t_end_us = None, None
    while time.monotonic() < t_end:  # sample while it flies: the flight ends by the course rules
        time.sleep(0.1)
        if procs["companion"].poll() is None:
            rss = max(_vm_hwm_mb(procs["companion"].pid), rss) if rss == rss else _vm_hwm_mb(procs["companion"].pid)
        ended = watch.outcome()
        if ended:
            t_end_us = watch.latest().t_us
            break
    watch.close()
    stack.stop(grace_s=30.0)
    log = (tmp / "companion.log").read_text()
    m = re.search(r"(\d+) decisions, ([\d.]+) ms CPU each", log)
    w = re.search(r"keep-warm: (\d+) dropped decisions, ([\d.]+) ms CPU each", log)
    return {"frames": latency_samples(pd.read_csv(lat_csv), t_end_us), "companion_rss_mb": rss,
            "decision_cpu_ms": float(m.group(2)) if m else float("nan"), "decisions": int(m.group(1)) if m else 0,
            "warm_cpu_s": int(w.group(1)) * float(w.group(2)) * 1e-3 if w else 0.0,
            "outcome": ended[0] if ended else f"still flying after {seconds:g} s"}


def latency_samples(lat: pd.DataFrame, t_end_us: int | None) -> pd.DataFrame:
    """One row per frame from the SITL's latency log: its first setpoint (the companion re-sends
    the last command to keep >= 20 Hz when no new frame came, and those repeats are not new
    decisions), for the frames until ``t_end_us`` (after a collision the course is over)."""
    lat = lat[lat.stamp_ms > 0]
    if t_end_us is not None:
        lat = lat[lat.stamp_ms <= t_end_us / 1000.0]
    return lat.sort_values("arrival_us", kind="stable").groupby("stamp_ms").first().reset_index()


def latency_figures(frames: pd.DataFrame) -> dict:
    """p50/p99 of frame capture -> first setpoint at the SITL over ``frames`` (latency_samples
    of one or more flights). The headline is the frames flown in OFFBOARD, where the policy
    runs on each; the frames of take-off and the pre-OFFBOARD stream get a hold setpoint
    without inference and are reported apart (``_all``: every frame)."""
    every = frames.latency_ms.to_numpy()
    fly = frames[frames.nav_state == NavState.OFFBOARD].latency_ms.to_numpy()
    if len(fly) == 0:
        raise RuntimeError("no frame was answered in OFFBOARD: the companion never flew the policy")
    return {"latency_p50_ms": float(np.percentile(fly, 50)), "latency_p99_ms": float(np.percentile(fly, 99)),
            "n_setpoints": int(len(fly)), "latency_all_p50_ms": float(np.percentile(every, 50)),
            "latency_all_p99_ms": float(np.percentile(every, 99)), "n_setpoints_all": int(len(every))}


def realtime_flights(model: Path, scene: str, speed: float, seconds: float, tmp: Path, render_threads: int,
                     max_subframes: int, min_frames: int, max_flights: int, perception_args: tuple[str, ...] = (),
                     companion_args: tuple[str, ...] = ()) -> dict:
    """Real-time flights of the same course until ``min_frames`` OFFBOARD frames are pooled (a
    p99 over fewer than ~300 frames is little more than the largest one; the student often
    collides within a few seconds) or ``max_flights`` have flown."""
    flights = []
    while len(flights) < max_flights:
        flights.append(realtime(model, scene, speed, seconds, tmp / f"realtime_{len(flights)}", render_threads,
                                max_subframes, perception_args, companion_args))
        if sum(int((f["frames"].nav_state == NavState.OFFBOARD).sum()) for f in flights) >= min_frames:
            break
    decisions = sum(f["decisions"] for f in flights)
    return {**latency_figures(pd.concat([f["frames"] for f in flights], ignore_index=True)),
            "companion_rss_mb": max(f["companion_rss_mb"] for f in flights),
            "decision_cpu_ms": sum(f["decision_cpu_ms"] * f["decisions"] for f in flights) / max(decisions, 1),
            # the companion's keep-warm runs (dropped decisions), spread over the decisions it served
            "keep_warm_cpu_ms": 1e3 * sum(f["warm_cpu_s"] for f in flights) / max(decisions, 1),
            "decisions": decisions, "flights": len(flights),
            "outcome": ", ".join(f["outcome"] for f in flights)}


def lockstep(model: Path, scene: str, speed: float, tmp: Path, render_threads: int, run: int = 0) -> dict[str, float]:
    t0 = time.perf_counter()
    out = tmp / f"lockstep_flight_{run}"
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "fly"), "--lockstep", "--scene", scene, "--speed-mps", str(speed),
                        "--model", str(model), "--instance", "7", "--out", str(out),
                        "--render-threads", str(render_threads)],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    if r.returncode not in (0, 4):
        raise RuntimeError(r.stdout + r.stderr)
    rec = pd.read_parquet(out / "record.parquet")
    sim_s = float(rec.t_s.iloc[-1] - rec.t_s.iloc[0])
    nav = rec[rec.nav_state == NavState.OFFBOARD]  # perception, policy and SITL all in the loop
    nav_sim_s = float(nav.t_s.iloc[-1] - nav.t_s.iloc[0]) if len(nav) > 1 else 0.0
    nav_rtf = nav_sim_s / float(nav.wall_s.iloc[-1] - nav.wall_s.iloc[0]) if len(nav) > 1 else float("nan")
    return {"rtf_offboard": nav_rtf, "rtf_end_to_end": sim_s / wall, "offboard_sim_s": nav_sim_s, "wall_s": wall,
            "record": rec, "outcome": json.loads((out / "summary.json").read_text())["outcome"]}


def lockstep_spread_m(records: list[pd.DataFrame]) -> float:
    """Largest distance between the runs' positions at the same simulated instant (lockstep is
    deterministic: 0 unless something in the stack depends on wall-clock timing)."""
    keyed = [r.drop_duplicates("t_s").set_index("t_s")[["x_m", "y_m", "z_m"]] for r in records]
    common = keyed[0].index
    for k in keyed[1:]:
        common = common.intersection(k.index)
    if len(common) == 0:
        return float("inf")
    ref = keyed[0].loc[common].to_numpy()
    return max((float(np.max(np.linalg.norm(k.loc[common].to_numpy() - ref, axis=1))) for k in keyed[1:]), default=0.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", type=Path, default=ROOT / "models" / "student_fusion.onnx")
    ap.add_argument("--scene", default="static:2000001")
    ap.add_argument("--speed-mps", type=float, default=5.0)
    ap.add_argument("--seconds", type=float, default=25.0, help="real-time flight length at most")
    ap.add_argument("--min-frames", type=int, default=600,
                    help="real-time flights until this many OFFBOARD frames are pooled for the latency figures")
    ap.add_argument("--max-flights", type=int, default=8, help="real-time flights at most")
    ap.add_argument("--max-subframes", type=int, default=0,
                    help="perception's sub-frame cap per window in the real-time run (0: its free-running default)")
    ap.add_argument("--lockstep-runs", type=int, default=3, help="lockstep flights; the median real-time factor is reported")
    ap.add_argument("--keep", type=Path, default=None, help="keep the runs' files (latency.csv, logs, lockstep flight) in this folder")
    ap.add_argument("--render-threads", type=int, default=0, help="perception's sub-frame render threads (0: auto, 2 in lockstep, else 1)")
    ap.add_argument("--render-holdoff-ms", type=float, default=None,
                    help="perception's --render-holdoff-ms in the real-time flights (default: perception's own)")
    ap.add_argument("--keep-warm-ms", type=float, default=None,
                    help="the companion's --keep-warm-ms in the real-time flights (default: the companion's own)")
    ap.add_argument("--floor-samples", type=int, default=300,
                    help="calls per figure of the chain's floor (tools/latency_floor.py); 0: skip it")
    a = ap.parse_args()
    if a.lockstep_runs < 1:
        ap.error("--lockstep-runs must be >= 1")
    if a.floor_samples < 0 or 0 < a.floor_samples < 10:
        ap.error("--floor-samples must be 0 or >= 10")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d) if a.keep is None else a.keep
        tmp.mkdir(parents=True, exist_ok=True)
        rt = realtime_flights(a.model, a.scene, a.speed_mps, a.seconds, tmp, a.render_threads, a.max_subframes,
                              a.min_frames, a.max_flights,
                              () if a.render_holdoff_ms is None else ("--render-holdoff-ms", str(a.render_holdoff_ms)),
                              () if a.keep_warm_ms is None else ("--keep-warm-ms", str(a.keep_warm_ms)))
        # the same deterministic flight a few times: its OFFBOARD part is short, so take the median
        runs = sorted((lockstep(a.model, a.scene, a.speed_mps, tmp, a.render_threads, i) for i in range(a.lockstep_runs)),
                      key=lambda x: x["rtf_offboard"])
        rtf = runs[len(runs) // 2]
        rtf["all"] = [round(x["rtf_offboard"], 3) for x in runs]
        spread = lockstep_spread_m([x["record"] for x in runs])
        outcomes = sorted({x["outcome"] for x in runs})
    floor, floor_error = None, ""
    if a.floor_samples:
        try:  # the flights' figures are printed whatever happens here
            floor = measure_floor(a.model, a.scene, a.floor_samples, port=17499)
        except Exception as e:  # noqa: BLE001 - reported, not fatal
            floor_error = f"{type(e).__name__}: {e}"
    print(f"{'measure':48s} {'value':>12s}   target")
    print(f"real-time flights: {rt['flights']} of {a.scene} at {a.speed_mps:g} m/s, outcomes {rt['outcome']}; "
          f"{rt['n_setpoints']} frames flown in OFFBOARD until then ({rt['n_setpoints_all']} in all)")
    print(f"{'frame capture -> setpoint at SITL, p50':48s} {rt['latency_p50_ms']:10.2f} ms   (OFFBOARD: the policy ran)")
    print(f"{'frame capture -> setpoint at SITL, p99':48s} {rt['latency_p99_ms']:10.2f} ms   <= 10 ms")
    print(f"{'  every frame incl. take-off holds, p50 / p99':48s} {rt['latency_all_p50_ms']:7.2f} / "
          f"{rt['latency_all_p99_ms']:.2f} ms")
    print(f"{'companion CPU per decision':48s} {rt['decision_cpu_ms']:10.2f} ms   ({rt['decisions']} decisions)")
    print(f"{'  plus keep-warm runs, per decision':48s} {rt['keep_warm_cpu_ms']:10.2f} ms   (dropped decisions before each frame)")
    print(f"{'companion peak RSS':48s} {rt['companion_rss_mb']:10.1f} MB")
    print(f"{'full stack lockstep real-time factor, OFFBOARD':48s} {rtf['rtf_offboard']:10.2f} x    >= 2x"
          f"   (median of {rtf['all']}; {rtf['offboard_sim_s']:.1f} s simulated each)")
    print(f"{'  end to end (start-up, take-off, plots incl.)':48s} {rtf['rtf_end_to_end']:10.2f} x    ({rtf['wall_s']:.1f} s wall)")
    print(f"{'lockstep runs: largest position difference':48s} {spread:10.3g} m    (same instant; outcomes {', '.join(outcomes)})")
    if floor_error:
        print(f"the chain's floor was not measured: {floor_error}")
    if floor is not None:
        print("the chain's stages alone on this machine, paced at 30 Hz (tools/latency_floor.py):")
        print_floor(floor)
        print(f"  {'  measured chain p50 (above) - floor':47s} {rt['latency_p50_ms'] - floor['chain_floor_p50_ms']:6.2f} ms"
              "   (MAVLink, the loops' waits, sharing 2 cores)")
    print("peer (its report, not run here): gym-pybullet-drones 10.8x with 64x48 vision, no events, no learned policy")
    extra = {} if floor is None else {
        "floor_p50_ms": round(floor["chain_floor_p50_ms"], 3), "zenoh_hop_p50_ms": round(floor["zenoh_hop"]["p50_ms"], 3),
        "zenoh_state_hop_p50_ms": round(floor["zenoh_state_hop"]["p50_ms"], 3),
        "onnx_paced_p50_ms": round(floor["onnx"]["paced"]["p50_ms"], 3),
        "render_paced_p50_ms": round(floor["render"]["paced"]["p50_ms"], 3)}
    print(json.dumps({"latency_p50_ms": round(rt["latency_p50_ms"], 3), "latency_p99_ms": round(rt["latency_p99_ms"], 3),
                      "companion_rss_mb": round(rt["companion_rss_mb"], 1), "rtf_full_stack": round(rtf["rtf_offboard"], 3),
                      "rtf_end_to_end": round(rtf["rtf_end_to_end"], 3),
                      "decision_cpu_ms": round(rt["decision_cpu_ms"], 3), "keep_warm_cpu_ms": round(rt["keep_warm_cpu_ms"], 3),
                      "lockstep_spread_m": spread,
                      "latency_all_p50_ms": round(rt["latency_all_p50_ms"], 3),
                      "latency_all_p99_ms": round(rt["latency_all_p99_ms"], 3), "frames_offboard": rt["n_setpoints"],
                      "realtime_flights": rt["flights"], **extra}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
