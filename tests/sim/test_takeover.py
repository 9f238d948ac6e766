"""policy.takeover: a policy that hands over to an expert, with the expert labelling in its shadow."""
from __future__ import annotations

import math

import numpy as np
import pytest

from policy.experts import make_policy
from policy.interface import Outcome
from policy.runner import FlightConfig, fly
from policy.takeover import Takeover, clearance_agreement, heading_agreement
from sitl.world import Scene, StaticSpheres

RADIUS_M, CX_M, SPEED = 1.0, 30.0, 5.0


def _sphere_on_the_line() -> Scene:
    return Scene(kind="static", static=StaticSpheres(np.array([[CX_M, 0.0, -3.0]]), np.array([RADIUS_M])))


def test_that_the_expert_taking_over_before_the_collision_avoids_it_and_labelled_in_the_shadow_before():
    scene, cfg = _sphere_on_the_line(), FlightConfig(speed_m_s=SPEED)
    alone = fly(Takeover(make_policy("straight"), make_policy("sps", preset="student_xy")), scene, cfg)
    assert alone.outcome is Outcome.COLLISION
    t_switch = alone.nav_time_s - 1.5  # 7.5 m before the sphere at 5 m/s
    pol = Takeover(make_policy("straight"), make_policy("sps", preset="student_xy"), t_switch)
    r = fly(pol, scene, cfg)
    assert r.outcome is Outcome.SUCCESS, (r.outcome, r.final_x_m)
    s = pol.flight_summary()
    period = 1.0 / cfg.control_rate_hz
    assert t_switch <= s["switched_at_s"] < t_switch + period + 1e-9
    t = np.array(s["shadow"]["t_s"])
    assert len(t) == int(np.sum(r.record.nav_t_s < t_switch)) and t.max() < t_switch
    rec = r.record[r.record.nav_t_s < t_switch]  # the same flight as alone's up to the switch
    assert np.array_equal(rec.x_m.to_numpy(), alone.record.x_m.to_numpy()[:len(rec)])
    stu, exp = np.array(s["shadow"]["student_xy"]), np.array(s["shadow"]["expert_xy"])
    assert np.allclose(stu, [1.0, 0.0])  # straight ahead, unit length
    assert np.allclose(np.linalg.norm(exp, axis=1), 1.0, atol=1e-4)
    # far from the sphere the expert flies straight too; before the switch it already dodges
    far = rec.x_m.to_numpy() < CX_M - RADIUS_M - 20.0  # student_xy's sphere reaches 8 m ahead
    assert far.sum() > 10 and np.all(np.abs(exp[far, 1]) < 1e-6)
    a = heading_agreement(stu, exp)
    assert a["dodges"] > 0 and a["too_little"] == a["dodges"] and a["follows"] == a["other_side"] == 0
    # the expert's own check of the student's heading: straight at the sphere from the switch
    # (7.5 m before it; student_xy checks 8 m ahead at 5 m/s) touches it; the expert's choice
    # does not; far away both clear
    cs, ce = np.array(s["shadow"]["student_clearance_m"]), np.array(s["shadow"]["expert_clearance_m"])
    assert cs[-1] <= 0.0 < ce[-1]
    assert np.all(cs[far] > 0.5) and np.all(ce[far] > 0.5)
    c = clearance_agreement(cs, ce)
    assert c["n"] == len(t) and c["expert_blocked"] == 0 and c["student_blocked"] == c["student_blocked_expert_clear"] > 0


def test_that_heading_agreement_sorts_each_dodge_by_side_and_size():
    d = math.radians(30.0)
    expert = [[math.cos(d), math.sin(d)]] * 3 + [[math.cos(d), -math.sin(d)], [1.0, 0.0]]
    student = [[math.cos(d), math.sin(d)], [1.0, 0.0], [math.cos(d), -math.sin(d)], [math.sqrt(1 - 0.16), -0.4],
               [1.0, 0.0]]  # follows, too little, other side, follows (0.4 >= 0.5 / 2), not a dodge
    a = heading_agreement(student, expert)
    assert (a["n"], a["dodges"], a["follows"], a["too_little"], a["other_side"]) == (5, 4, 2, 1, 1)
    angles = [0.0, 30.0, 60.0, abs(math.degrees(math.asin(0.4)) - 30.0), 0.0]
    assert a["mean_angle_deg"] == pytest.approx(np.mean(angles), abs=1e-6)
    with pytest.raises(ValueError, match="same shape"):
        heading_agreement(student, expert[:2])


def test_that_a_negative_switch_time_is_refused():
    with pytest.raises(ValueError, match="t_switch_s must be >= 0"):
        Takeover(make_policy("straight"), make_policy("sps"), -1.0)


def test_that_clearance_agreement_counts_blocked_headings_and_skips_missing_ones():
    c = clearance_agreement([-0.2, 0.4, None, 0.0, 1.0], [0.3, -0.1, 0.5, 0.2, 2.0])
    assert (c["n"], c["student_blocked"], c["expert_blocked"], c["student_blocked_expert_clear"]) == (4, 2, 1, 2)
    assert c["student_median_m"] == pytest.approx(0.2) and c["expert_median_m"] == pytest.approx(0.25)
    with pytest.raises(ValueError, match="same length"):
        clearance_agreement([0.1], [0.1, 0.2])
