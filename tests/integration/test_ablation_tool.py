"""tools/ablation: every variant trained, exported and flown on the same scenes by one command."""
from __future__ import annotations

import json
import subprocess
import sys

from policy.collect import CollectConfig, collect
from policy.runtime import OnnxPolicyRuntime
from tests.conftest import ROOT


def _ablation(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "tools" / "ablation"), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=900)


def test_that_the_ablation_trains_exports_and_flies_each_variant_and_resumes(tmp_path):
    data = tmp_path / "data"
    cfg = CollectConfig(out_dir=data, image_size_px=96, workers=1)  # the cpu preset's 96 px
    collect(cfg, jobs=[cfg.job("static:1", 5.0, 0), cfg.job("forest:2", 5.0, 1)], progress=False)
    out = tmp_path / "ablation"
    args = ["--data", str(data), "--out", str(out), "--variants", "depth_only", "event2depth", "--epochs", "1",
            "--max-steps-per-epoch", "2", "--scenes", "static", "--speeds", "5", "--flights", "1", "--workers", "1"]
    r = _ablation(*args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for v in ("depth_only", "event2depth"):
        assert OnnxPolicyRuntime(out / f"{v}.onnx", expected_variant=v).variant == v
        assert (out / v / "metrics.csv").read_text().count("\n") == 2  # header + its one epoch
    rows = [json.loads(line) for line in (out / "eval" / "results.jsonl").read_text().splitlines()]
    assert sorted(r_["policy_kw"]["model"].rsplit("/", 1)[-1] for r_ in rows) == ["depth_only.onnx", "event2depth.onnx"]
    assert (out / "ablation.png").stat().st_size > 1000
    table = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(table) == {"depth_only", "event2depth"} and set(table["depth_only"]) == {"static"}
    # again: nothing is trained or flown twice, the same table comes back
    again = _ablation(*args)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.count("has its 1 epochs") == 2
    assert len((out / "eval" / "results.jsonl").read_text().splitlines()) == len(rows)
    assert json.loads(again.stdout.strip().splitlines()[-1]) == table
    # a folder without a dataset is refused by name
    bad = _ablation("--data", str(tmp_path / "nothing"), "--out", str(out))
    assert bad.returncode == 2 and "manifest.json missing" in bad.stderr


def test_that_the_plot_breaks_a_long_policy_label_after_its_commas_and_keeps_every_character():
    import importlib.machinery
    import importlib.util

    loader = importlib.machinery.SourceFileLoader("ablation_tool", str(ROOT / "tools" / "ablation"))
    spec = importlib.util.spec_from_loader("ablation_tool", loader)
    tool = importlib.util.module_from_spec(spec)
    loader.exec_module(tool)
    label = "sps:student_xy,n_per_direction=8,phi_max_rad=0.75,view=depth"
    wrapped = tool._wrap(label, width=22)
    assert wrapped.split("\n") == ["sps:student_xy,", "n_per_direction=8,", "phi_max_rad=0.75,", "view=depth"]
    assert wrapped.replace("\n", "") == label
    assert tool._wrap("fusion") == "fusion"
    assert tool._wrap("a,b,c", width=22) == "a,b,c"  # short enough for one line
