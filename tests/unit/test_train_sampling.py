"""policy.train's late-sample weighting (the last seconds of flights that ended in a collision), its
learning-rate schedule, its metrics file and the split a run records."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from policy.train import TrainConfig, late_sample_weights, lr_at_step, run_split


def _shard(t_end_s: float, n: int) -> dict[str, np.ndarray]:
    meta = np.zeros((n, 4), np.float32)
    meta[:, 0] = np.linspace(0.0, t_end_s, n)
    return {"meta": meta}


def test_that_only_the_last_window_of_collided_flights_is_weighted_in_concatenation_order():
    shards = {"a": _shard(3.0, 31), "b": _shard(3.0, 31), "c": _shard(1.0, 11)}  # 10 Hz samples
    w = late_sample_weights(shards, {"a": "collision", "b": "success", "c": "collision"}, 4.0, 1.0)
    assert w.shape == (73,)
    assert np.all(w[:20] == 1.0) and np.all(w[20:31] == 4.0)  # a: t >= 2.0 s, 11 samples
    assert np.all(w[31:62] == 1.0)  # b succeeded
    assert np.all(w[62:] == 4.0)  # c: the whole 1 s flight is within the window


def test_that_bad_late_weights_are_refused(tmp_path):
    for kw in ({"late_weight": 0.5}, {"late_window_s": 0.0}):
        with pytest.raises(ValueError, match="late_weight must be >= 1 and late_window_s > 0"):
            TrainConfig(dataset_dir=tmp_path, out_dir=tmp_path, **kw)


def test_that_the_cosine_schedule_runs_from_lr_to_lr_min_and_none_keeps_lr(tmp_path):
    cfg = TrainConfig(dataset_dir=tmp_path, out_dir=tmp_path, lr=3e-4, lr_min=3e-5)
    n = 101
    lrs = [lr_at_step(cfg, k, n) for k in range(n)]
    assert lrs[0] == pytest.approx(3e-4, rel=1e-12) and lrs[-1] == pytest.approx(3e-5, rel=1e-12)
    assert lrs[50] == pytest.approx(0.5 * (3e-4 + 3e-5), rel=1e-12)  # cos(pi/2) = 0 at the middle step
    assert lrs[25] == pytest.approx(3e-5 + 0.5 * 2.7e-4 * (1 + math.cos(math.pi / 4)), rel=1e-12)
    assert all(a > b for a, b in zip(lrs, lrs[1:]))  # strictly decreasing
    const = TrainConfig(dataset_dir=tmp_path, out_dir=tmp_path, lr=3e-4)
    assert {lr_at_step(const, k, n) for k in range(n)} == {3e-4}


def test_that_an_lr_min_above_lr_is_refused(tmp_path):
    with pytest.raises(ValueError, match=r"lr_min must be in \[0, lr = 0.0003\], got 0.001"):
        TrainConfig(dataset_dir=tmp_path, out_dir=tmp_path, lr=3e-4, lr_min=1e-3)


def test_that_a_metrics_file_from_before_lr_end_keeps_its_rows_and_gains_the_new_column_when_a_resumed_run_appends(tmp_path):
    import pandas as pd

    from policy.train import _append_metrics

    old = tmp_path / "old.csv"
    old.write_text("epoch,train_loss,val_loss\n1,1.5,1.6\n")
    _append_metrics(old, {"epoch": 2, "train_loss": 1.4, "val_loss": 1.55, "lr_end": 3e-5})
    df = pd.read_csv(old)
    assert list(df.columns) == ["epoch", "train_loss", "val_loss", "lr_end"] and df.epoch.tolist() == [1, 2]
    assert df.val_loss.tolist() == [1.6, 1.55]
    assert math.isnan(df.lr_end[0]) and df.lr_end[1] == 3e-5  # the old row is blank in the new column
    _append_metrics(old, {"epoch": 3, "train_loss": 1.3, "val_loss": 1.5, "lr_end": 2e-5})
    assert pd.read_csv(old).epoch.tolist() == [1, 2, 3] and sorted(p.name for p in tmp_path.iterdir()) == ["old.csv"]
    new = tmp_path / "new.csv"
    _append_metrics(new, {"epoch": 1, "lr_end": 3e-4})
    _append_metrics(new, {"epoch": 2, "lr_end": 3e-5})
    assert pd.read_csv(new).to_dict("list") == {"epoch": [1, 2], "lr_end": [3e-4, 3e-5]}
    header_only = tmp_path / "header_only.csv"  # a run stopped before its first epoch ended
    header_only.write_text("epoch,train_loss\n")
    _append_metrics(header_only, {"epoch": 1, "train_loss": 1.2, "lr_end": 3e-4})
    assert pd.read_csv(header_only).to_dict("list") == {"epoch": [1], "train_loss": [1.2], "lr_end": [3e-4]}


def test_that_the_split_is_the_runs_own_and_the_defaults_without_its_info(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "train_info.json").write_text(json.dumps({"train_config": {"seed": "7", "val_fraction": "0.25"}}))
    assert run_split(tmp_path / "run" / "epoch_003.pt") == (7, 0.25)
    assert run_split(tmp_path / "elsewhere.pt") == (0, 0.15)  # policy.train.TrainConfig's
