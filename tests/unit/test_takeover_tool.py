"""tools/takeover: the shipped student flies, the expert takes over before each collision."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TOOL = ROOT / "tools" / "takeover"
MODEL = ROOT / "models" / "student_fusion.onnx"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=600)


def test_that_takeover_reflies_each_collision_from_the_switch_and_counts_what_it_avoided(tmp_path):
    r = _run("--model", str(MODEL), "--scenes", "static", "--flights", "2", "--deltas", "1", "2",
             "--workers", "1", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    table = json.loads(r.stdout.strip().splitlines()[-1])
    rows = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    alone = [x for x in rows if "takeover_at_s" not in x["policy_kw"]]
    retry = [x for x in rows if "takeover_at_s" in x["policy_kw"]]
    crashes = [x for x in alone if x["outcome"] == "collision"]
    assert crashes  # the shipped student collides on at least one of the two seeds, so the retries are tested
    assert table["flights"]["static"] == len(alone) == 2
    assert table["collisions"]["static"] == len(crashes) and table["student_success"]["static"] == sum(
        x["outcome"] == "success" for x in alone)
    assert len(retry) == len({(x["scene"], x["policy_kw"]["takeover_at_s"]) for x in retry}) <= 2 * len(crashes)
    for d in ("1", "2"):  # avoided: the flights flown again that reached the goal
        ok = sum(x["outcome"] == "success" for x in retry if x["policy_kw"]["takeover_at_s"] == round(max(
            next(a for a in crashes if a["scene"] == x["scene"])["nav_time_s"] - float(d), 0.0), 6))
        assert table["avoided"]["static"][d] == ok <= len(crashes)
    for x in retry:  # up to the switch the flight is the student's own: the same shadow log
        first = next(a for a in crashes if a["scene"] == x["scene"])
        assert first["nav_time_s"] - 2.0 - 1e-6 <= x["policy_kw"]["takeover_at_s"] <= first["nav_time_s"] - 1.0 + 1e-6 \
            or x["policy_kw"]["takeover_at_s"] == 0.0
        n = len(x["shadow"]["t_s"])
        assert x["shadow"]["expert_xy"] == first["shadow"]["expert_xy"][:n]
        assert x["shadow"]["student_xy"] == first["shadow"]["student_xy"][:n]
        assert x["switched_at_s"] >= x["policy_kw"]["takeover_at_s"]
    a = table["agreement"]["last_window"]
    assert a["follows"] + a["too_little"] + a["other_side"] == a["dodges"] <= a["n"]
    c = table["agreement"]["last_window_clearance"]  # every logged decision of an SPS expert has both clearances
    assert c["n"] == a["n"] == sum(sum(t >= x["nav_time_s"] - 1.0 for t in x["shadow"]["t_s"]) for x in crashes)
    assert c["student_blocked_expert_clear"] <= min(c["student_blocked"], c["n"] - c["expert_blocked"])
    assert "avoided, Δ = 1 s" in (tmp_path / "takeover.md").read_text()
    assert (tmp_path / "takeover.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_that_takeover_names_a_missing_model_and_a_bad_expert(tmp_path):
    r = _run("--model", str(tmp_path / "nope.onnx"), "--out", str(tmp_path))
    assert r.returncode == 2 and "--model must be an existing .onnx file" in r.stderr
    r = _run("--model", str(MODEL), "--expert", "sps:fastest", "--out", str(tmp_path))
    assert r.returncode == 2 and "unknown SPS preset 'fastest'" in r.stderr
    r = _run("--model", str(MODEL), "--deltas", "0", "--out", str(tmp_path))
    assert r.returncode == 2 and "--deltas and --window must be > 0" in r.stderr
