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


def test_that_latency_counts_each_frame_once_and_offboard_frames_for_the_headline():
    from bench_companion import latency_figures, latency_samples

    rows = []
    for k in range(1, 201):  # frames at 30 Hz: 100 in take-off (nav 17), 100 in OFFBOARD (nav 14)
        stamp = k * 100 // 3
        lat_ms = 2.0 if k <= 100 else 6.0 + (k % 10) * 0.1  # OFFBOARD: 6.0 .. 6.9 ms
        nav = 17 if k <= 100 else 14
        rows.append((stamp, stamp * 1000 + lat_ms * 1000, lat_ms, nav))
        rows.append((stamp, stamp * 1000 + 30_000.0, 30.0, nav))  # a keep-alive resend: not counted
    rows.append((0, 5.0, 0.005, 0))  # unstamped (before the first frame): not counted
    lat = pd.DataFrame(rows, columns=["stamp_ms", "arrival_us", "latency_ms", "nav_state"]).sample(frac=1.0, random_state=0)
    f = latency_figures(latency_samples(lat, t_end_us=None))
    assert f["n_setpoints"] == 100 and f["n_setpoints_all"] == 200
    assert abs(f["latency_p50_ms"] - np.percentile([6.0 + (k % 10) * 0.1 for k in range(101, 201)], 50)) < 1e-9
    assert 6.8 <= f["latency_p99_ms"] <= 6.9
    assert f["latency_all_p50_ms"] == np.percentile([2.0] * 100 + [6.0 + (k % 10) * 0.1 for k in range(101, 201)], 50)
    # the flight ended at frame 150: later frames are not counted
    g = latency_figures(latency_samples(lat, t_end_us=150 * 100 // 3 * 1000))
    assert g["n_setpoints"] == 50 and g["n_setpoints_all"] == 150
    # two flights pooled: the figures are those of all their frames
    both = latency_figures(pd.concat([latency_samples(lat, None), latency_samples(lat, 150 * 100 // 3 * 1000)]))
    assert both["n_setpoints"] == 150 and both["n_setpoints_all"] == 350
