"""Expert planners: SPS geometry, feasibility, margin relaxation, shared scoring, sweep helpers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from policy.experts import GridExpert, SpsConfig, SpsExpert, make_policy
from policy.experts.common import FeasibilityConfig, relax_and_select, relax_horizon_and_select
from policy.experts.sps import PHI_MAX_DEFAULT, PHI_MAX_LEVEL_DEFAULT, PHI_MAX_PAPER, SPS_PRESETS, THETAS_SPHERES, sps_angles, sps_waypoints
from policy.interface import Observation
from policy.sweep import wilson_interval
from sitl.msgs import VehicleState
from sitl.world import Scene, StaticSpheres

V_SET = 10.0
POS = (10.0, 0.0, -3.0)


def _obs(pos=POS, vel=(V_SET, 0.0, 0.0), t_s=5.0) -> Observation:
    st = VehicleState(int(t_s * 1e6), pos, vel, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    return Observation(t_s, t_s, st, V_SET, 60.0, 3.0)


def _scene(centers, radii) -> Scene:
    return Scene(kind="static", static=StaticSpheres(np.asarray(centers, float).reshape(-1, 3), np.asarray(radii, float)))


@pytest.mark.parametrize("phi_max", [PHI_MAX_PAPER, PHI_MAX_DEFAULT], ids=["paper", "default"])
def test_that_the_32_sps_waypoints_lie_on_the_sphere_at_the_stated_angles(phi_max):
    cfg = SpsConfig(phi_max_rad=phi_max, n_directions=4, n_per_direction=8)  # the paper's sampling
    assert make_policy("sps", preset="paper").cfg.phi_max_rad == PHI_MAX_PAPER == math.pi / 15
    phi, theta = sps_angles(cfg, forest=False)
    assert len(phi) == 32
    wp = sps_waypoints(np.array(POS), V_SET, phi, theta)
    rel = wp - np.array(POS)
    np.testing.assert_allclose(np.linalg.norm(rel, axis=1), V_SET, atol=1e-9)
    # polar angle from the course axis (+x) is phi, 8 evenly spaced in [0, pi/15] per direction
    np.testing.assert_allclose(np.arccos(rel[:, 0] / V_SET), phi, atol=1e-7)
    for th in (-math.pi / 2, 0.0, math.pi / 2, math.pi):
        sel = np.isclose(theta, th)
        assert sel.sum() == 8
        np.testing.assert_allclose(phi[sel], np.linspace(0.0, phi_max, 8), atol=1e-12)
        off = rel[sel][1:]  # phi > 0: azimuth = theta in the (y, z) plane, y = r sin phi cos theta
        np.testing.assert_allclose(off[:, 1], V_SET * np.sin(phi[sel][1:]) * math.cos(th), atol=1e-9)
        np.testing.assert_allclose(off[:, 2], V_SET * np.sin(phi[sel][1:]) * math.sin(th), atol=1e-9)
    # the forest uses left/right only: 16 waypoints, all level
    phi_f, theta_f = sps_angles(cfg, forest=True)
    assert len(phi_f) == 16 and set(np.round(theta_f, 9)) == {0.0, round(math.pi, 9)}
    assert np.allclose(sps_waypoints(np.array(POS), V_SET, phi_f, theta_f)[:, 2], POS[2])


def test_that_the_default_spreads_the_32_waypoints_over_eight_directions_and_keeps_the_level_sampling():
    """Sphere scenes: 8 directions θ = -π/2 + kπ/4 of 4 samples to 0.4 rad (25 distinct waypoints);
    left/right only (the forest, directions="xy"): 8 samples to π/6, the default of sessions 3-20.
    Every preset samples left/right with its own sphere-scene values, as the paper does."""
    cfg = SpsConfig()
    phi, theta = sps_angles(cfg, forest=False)
    assert len(phi) == 32 and len({(round(a, 12), round(b, 12)) for a, b in zip(phi, theta) if a > 0}) == 8 * 3
    np.testing.assert_allclose(np.unique(np.round(theta, 12)), np.round(-math.pi / 2 + np.arange(8) * math.pi / 4, 12))
    for th in np.unique(theta):
        np.testing.assert_allclose(phi[theta == th], np.linspace(0.0, 0.4, 4), atol=1e-15)
    phi_f, theta_f = sps_angles(cfg, forest=True)
    np.testing.assert_allclose(phi_f, np.tile(np.linspace(0.0, math.pi / 6, 8), 2), atol=1e-15)
    np.testing.assert_array_equal(sps_angles(SpsConfig(directions="xy"), forest=False)[0], phi_f)
    assert set(np.round(theta_f, 9)) == {0.0, round(math.pi, 9)}
    for name in SPS_PRESETS:
        p = make_policy("sps", preset=name).cfg
        np.testing.assert_array_equal(sps_angles(p, forest=True)[0], np.tile(np.linspace(0.0, p.phi_max_rad, p.n_per_direction), 2))
    own = make_policy("sps", level_n_per_direction=None, level_phi_max_rad=None).cfg
    np.testing.assert_array_equal(sps_angles(own, forest=True)[0], np.tile(np.linspace(0.0, 0.4, 4), 2))
    for bad in (dict(level_n_per_direction=0), dict(level_n_per_direction=2.0), dict(level_phi_max_rad=math.pi / 2)):
        with pytest.raises(ValueError, match="level_n_per_direction"):
            SpsConfig(**bad)
    for bad in (dict(n_per_direction=None), dict(phi_max_rad=None), dict(n_per_direction=4.0)):  # only the level pair may be None
        with pytest.raises(ValueError, match="^n_per_direction"):
            SpsConfig(**bad)


def test_that_eight_principal_directions_add_the_diagonals_at_the_same_polar_angles():
    cfg = SPS_PRESETS["dense"]
    pol = make_policy("sps", preset="dense")
    assert (pol.cfg.n_directions, pol.cfg.n_per_direction, pol.cfg.phi_max_rad) == (8, 12, 0.3) == (
        cfg["n_directions"], cfg["n_per_direction"], cfg["phi_max_rad"])
    phi, theta = sps_angles(pol.cfg, forest=False)
    assert len(phi) == 96
    np.testing.assert_allclose(np.unique(np.round(theta, 12)), np.round(-math.pi / 2 + np.arange(8) * math.pi / 4, 12))
    wp = sps_waypoints(np.array(POS), V_SET, phi, theta)
    rel = wp - np.array(POS)
    np.testing.assert_allclose(np.arccos(rel[:, 0] / V_SET), phi, atol=1e-7)
    diag = np.isclose(theta, math.pi / 4)  # down-right in NED: y and z both r sin φ / √2
    np.testing.assert_allclose(rel[diag, 1], rel[diag, 2], atol=1e-9)
    np.testing.assert_allclose(rel[diag, 1], V_SET * np.sin(np.linspace(0.0, 0.3, 12)) / math.sqrt(2), atol=1e-9)
    # four directions are the paper's, and the forest keeps left/right whatever n_directions is
    four = SpsConfig(n_directions=4, n_per_direction=8)
    assert sps_angles(four, False)[1][::8].tolist() == list(THETAS_SPHERES)  # the paper's, bit for bit
    np.testing.assert_array_equal(np.unique(sps_angles(four, False)[1]), np.sort(THETAS_SPHERES))
    assert set(np.round(sps_angles(pol.cfg, forest=True)[1], 9)) == {0.0, round(math.pi, 9)}
    for bad in (2, 6, 8.0):
        with pytest.raises(ValueError, match="n_directions"):
            SpsConfig(n_directions=bad)
    for bad in (0.0, math.inf):
        with pytest.raises(ValueError, match="radius_time_s"):
            SpsConfig(radius_time_s=bad)


def test_that_a_sphere_on_the_straight_path_blocks_the_straight_candidates_and_the_choice_clears_it():
    centre, radius = np.array([18.0, 0.0, -3.0]), 0.4  # 8 m ahead on the course line
    pol = SpsExpert(SpsConfig(feasibility=FeasibilityConfig(path_model="segment")))
    pol.reset(_scene(centre, [radius]), V_SET)
    cmd = pol.act(_obs())
    ev = pol.last
    rel = ev.waypoints_ned_m - np.array(POS)
    straight = np.isclose(np.linalg.norm(rel[:, 1:], axis=1), 0.0)
    assert straight.sum() == pol.cfg.n_directions == 8  # φ = 0 starts every direction
    margin = pol.feas.d_safety_m
    # the chord passes through the centre: clearance = -(radius + vehicle radius); the squared
    # distance (|c - a|² ~ 1e2 m² cancelling to 0) carries ~1e-13 m² of rounding: ~3e-7 m after sqrt
    np.testing.assert_allclose(ev.clearance_m[straight], -(radius + 0.15), atol=1e-6)
    assert not np.any(ev.clearance_m[straight] > margin)
    assert ev.relax_steps == 0 and ev.clearance_m[ev.index] > margin
    d = np.asarray(cmd.vel_ned_m_s)
    assert math.isclose(np.linalg.norm(d), V_SET, rel_tol=1e-9)
    # the chosen chord, checked independently: closest approach to the centre > r + vehicle + margin
    u = d / np.linalg.norm(d)
    s = np.clip(np.dot(centre - np.array(POS), u), 0.0, V_SET)
    closest = np.linalg.norm(np.array(POS) + s * u - centre)
    assert closest > radius + 0.15 + margin


def test_that_with_every_candidate_blocked_the_margin_relaxes_in_0_2_m_steps():
    clear = np.array([-0.35, -0.9, -0.05, -2.0])
    score = np.array([3.0, 5.0, 1.0, 9.0])
    cfg = FeasibilityConfig(d_safety_m=0.5)
    idx, margin, steps = relax_and_select(clear, score, cfg)
    # 0.5, 0.3, 0.1, -0.1 fail for max clearance -0.05; -0.1 is the first that admits it
    assert steps == 3 and math.isclose(margin, 0.5 - 3 * 0.2, abs_tol=1e-12) and idx == 2
    idx, margin, steps = relax_and_select(clear, score, FeasibilityConfig(d_safety_m=0.5, relax_step_m=0.2))
    clear2 = np.array([-0.35, -0.36])
    idx, margin, steps = relax_and_select(clear2, np.array([0.0, 1.0]), cfg)  # -0.5 admits both: best score
    assert steps == 5 and math.isclose(margin, -0.5, abs_tol=1e-12) and idx == 1
    # a whole wall of spheres across the course: the expert relaxes and still commands v_set
    # (the paper's rule: the margin over the whole path, no horizon relaxation)
    ys, zs = np.meshgrid(np.arange(-10, 10.5, 1.0), np.arange(0.0, 10.5, 1.0))
    wall = np.column_stack([np.full(ys.size, 14.0), ys.ravel(), -zs.ravel()])
    pol = SpsExpert(SpsConfig(feasibility=FeasibilityConfig(relax_horizon=False)))
    pol.reset(_scene(wall, np.full(len(wall), 0.8)), V_SET)
    cmd = pol.act(_obs())
    ev = pol.last
    assert ev.clearance_m.max() <= pol.feas.d_safety_m and ev.relax_steps >= 1
    expect = pol.feas.d_safety_m - 0.2 * ev.relax_steps
    assert math.isclose(ev.margin_m, expect, abs_tol=1e-12)
    assert ev.clearance_m.max() > ev.margin_m and not np.any(ev.clearance_m > ev.margin_m + 0.2)
    assert math.isclose(np.linalg.norm(cmd.vel_ned_m_s), V_SET, rel_tol=1e-9)


def test_that_when_every_path_is_blocked_the_horizon_relaxation_prefers_the_later_obstacle():
    # Candidate 0 is blocked right away but the least over its whole path; candidate 1 is clear
    # for four of six pieces, then deep in an obstacle; candidate 2 for two pieces. The paper's
    # rule (margin over the whole path) takes 0; the horizon rule judges the first 4 pieces.
    pieces = np.array([[-0.3, -0.3, 0.8, 0.8, 0.8, 0.8],
                       [1.0, 1.0, 0.9, 0.6, -0.9, -0.9],
                       [1.0, 0.7, -1.0, 1.0, 1.0, 1.0]])
    score = np.zeros(3)
    seen = []

    def score_of(clear):
        seen.append(clear.copy())
        return np.zeros(len(clear))

    paper = FeasibilityConfig(relax_horizon=False)
    assert relax_and_select(pieces.min(axis=1), score, paper)[0] == 0
    idx, margin, steps, k = relax_horizon_and_select(pieces, score, score_of, FeasibilityConfig())
    assert (idx, k) == (1, 4) and math.isclose(margin, 0.5, abs_tol=1e-12) and steps == 0
    np.testing.assert_array_equal(seen[0], [-0.3, 0.6, -1.0])  # rescored on the 4-piece horizon
    # a candidate clear over the whole path: the paper's rule unchanged, whole horizon
    clear_path = np.vstack([pieces, np.full(6, 0.2)])
    idx, margin, steps, k = relax_horizon_and_select(clear_path, np.zeros(4), score_of, FeasibilityConfig())
    assert (idx, k, steps) == (3, 6, 2) and math.isclose(margin, 0.1, abs_tol=1e-12)
    # nobody keeps the margin even over the first piece: judged over one piece
    idx, _, _, k = relax_horizon_and_select(np.full((2, 6), -0.5) - np.array([[0.0], [0.1]]), np.zeros(2),
                                            score_of, FeasibilityConfig())
    assert (idx, k) == (0, 1)


def test_that_grid_and_sps_score_the_same_candidate_identically():
    rng = np.random.default_rng(7)
    centers = np.column_stack([rng.uniform(12, 30, 40), rng.uniform(-6, 6, 40), -rng.uniform(0.5, 8, 40)])
    scene = _scene(centers, rng.uniform(0.1, 1.2, 40))
    sps, grid = SpsExpert(), GridExpert()
    sps.reset(scene, V_SET)
    grid.reset(scene, V_SET)
    obs = _obs(vel=(8.0, 1.0, -0.5))
    sps.act(obs)
    grid.act(obs)
    # the same waypoints through both experts' evaluation: one grid cell, all SPS waypoints
    probe = np.vstack([sps.last.waypoints_ned_m, grid.last.waypoints_ned_m[[0, 77, 136, 255]]])
    a, b = sps.evaluate(obs, probe), grid.evaluate(obs, probe)
    np.testing.assert_array_equal(a.clearance_m, b.clearance_m)
    np.testing.assert_array_equal(a.score, b.score)
    np.testing.assert_array_equal(sps.last.score, a.score[:32])
    assert len(grid.last.waypoints_ned_m) == 256


def test_that_the_registry_builds_policies_by_name_and_refuses_unknown_options():
    p = make_policy("sps", directions="xy", d_safety_m=0.3, w_goal=0.1)
    assert p.cfg.directions == "xy" and p.cfg.feasibility.d_safety_m == 0.3 and p.cfg.score.w_goal == 0.1
    assert make_policy("grid").cfg.n == 16 and make_policy("vitfly", seed=3).seed == 3
    with pytest.raises(ValueError, match="no option"):
        make_policy("sps", nonsense=1)
    # the paper-literal preset: every deviation flag at its paper value; keywords override it
    paper = make_policy("sps", preset="paper")
    assert paper.cfg.phi_max_rad == math.pi / 15 and paper.cfg.axis == "course" and paper.cfg.radius_m is None
    f = paper.cfg.feasibility
    assert f.lookahead_min_m == 0.0 and f.lookahead_time_s == 0.0 and f.lookahead_max_m == math.inf
    assert f.trapped_speed_factor == 1.0 and set(SPS_PRESETS) == {"paper", "student_xy", "dense"}
    assert (paper.cfg.radius_time_s, paper.cfg.radius_min_m, paper.cfg.n_directions) == (1.0, 0.0, 4)
    # the student's labeller: left/right at the course altitude, a wider cone
    xy = make_policy("sps", preset="student_xy")
    assert (xy.cfg.directions, xy.cfg.phi_max_rad, xy.cfg.n_per_direction, xy.cfg.radius_time_s) == ("xy", 1.3, 12, 1.0)
    assert make_policy("sps", preset="paper", phi_max_rad=0.3).cfg.phi_max_rad == 0.3
    default = make_policy("sps").cfg
    assert (default.phi_max_rad, default.n_directions, default.n_per_direction) == (PHI_MAX_DEFAULT, 8, 4) and PHI_MAX_DEFAULT == 0.4
    assert (default.level_phi_max_rad, default.level_n_per_direction) == (PHI_MAX_LEVEL_DEFAULT, 8) and PHI_MAX_LEVEL_DEFAULT == math.pi / 6
    with pytest.raises(ValueError, match="preset"):
        make_policy("sps", preset="fast")
    with pytest.raises(ValueError, match="unknown policy"):
        make_policy("astar")
    with pytest.raises(ValueError, match="directions"):
        SpsConfig(directions="diagonal")


def test_that_xy_directions_hold_the_course_altitude():
    pol = make_policy("sps", directions="xy")
    pol.reset(_scene([[16.0, 0.0, -3.0]], [0.8]), V_SET)
    cmd = pol.act(_obs())
    assert math.isnan(cmd.vel_ned_m_s[2]) and cmd.hold_alt_m == 3.0
    assert math.isclose(math.hypot(*cmd.vel_ned_m_s[:2]), V_SET, rel_tol=1e-9)


def test_that_dynamic_obstacles_are_predicted_along_the_path():
    from sitl.world import ConstantVelocitySpheres

    # a sphere 10 m ahead moving across the course at 5 m/s: now 5 m to the side, on the line in 1 s
    cv = ConstantVelocitySpheres(np.array([[20.0, -5.0, -3.0]]), np.array([[0.0, 5.0, 0.0]]), np.array([0.5]))
    scene = Scene(kind="mixed", constant_velocity=cv)
    pol = SpsExpert(SpsConfig(feasibility=FeasibilityConfig(path_model="segment")))
    pol.reset(scene, V_SET)
    ev = pol.evaluate(_obs(pos=(10.0, 0.0, -3.0), t_s=0.0), np.array([[20.0, 0.0, -3.0]]))
    assert ev.clearance_m[0] < 0.0  # they meet at (20, 0) at t = 1 s
    static_view = pol.model.dynamic_centers(np.array([0.0]))[0, 0]
    assert np.linalg.norm(static_view - np.array([20.0, -5.0, -3.0])) < 1e-9  # now it is 5 m away


def test_that_the_wilson_interval_matches_the_closed_form():
    lo, hi = wilson_interval(45, 50)
    assert math.isclose(lo, 0.7864, abs_tol=1e-3) and math.isclose(hi, 0.9565, abs_tol=1e-3)
    assert wilson_interval(0, 10)[0] == 0.0 and math.isclose(wilson_interval(10, 10)[1], 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_that_the_look_ahead_flag_checks_past_the_sphere_and_leaves_the_grid_unchanged():
    # a sphere 8 m ahead, outside the 5 m waypoint sphere of v_set = 5 m/s
    scene = _scene([[18.0, 0.0, -3.0]], [0.4])
    obs = Observation(5.0, 5.0, VehicleState(5_000_000, POS, (5.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                      5.0, 60.0, 3.0)
    short = make_policy("sps", path_model="segment", radius_min_m=0.0, radius_time_s=1.0)
    far = make_policy("sps", path_model="segment", radius_min_m=0.0, radius_time_s=1.0, lookahead_min_m=10.0)
    for p in (short, far):
        p.reset(scene, 5.0)
        p.act(obs)
    straight = np.isclose(np.linalg.norm((short.last.waypoints_ned_m - np.array(POS))[:, 1:], axis=1), 0.0)
    assert np.all(short.last.clearance_m[straight] > 2.0)  # the 5 m chord ends 2.6 m before the surface
    np.testing.assert_allclose(far.last.clearance_m[straight], -(0.4 + 0.15), atol=1e-6)  # checked to 10 m
    np.testing.assert_array_equal(short.last.waypoints_ned_m, far.last.waypoints_ned_m)  # same waypoints
    # every grid waypoint is >= 8 m away, so an 8 m minimum look-ahead changes nothing for the grid
    g0, g8 = GridExpert(), make_policy("grid", lookahead_min_m=8.0)
    for g in (g0, g8):
        g.reset(scene, 5.0)
        g.act(obs)
    np.testing.assert_array_equal(g0.last.clearance_m, g8.last.clearance_m)


@pytest.mark.parametrize("v_set, preset, radius", [(3.0, None, 8.0), (5.0, None, 12.5), (17.0, None, 42.5),
                                                   (5.0, "paper", 5.0), (17.0, "paper", 17.0)])
def test_that_the_waypoint_sphere_is_2_5_s_of_flight_with_an_8_m_floor_by_default_and_v_set_in_the_paper_preset(
        v_set, preset, radius):
    pol = make_policy("sps", **({"preset": preset} if preset else {}))
    pol.reset(_scene([[50.0, 9.0, -9.0]], [0.1]), v_set)
    obs = Observation(5.0, 5.0, VehicleState(5_000_000, POS, (v_set, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                      v_set, 60.0, 3.0)
    pol.act(obs)
    np.testing.assert_allclose(np.linalg.norm(pol.last.waypoints_ned_m - np.array(POS), axis=1), radius, atol=1e-9)


@pytest.mark.parametrize("kernels", ["numba", "numpy"])
def test_that_the_continuity_term_keeps_the_previous_side_of_a_symmetric_dodge(kernels):
    """A sphere on the course line, the vehicle on it: the left and right dodges score alike
    (mirror images). With ScoreConfig.w_continuity the previous decision's side wins, by
    w_continuity · (s_cont(same side) − s_cont(other side)); at 0 (the paper) the scores are
    unchanged by the previous direction."""
    centre = np.array([18.0, 0.0, -3.0])
    for w in (0.0, 0.3):
        pol = make_policy("sps", directions="xy", w_continuity=w, kernels=kernels)
        chosen_y = []
        for side in (1.0, -1.0):
            pol.reset(_scene(centre, [0.8]), V_SET)
            prev = pol.prev_dir = np.array([math.cos(0.4), side * math.sin(0.4), 0.0])
            cmd = pol.act(_obs())
            ev = pol.last
            rel = ev.waypoints_ned_m - np.array(POS)
            chosen_y.append(cmd.vel_ned_m_s[1])
            left, right = rel[:, 1] < -1e-6, rel[:, 1] > 1e-6
            # mirror pairs: sorted by |y| the two sides' scores differ by the continuity term only
            order_l, order_r = np.argsort(-rel[left, 1]), np.argsort(rel[right, 1])
            diff = ev.score[right][order_r] - ev.score[left][order_l]
            s_r = 0.5 * (1 + rel[right][order_r] @ prev / np.linalg.norm(rel[right][order_r], axis=1))
            s_l = 0.5 * (1 + rel[left][order_l] @ prev / np.linalg.norm(rel[left][order_l], axis=1))
            np.testing.assert_allclose(diff, w * (s_r - s_l), atol=1e-9)
        if w > 0:
            assert chosen_y[0] > 0.5 and chosen_y[1] < -0.5  # the side of the previous decision
        # the chosen direction is kept for the next decision
        d = np.asarray(cmd.vel_ned_m_s[:2]) / np.linalg.norm(cmd.vel_ned_m_s[:2])
        np.testing.assert_allclose(pol.prev_dir[:2], d, atol=1e-9)


@pytest.mark.parametrize("kernels", ["numba", "numpy"])
def test_that_velocity_continuity_scores_against_the_measured_velocity_not_the_previous_decision(kernels):
    """continuity_ref="velocity": d_prev is the measured velocity's unit direction, whatever the
    previous decision was (set to the other side here). The scores are those of the previous-
    decision rule given that direction, and differ from the paper's (w_continuity = 0) by
    w · s_cont(velocity) exactly. Hovering (under 0.5 m/s horizontally) s_cont is 0.5 for all."""
    centre = np.array([18.0, 0.0, -3.0])
    w = 0.3
    for side in (1.0, -1.0):
        vel = (V_SET * math.cos(0.2), side * V_SET * math.sin(0.2), 0.0)
        u = np.asarray(vel) / np.linalg.norm(vel)
        scores = {}
        for name, kw, prev in (("velocity", {"w_continuity": w, "continuity_ref": "velocity"}, -u),
                               ("previous", {"w_continuity": w}, u), ("paper", {}, u)):
            pol = make_policy("sps", directions="xy", kernels=kernels, **kw)
            pol.reset(_scene(centre, [0.8]), V_SET)
            pol.prev_dir = prev.copy()
            pol.act(_obs(vel=vel))
            scores[name] = pol.last.score
        rel = pol.last.waypoints_ned_m - np.array(POS)
        s_cont = 0.5 * (1 + rel @ u / np.linalg.norm(rel, axis=1))
        np.testing.assert_allclose(scores["velocity"], scores["previous"], atol=1e-12)
        again = make_policy("sps", directions="xy", w_continuity=w, continuity_ref="velocity", kernels=kernels)
        again.reset(_scene(centre, [0.8]), V_SET)
        again.prev_dir = -u
        np.testing.assert_allclose(again.evaluate(_obs(vel=vel), pol.last.waypoints_ned_m).score, scores["velocity"],
                                   atol=1e-12)  # evaluate() scores as act() does
        np.testing.assert_array_equal(again.prev_dir, -u)  # and leaves the last decision's direction alone
        np.testing.assert_allclose(scores["velocity"] - scores["paper"], w * s_cont, atol=1e-9)
    hover = {}
    for name, kw in (("velocity", {"w_continuity": w, "continuity_ref": "velocity"}), ("paper", {})):
        pol = make_policy("sps", directions="xy", kernels=kernels, **kw)
        pol.reset(_scene(centre, [0.8]), V_SET)
        pol.prev_dir = np.array([math.cos(0.4), math.sin(0.4), 0.0])
        pol.act(_obs(vel=(0.3, 0.3, 0.0)))  # 0.42 m/s
        hover[name] = pol.last.score
    np.testing.assert_allclose(hover["velocity"] - hover["paper"], w * 0.5, atol=1e-9)
    with pytest.raises(ValueError, match="continuity_ref"):
        make_policy("sps", continuity_ref="heading")


@pytest.mark.parametrize("kw, v_set, dist", [({}, 17.0, 8.0), ({"plane_time_s": 2.5}, 17.0, 42.5),
                                             ({"plane_time_s": 2.5}, 5.0, 12.5), ({"plane_dist_m": None}, 9.0, 9.0)])
def test_that_the_grid_plane_is_8_m_ahead_or_v_set_times_plane_time_s(kw, v_set, dist):
    grid = make_policy("grid", **kw)
    grid.reset(_scene([[50.0, 9.0, -9.0]], [0.1]), v_set)
    obs = Observation(5.0, 5.0, VehicleState(5_000_000, POS, (v_set, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                      v_set, 60.0, 3.0)
    grid.act(obs)
    rel = grid.last.waypoints_ned_m - np.array(POS)
    np.testing.assert_allclose(rel[:, 0], dist, atol=1e-9)  # the plane, perpendicular to +x
    np.testing.assert_allclose([rel[:, 1].min(), rel[:, 1].max()], [-8.0, 8.0], atol=1e-9)  # its extent is fixed
    with pytest.raises(ValueError, match="plane_time_s"):
        make_policy("grid", plane_time_s=-1.0)
