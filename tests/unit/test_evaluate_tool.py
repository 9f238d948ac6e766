"""tools/evaluate: SPS presets as policies, the validation split, clear errors on bad policies."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from sitl.world import seeds_for_split

TOOL = Path(__file__).resolve().parents[2] / "tools" / "evaluate"


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=300)


def test_that_evaluate_flies_an_sps_preset_on_validation_seeds(tmp_path):
    r = _run("--policy", "sps:student_xy", "--policy", "straight", "--split", "val", "--scenes", "forest",
             "--speeds", "17", "--flights", "1", "--workers", "1", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    table = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(table) == {"sps:student_xy", "straight"}
    rows = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert {row["scene"] for row in rows} == {f"forest:{seeds_for_split('val', 1)[0]}"}
    md = (tmp_path / "table.md").read_text()
    assert "val scenes per cell" in md
    for row in rows:  # how each flight ended, counted per cell
        label = "straight" if row["policy"] == "straight" else "sps:student_xy"
        assert f"| {label} | forest | 17 m/s | 1 {row['outcome']} |" in md


def test_that_evaluate_rejects_an_unknown_preset(tmp_path):
    r = _run("--policy", "sps:fastest", "--out", str(tmp_path))
    assert r.returncode == 2 and "unknown SPS preset 'fastest'" in r.stderr
    r = _run("--policy", "grid:paper", "--out", str(tmp_path))
    assert r.returncode == 2 and "only sps has presets" in r.stderr


def test_that_expert_options_reach_the_policy_and_label_its_rows(tmp_path):
    r = _run("--policy", "sps:student_xy,w_continuity=0.3", "--policy", "sps:student_xy", "--split", "val",
             "--scenes", "forest", "--speeds", "5", "--flights", "1", "--workers", "1", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert set(json.loads(r.stdout.strip().splitlines()[-1])) == {"sps:student_xy,w_continuity=0.3", "sps:student_xy"}
    rows = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert sorted(json.dumps(row["policy_kw"], sort_keys=True) for row in rows) == [
        '{"preset": "student_xy", "w_continuity": 0.3}', '{"preset": "student_xy"}']
    bad = _run("--policy", "sps,w_continuity", "--out", str(tmp_path))
    assert bad.returncode == 2 and "is not KEY=VALUE" in bad.stderr
    bad = _run("--policy", "sps,no_such_option=1", "--out", str(tmp_path))
    assert bad.returncode == 2 and "no_such_option" in bad.stderr


def test_that_the_train_split_flies_the_scenes_tools_collect_flies(tmp_path):
    from policy.collect import CollectConfig, make_jobs

    r = _run("--policy", "straight", "--split", "train", "--scenes", "static", "forest", "--speeds", "5",
             "--flights", "2", "--workers", "1", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    flown = {json.loads(line)["scene"] for line in (tmp_path / "results.jsonl").read_text().splitlines()}
    collected = {j.scene for j in make_jobs(CollectConfig(out_dir=tmp_path / "d", n_scenes=6, speeds_m_s=(5.0,)))}
    assert len(flown) == 4 and flown <= collected  # the first 2 seeds of each kind, the 6 scenes' first 2 cycles
    assert "train scenes per cell" in (tmp_path / "table.md").read_text()
