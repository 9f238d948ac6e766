"""tools/clearance_diag.py: its parts (R² per piece, the first blocked piece, the neighbour
minimum), and the tool end to end on a training run of its own."""
from __future__ import annotations

import sys

import numpy as np
import pytest
import torch

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))
from clearance_diag import first_blocked_piece, neighbour_min, r2_per_piece  # noqa: E402


def test_that_r2_is_one_for_the_targets_zero_for_their_mean_and_negative_for_worse():
    rng = np.random.default_rng(0)
    true = rng.normal(size=(50, 4, 3))
    assert r2_per_piece(true, true) == pytest.approx([1.0] * 3)
    mean = np.broadcast_to(true.mean(axis=(0, 1), keepdims=True), true.shape)
    assert r2_per_piece(mean, true) == pytest.approx([0.0] * 3, abs=1e-12)
    # the mean shifted by one standard deviation: SSE = SST + N·sd² = 2·SST, so R² = 1 - 2 = -1
    sd = true.std(axis=(0, 1), keepdims=True)
    assert r2_per_piece(mean + sd, true) == pytest.approx([-1.0] * 3)


def test_that_the_first_blocked_piece_is_the_first_at_or_below_zero_and_minus_one_when_clear():
    t = torch.tensor([[0.5, 0.2, 0.1], [0.5, 0.0, -0.3], [-0.1, 0.4, 0.4], [0.3, 0.3, -0.01]])
    assert first_blocked_piece(t).tolist() == [-1, 1, 0, 2]


def test_that_the_neighbour_minimum_runs_over_headings_across_the_straight_candidate():
    n = 3  # right: 0 (straight), 1, 2; left: 3 (straight), 4, 5; heading order 5 4 [0] 1 2
    c = torch.tensor([1.0, 2.0, 3.0, 1.0, 0.5, 4.0])[None, :, None]  # (1, 6, 1)
    got = neighbour_min(c, n)[0, :, 0].tolist()
    # left far (5): min(4, 0.5); left near (4): min(4, 0.5, 1); straight: min(0.5, 1, 2);
    # right near (1): min(1, 2, 3); right far (2): min(2, 3); the left straight copy = straight
    assert got == [0.5, 1.0, 2.0, 0.5, 0.5, 0.5]


@pytest.mark.slow
def test_that_the_tool_reports_the_runs_own_validation_blocked_shares_end_to_end(tmp_path):
    """tools/clearance_diag.py on a run of tools/train's loop: two depth-labelled flights, one
    validation scene by the run's own (non-default) split. Its "student" and "rule on recorded"
    blocked shares are the run's last ``val_chosen_blocked`` and ``val_label_blocked``, computed by
    the training loop on the same samples, and it counts the validation flight's samples."""
    import csv
    import subprocess

    from policy.collect import CollectConfig, collect
    from policy.dataset import load_shards
    from policy.model import StudentConfig
    from policy.train import TrainConfig, split_by_scene, train

    labeller = (("n_per_direction", 8), ("phi_max_rad", 0.75), ("view", "depth"))  # policy.collect's depth labeller
    cfg = CollectConfig(out_dir=tmp_path / "data", image_size_px=32, workers=1, expert_options=labeller)
    m = collect(cfg, jobs=[cfg.job("static:1", 5.0, 0), cfg.job("static:2", 5.0, 0)], progress=False)
    tcfg = TrainConfig(dataset_dir=tmp_path / "data", out_dir=tmp_path / "run", epochs=1, batch_size=16,
                       max_steps_per_epoch=4, val_fraction=0.3, seed=3, num_threads=2,
                       model=StudentConfig(image_size_px=32, backbone="small_cnn", head="clearance",
                                           state_inputs="vel_speed_alt_y", clearance_head="columns"))
    train(tcfg, progress=False)
    _, val = split_by_scene(m.shards, 0.3, 3)
    n_val = sum(len(s["label"]) for s in load_shards(m, names=val).values())
    with open(tmp_path / "run" / "metrics.csv", newline="") as f:
        last = list(csv.DictReader(f))[-1]
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "clearance_diag.py"), "--data", str(tmp_path / "data"),
                        "--checkpoint", str(tmp_path / "run" / "checkpoint.pt")],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith(f"{n_val} validation samples of 1 flights (split seed 3, fraction 0.3); "
                               "16 candidates x 6 pieces"), lines[0]
    r2 = [float(x) for x in lines[1].split(":")[1].split()]
    assert len(r2) == 6 and all(np.isfinite(x) and x <= 1.0 for x in r2)  # an R² is at most 1
    blocked = {ln[:26].strip(): ln[26:].split() for ln in lines if ln[:26].strip() in ("student", "rule on recorded")}
    assert float(blocked["rule on recorded"][0]) > 0 and float(blocked["student"][0]) > 0  # not 0 == 0: these seeds block some
    assert float(blocked["student"][0]) == pytest.approx(float(last["val_chosen_blocked"]), abs=6e-5)
    assert float(blocked["rule on recorded"][0]) == pytest.approx(float(last["val_label_blocked"]), abs=6e-5)
    # the first-blocked shares of a decision add up to its blocked share
    for name in ("student", "rule on recorded"):
        assert sum(map(float, blocked[name][1:])) == pytest.approx(float(blocked[name][0]), abs=4e-3)
