"""policy.train's late-sample weighting: the last seconds of flights that ended in a collision."""
from __future__ import annotations

import numpy as np
import pytest

from policy.train import TrainConfig, late_sample_weights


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
