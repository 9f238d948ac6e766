"""tools/bench experts on one test seed: its JSON line is the flights' own figures."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

TOOL = Path(__file__).resolve().parents[2] / "tools" / "bench_experts.py"


def test_that_the_expert_benchmark_reports_each_experts_accelerations_from_its_flights(tmp_path):
    r = subprocess.run([sys.executable, str(TOOL), "--flights", "1", "--scenes", "static", "--speeds", "17",
                        "--workers", "1", "--baseline-seeds", "0", "--no-plots", "--no-progress", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    key = json.loads(r.stdout.strip().splitlines()[-1])
    rows = {row["policy"]: row for row in map(json.loads, (tmp_path / "results.jsonl").read_text().splitlines())}
    assert set(rows) == {"sps", "grid", "plan"} and key["flights"] == 3 and key["errors"] == 0
    # one flight per cell: each mean over the cell's flights is that flight's value
    acc = key["accel_static_17_m_s2"]
    assert set(acc) == {"sps", "grid", "plan"}
    for p, row in rows.items():
        assert acc[p] == {"mean": round(row["mean_acc_m_s2"], 2), "max": round(row["max_acc_m_s2"], 2),
                          "max_xy": round(row["max_acc_xy_m_s2"], 2), "max_z": round(row["max_acc_z_m_s2"], 2)}
    assert abs(key["accel_max_ratio"] - rows["sps"]["max_acc_m_s2"] / rows["grid"]["max_acc_m_s2"]) < 1e-12
    assert abs(key["accel_mean_ratio"] - rows["sps"]["mean_acc_m_s2"] / rows["grid"]["mean_acc_m_s2"]) < 1e-12
    for p, k in (("sps", "sps_success_17"), ("grid", "grid_success_17"), ("plan", "plan_success_17")):
        assert key[k] == {"static": float(rows[p]["outcome"] == "success")}
    assert "plan: the least-manoeuvring whole-course plan" in (tmp_path / "experts.md").read_text()


def test_that_results_without_the_acceleration_split_report_none_rather_than_zero():
    sys.path.insert(0, str(TOOL.parent))
    import bench_experts

    row = dict(policy="sps", scene="static:1", speed_m_s=17.0, outcome="success", mean_acc_m_s2=9.0, max_acc_m_s2=30.0)
    new = dict(row, max_acc_xy_m_s2=28.0, max_acc_z_m_s2=12.0)
    cell = bench_experts.aggregate([row, new])[("sps", "static", 17.0)]
    assert cell["acc_max"] == 30.0 and cell["acc_max_xy"] is None and cell["acc_max_z"] is None
    cell = bench_experts.aggregate([new, dict(new, max_acc_xy_m_s2=30.0)])[("sps", "static", 17.0)]
    assert cell["acc_max_xy"] == 29.0 and cell["acc_max_z"] == 12.0
