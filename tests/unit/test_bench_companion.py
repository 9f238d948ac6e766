"""tools/bench companion's lockstep determinism figure (lockstep_spread_m)."""
from __future__ import annotations

import sys

import numpy as np
import pandas as pd

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))
from bench_companion import lockstep_spread_m  # noqa: E402


def _record(t_s: np.ndarray, dy_m: float = 0.0) -> pd.DataFrame:
    return pd.DataFrame({"t_s": t_s, "x_m": 5.0 * t_s, "y_m": np.sin(t_s) + dy_m, "z_m": -3.0 + 0.0 * t_s})


def test_that_the_lockstep_spread_is_the_largest_distance_at_equal_instants():
    t = np.arange(0.0, 3.0, 1 / 300)
    same = _record(t)
    # a run that repeats a boundary state (the SITL resends while it waits) and starts later
    repeated = pd.concat([_record(t[100:]), _record(t[100:101])]).sort_values("t_s", kind="stable")
    assert lockstep_spread_m([same, repeated]) == 0.0
    shifted = _record(t, dy_m=0.25)
    assert abs(lockstep_spread_m([same, repeated, shifted]) - 0.25) < 1e-12
    assert lockstep_spread_m([same, _record(t + 10.0)]) == float("inf")  # no common instant
