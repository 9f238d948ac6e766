"""The plan expert (policy.experts.planned) and the check it shares with the ceiling's search."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from policy.experts import PlannedExpert, make_policy
from policy.experts.ceiling import CeilingConfig, PlanStart, plan
from policy.experts.common import FeasibilityConfig, ObstacleModel
from policy.interface import Outcome
from policy.runner import FlightConfig, fly
from sitl.world import ConstantVelocitySpheres, Scene, StaticSpheres, scene_from_spec


def test_that_the_sampled_check_is_the_scene_query_minimised_along_each_piece():
    # Pieces through a seeded mixed scene (static and moving spheres), each sampled densely with
    # the scene's own query at the instants the piece is flown. The compiled check is the exact
    # minimum over the piece, so it is at most the dense minimum, and at least that minus half
    # the sample spacing (distance is 1-Lipschitz along the piece) and the moving spheres'
    # lattice interpolation error (< 1 cm, policy/experts/README.md).
    scene = scene_from_spec("mixed:2000001")
    model = ObstacleModel(scene, FeasibilityConfig(include_bounds=False))
    rng = np.random.default_rng(0)
    n, dense = 60, 400
    a = np.column_stack([rng.uniform(5, 55, n), rng.uniform(-6, 6, n), -rng.uniform(1.5, 6, n)])
    b = a + rng.normal(0.0, 1.0, (n, 3))
    t_a = rng.uniform(0.0, 8.0, n)
    t_b = t_a + 0.1
    got = model.sampled_clearance(np.stack([a, b], axis=1), np.column_stack([t_a, t_b]))[:, 0]
    f = np.linspace(0.0, 1.0, dense)
    want = np.array([min(scene.clearance_many((a[i] + f[:, None] * (b[i] - a[i]))[j:j + 1], t_a[i] + f[j] * 0.1, 0.15,
                                              include_bounds=False, include_ground=False)[0] for j in range(dense))
                     for i in range(n)])
    half_spacing = 0.5 * np.linalg.norm(b - a, axis=1) / (dense - 1)
    near = want < 2.0  # the broad phase is exact below its 2.5 m pad
    assert near.sum() >= 10
    assert np.all(got[near] <= want[near] + 1e-9 + 0.01)
    assert np.all(got[near] >= want[near] - half_spacing[near] - 0.01)
    assert np.all(got[~near] >= 2.0 - 0.01)
    # the pad the beam search passes: exact below pad − vehicle radius, at least that above it
    pad = 0.8
    low = model.sampled_clearance(np.stack([a, b], axis=1), np.column_stack([t_a, t_b]), pad_m=pad)[:, 0]
    exact = want < pad - 0.15 - 0.02
    assert exact.sum() >= 5
    np.testing.assert_allclose(low[exact], got[exact], atol=1e-12)
    assert np.all(low[~exact] >= np.minimum(want[~exact], pad - 0.15) - half_spacing[~exact] - 0.01)


def test_that_a_search_starts_from_the_given_state_and_traces_back_one_flight():
    start = PlanStart((10.0, 2.0, -4.0), (5.0, 1.0, 0.0))
    scene = scene_from_spec("static:2000003")
    p = plan(scene, CeilingConfig(speed_m_s=9.0, beam=300), start=start, min_clearance_m=0.1)
    assert p.found and p.pos_ned_m[-1, 0] >= 60.0
    np.testing.assert_allclose(p.pos_ned_m[0], start.pos_ned_m)
    np.testing.assert_allclose(p.vel_ned_m_s[0], start.vel_ned_m_s)
    # forward: from 5 m/s at 10 m/s² to 9 m/s in 0.4 s, then constant
    np.testing.assert_allclose(p.vel_ned_m_s[:6, 0], [5.0, 6.0, 7.0, 8.0, 9.0, 9.0])
    # one flight, not states of different branches: each step holds its acceleration, so the
    # position advances by the mean of the two velocities times dt, on every axis
    dt = p.t_s[1] - p.t_s[0]
    np.testing.assert_allclose(np.diff(p.pos_ned_m, axis=0), 0.5 * (p.vel_ned_m_s[1:] + p.vel_ned_m_s[:-1]) * dt,
                               atol=1e-9)
    # and it is clear: the scene's own query at every step and half step keeps more than 0.1 m
    v0 = p.vel_ned_m_s[:-1]
    mid = p.pos_ned_m[:-1] + v0 * dt / 2 + (p.vel_ned_m_s[1:] - v0) * dt / 8  # constant acceleration
    for q in np.concatenate([p.pos_ned_m, mid]):
        assert scene.clearance(q, 0.0, 0.15) > 0.1 - 1e-9
    # faster than v_set at the start: slowed down at the same rate
    fast = plan(Scene(kind="static"), CeilingConfig(speed_m_s=9.0, beam=50), start=PlanStart((0.0, 0.0, -3.0), (11.0, 0, 0)))
    np.testing.assert_allclose(fast.vel_ned_m_s[:4, 0], [11.0, 10.0, 9.0, 9.0])
    # an empty course: of all the clear flights, the one without manoeuvres
    empty = plan(Scene(kind="static"), CeilingConfig(lateral_accel_m_s2=8.0, beam=2000))
    assert empty.found and np.abs(empty.pos_ned_m[:, 1:] - [0.0, -3.0]).max() < 1e-9
    # without vertical moves the start altitude is kept, whatever the start's climb rate
    level = plan(Scene(kind="static"), CeilingConfig(beam=50), vertical=False, start=PlanStart((0.0, 0.0, -3.0), (0, 0, -1.0)))
    np.testing.assert_allclose(level.pos_ned_m[:, 2], -3.0)


def _wall_with_hole(x_m: float, hole: tuple[float, float]) -> StaticSpheres:
    """Spheres of radius 0.6 m every 1 m over the course's whole cross-section at ``x_m`` (no
    0.3 m vehicle passes between two of them), one left out at (y, altitude) = ``hole``."""
    pts = [(x_m, y, -alt) for y in np.arange(-9.5, 10.0, 1.0) for alt in np.arange(0.5, 10.0, 1.0)
           if (y, alt) != hole]
    return StaticSpheres(np.array(pts), np.full(len(pts), 0.6))


def test_that_the_plan_expert_flies_through_the_one_hole_in_a_wall_at_17_m_s():
    # The wall spans the whole course box, so a flight that reaches the goal went through the
    # hole, 2.5 m to the side and 0.5 m below the course altitude.
    scene = Scene(kind="static", static=_wall_with_hole(30.0, (2.5, 2.5)))
    pol = make_policy("plan")
    res = fly(pol, scene, FlightConfig(speed_m_s=17.0))
    assert res.outcome is Outcome.SUCCESS, res.message
    assert pol.plan.found and pol.plans_made == 1
    rec = res.record
    i = int(np.argmin(np.abs(rec["x_m"].to_numpy() - 30.0)))
    # at the wall the vehicle's centre is in the hole: its neighbours' surfaces are 0.4 m from the
    # hole's centre, so the centre of a 0.15 m vehicle is within 0.25 m of it (plus one control
    # period of flight, 17 m/s / 30 Hz · the lateral part ≤ 0.2 m)
    assert abs(rec["y_m"].iloc[i] - 2.5) < 0.45 and abs(-rec["z_m"].iloc[i] - 2.5) < 0.45
    assert fly(make_policy("sps"), scene, FlightConfig(speed_m_s=17.0)).outcome is not Outcome.SUCCESS


def test_that_the_plan_expert_plans_round_a_moving_sphere_where_it_will_be_when_it_gets_there():
    # A straight flight on an empty course gives the plan expert's schedule: the first decision's
    # clock (after the same take-off) and when it passes x = 30 m. A sphere of radius 1 m then
    # crosses the centre line sideways at 6 m/s exactly then, at the course altitude. Planned
    # with the clock of the flight, it is dodged. Planned with the spheres where they are at t = 0
    # (dynamic=False: the crossing sphere is 6 m/s · t away), or with a clock 0.5 s off (3 m, three
    # radii), the plan flies into it.
    straight = fly(make_policy("plan"), Scene(kind="mixed"), FlightConfig(speed_m_s=17.0)).record
    t_hit = float(np.interp(30.0, straight["x_m"], straight["t_s"]))
    far = np.array([1e4, 1e4, 1e4])  # no folding back into the box
    crossing = ConstantVelocitySpheres(np.array([[30.0, -6.0 * t_hit, -3.0]]), np.array([[0.0, 6.0, 0.0]]),
                                       np.array([1.0]), box_min_ned_m=-far, box_max_ned_m=far)
    scene = Scene(kind="mixed", constant_velocity=crossing)
    assert fly(make_policy("straight"), scene, FlightConfig(speed_m_s=17.0)).outcome is Outcome.COLLISION
    moving = fly(make_policy("plan"), scene, FlightConfig(speed_m_s=17.0))
    assert moving.outcome is Outcome.SUCCESS, moving.message
    blind = fly(make_policy("plan", dynamic=False), scene, FlightConfig(speed_m_s=17.0))
    assert blind.outcome is Outcome.COLLISION

    class LateClock(PlannedExpert):  # the plan made as if it were 0.5 s later than it is
        def _make_plan(self, obs):
            return super()._make_plan(dataclasses.replace(obs, t_s=obs.t_s + 0.5))

    assert fly(LateClock(), scene, FlightConfig(speed_m_s=17.0)).outcome is Outcome.COLLISION


def test_that_bad_plan_options_are_named():
    with pytest.raises(ValueError, match="index"):
        make_policy("plan", index="distance")
    with pytest.raises(ValueError, match="replan_s"):
        make_policy("plan", replan_s=0.0)
    with pytest.raises(ValueError, match="no option 'radius_m'"):
        make_policy("plan", radius_m=8.0)
    # tools/evaluate reads "false" as a boolean; "False" stays text, which would be truthy
    with pytest.raises(ValueError, match="'dynamic' must be true or false, got 'False'"):
        make_policy("plan", dynamic="False")
    with pytest.raises(ValueError, match="'relax_horizon' must be true or false"):
        make_policy("sps", relax_horizon="no")
