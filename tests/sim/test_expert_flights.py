"""Closed-loop expert flights through the in-process runner, and the resumable sweep."""
from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from policy.experts import make_policy
from policy.interface import Outcome
from policy.runner import FlightConfig, fly
from policy.sweep import FlightSpec, load_results, run_sweep
from sitl.world import Scene, StaticSpheres, scene_from_spec

STATIC_5_SPEC = "static:2000001"  # a held-out test seed SPS flies at 5 m/s (checked, asserted below)


def test_that_sps_flies_an_empty_course_at_17_m_s_to_success():
    r = fly(make_policy("sps"), Scene(kind="static"), FlightConfig(speed_m_s=17.0))
    assert r.outcome is Outcome.SUCCESS, r.message
    assert r.final_x_m >= 60.0
    # 60 m at up to 17 m/s after a standing start: at least 60/17 s, well inside the timeout
    assert 60.0 / 17.0 < r.nav_time_s < 8.0
    cruise = r.record[r.record.x_m > 40.0]
    assert np.all(np.abs(cruise.vx_m_s - 17.0) < 1.5)
    # nothing to dodge: the largest horizontal acceleration is the launch at the tilt limit,
    # g tan(MPC_TILTMAX_AIR = 60°) = 17.0 m/s²; the vertical part (the pitch-up transient) is smaller
    a_tilt = 9.80665 * math.tan(math.radians(60.0))
    assert abs(r.max_acc_xy_m_s2 - a_tilt) < 0.1 * a_tilt
    assert r.max_acc_z_m_s2 < 0.5 * r.max_acc_xy_m_s2
    assert max(r.max_acc_xy_m_s2, r.max_acc_z_m_s2) <= r.max_acc_m_s2 <= math.hypot(r.max_acc_xy_m_s2, r.max_acc_z_m_s2)


def test_that_sps_flies_a_seeded_static_scene_at_5_m_s_to_success():
    r = fly(make_policy("sps"), scene_from_spec(STATIC_5_SPEC), FlightConfig(speed_m_s=5.0))
    assert r.outcome is Outcome.SUCCESS, (r.outcome, r.final_x_m, r.message)
    assert r.min_clearance_m > 0.0


def test_that_a_flight_into_a_sphere_on_the_line_collides_at_the_right_time():
    radius, cx, speed = 1.0, 30.0, 5.0
    scene = Scene(kind="static", static=StaticSpheres(np.array([[cx, 0.0, -3.0]]), np.array([radius])))
    cfg = FlightConfig(speed_m_s=speed)
    r = fly(make_policy("straight"), scene, cfg)
    assert r.outcome is Outcome.COLLISION
    rec = r.record
    last = rec.iloc[-1]
    assert abs(last.y_m) < 0.05 and abs(-last.z_m - 3.0) < 0.1  # on the line, so the first contact is at its front
    # contact when the vehicle sphere touches the obstacle: x + r_vehicle = cx - radius
    x_hit = cx - radius - cfg.sim.vehicle_radius_m
    t_pred = last.nav_t_s + (x_hit - last.x_m) / last.vx_m_s
    assert abs(last.vx_m_s - speed) < 0.2
    assert abs(r.nav_time_s - t_pred) <= 1.0 / cfg.control_rate_hz
    assert r.final_x_m == pytest.approx(x_hit, abs=0.05)


def test_that_the_same_seed_gives_the_same_outcome_and_flight_record():
    scene = scene_from_spec("mixed:2000003")
    a = fly(make_policy("sps"), scene, FlightConfig(speed_m_s=13.0))
    b = fly(make_policy("sps"), scene_from_spec("mixed:2000003"), FlightConfig(speed_m_s=13.0))
    assert a.outcome == b.outcome and a.nav_time_s == b.nav_time_s
    # plan_time_s is wall-clock time (a benchmark column), so it is the one column that may differ
    cols = [c for c in a.record.columns if c != "plan_time_s"]
    pd.testing.assert_frame_equal(a.record[cols], b.record[cols], check_exact=True)
    assert len(a.record) > 30


class _Stop(Exception):
    pass


def test_that_an_interrupted_sweep_resumes_without_redoing_finished_flights(tmp_path):
    specs = [FlightSpec("straight", f"static:{s}", 17.0, seed=s) for s in (2000000, 2000001, 2000002, 2000003)]
    out = tmp_path / "results.jsonl"
    k = 2
    seen: list[str] = []

    def stop_after_k(r):
        seen.append(r["key"])
        if len(seen) == k:
            raise _Stop

    with pytest.raises(_Stop):
        run_sweep(specs, out, workers=1, progress=False, on_result=stop_after_k)
    assert [r["key"] for r in load_results(out)] == seen
    with out.open("a") as fh:  # a write torn by the interruption is ignored and redone
        fh.write('{"key": "straight[]|static:2000003|17|2000')
    summary = run_sweep(specs, out, workers=2, progress=False, record_dir=tmp_path / "rec")
    assert summary.n_skipped == k and summary.n_run == len(specs) - k
    keys = [r["key"] for r in load_results(out)]
    assert sorted(keys) == sorted(s.key for s in specs) and len(keys) == len(set(keys))
    assert [r["key"] for r in summary.results] == [s.key for s in specs]
    rerun = run_sweep(specs, out, workers=2, progress=False)
    assert rerun.n_run == 0 and rerun.n_skipped == len(specs)
    for r in summary.results[k:]:
        assert r["outcome"] in {o.value for o in Outcome}
        assert pd.read_parquet(r["record"]).shape[0] == r["n_decisions"]
        json.dumps(r)
