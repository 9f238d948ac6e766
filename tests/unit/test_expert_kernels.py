"""The experts' compiled clearance kernels against the numpy reference, and the dead-end check."""
from __future__ import annotations

import math

import numpy as np
import pytest

from policy.experts import SpsConfig, SpsExpert, make_policy
from policy.experts.common import _BROAD_PAD_M, FeasibilityConfig, ObstacleModel
from policy.interface import Observation
from sitl.msgs import VehicleState
from sitl.world import Scene, StaticSpheres, scene_from_spec

# The compiled kernels skip obstacles whose surface is farther than the broad-phase pad from a
# piece, so below the pad (minus the vehicle radius) they must equal the reference; above it
# they may only report a larger clearance than the pad (the score saturates at 2 m < pad).
_EXACT_BELOW_M = _BROAD_PAD_M - FeasibilityConfig().vehicle_radius_m
# the numpy reference expands |c - a|² - 2 t (c - a)·u + t², which cancels ~1e2 m² to the
# squared distance: ~1e-13 m² of rounding, ~3e-7 m after the square root at contact
_ATOL_M = 1e-6


def _candidates(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    yaw, pitch = rng.uniform(-0.8, 0.8, n), rng.uniform(-0.4, 0.4, n)
    d = np.stack([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)], axis=1)
    return d, rng.uniform(3.0, 17.0, n)


def _compare(ref: np.ndarray, fast: np.ndarray) -> None:
    exact = ref < _EXACT_BELOW_M
    assert exact.sum() > 0.2 * ref.size  # the draw really exercises the near field
    np.testing.assert_allclose(fast[exact], ref[exact], atol=_ATOL_M, rtol=0)
    assert np.all(fast[~exact] >= _EXACT_BELOW_M - _ATOL_M)


@pytest.mark.parametrize("spec", ["static:2000011", "mixed:2000012", "forest:2000013"])
@pytest.mark.parametrize("path_model, a_max", [("response", math.inf), ("response", 15.0), ("segment", math.inf)],
                         ids=["response", "response-accel-limited", "segment"])
def test_that_the_compiled_clearance_equals_the_numpy_reference(spec, path_model, a_max):
    scene = scene_from_spec(spec)
    kw = dict(path_model=path_model, response_accel_max_m_s2=a_max)
    if math.isfinite(a_max):  # the fitted model, with the controller's vertical clamp too
        kw.update(response_vz_up_max_m_s=3.0, response_vz_down_max_m_s=2.0)
    ref = ObstacleModel(scene, FeasibilityConfig(kernels="numpy", **kw))
    fast = ObstacleModel(scene, FeasibilityConfig(kernels="numba", **kw))
    rng = np.random.default_rng(7)
    for _ in range(12):
        p = np.array([rng.uniform(0.0, 50.0), rng.uniform(-8.0, 8.0), -rng.uniform(1.0, 9.0)])
        v0 = np.array([rng.uniform(3.0, 17.0), rng.uniform(-3.0, 3.0), rng.uniform(-1.0, 1.0)])
        d, length = _candidates(rng, 40)
        t_s, speed = rng.uniform(0.0, 20.0), rng.uniform(4.0, 17.0)
        _compare(ref.piece_clearance(p, v0, d, length, t_s, speed), fast.piece_clearance(p, v0, d, length, t_s, speed))


def _compare_sphere_paths(spec: str, seed: int, lengths) -> None:
    """Paths of one length pattern (``lengths(rng, n)``, e.g. one waypoint sphere) through a
    mixed scene's moving spheres, numba against the numpy reference that skips nothing."""
    scene = scene_from_spec(spec)
    ref = ObstacleModel(scene, FeasibilityConfig(kernels="numpy"))
    fast = ObstacleModel(scene, FeasibilityConfig(kernels="numba"))
    rng = np.random.default_rng(seed)
    for _ in range(12):
        p = np.array([rng.uniform(15.0, 45.0), rng.uniform(-6.0, 6.0), -rng.uniform(1.0, 9.0)])
        v0 = np.array([rng.uniform(5.0, 17.0), rng.uniform(-3.0, 3.0), rng.uniform(-1.0, 1.0)])
        d, _ = _candidates(rng, 41)
        length = lengths(rng, len(d))
        t_s, speed = rng.uniform(0.0, 20.0), rng.uniform(5.0, 17.0)
        _compare(ref.piece_clearance(p, v0, d, length, t_s, speed), fast.piece_clearance(p, v0, d, length, t_s, speed))


@pytest.mark.parametrize("spec", ["mixed:2000012", "mixed:2000016"])
def test_that_moving_spheres_skipped_per_candidate_leave_same_time_paths_as_the_reference(spec):
    """SPS's paths all have the same sample times (one sphere), so the moving spheres' centres
    are cached across candidates while far candidates skip a sphere by its swept box, and far
    pieces by their own (kernels.dynamic_min): exact below the pad, against the reference."""
    _compare_sphere_paths(spec, 11, lambda rng, n: np.full(n, rng.uniform(10.0, 42.5)))


def _one_ulp_apart(rng: np.random.Generator, n: int) -> np.ndarray:
    r = rng.uniform(10.0, 42.5)
    length = np.where(np.arange(n) % 2 == 0, r, np.nextafter(r, np.inf))
    length[::7] = r + 3.0
    return length


@pytest.mark.parametrize("spec", ["mixed:2000012", "mixed:2000016"])
def test_that_paths_whose_times_differ_by_rounding_get_their_own_moving_sphere_centres(spec):
    """SPS's waypoint distances |p + offset − p| differ in the last bit, so its paths' sample
    times fall into a few groups that are equal only within each: kernels.dynamic_min groups
    the candidates by their exact times and interpolates each sphere once per group. Lengths
    alternating one ulp apart, with a third, distinct length interleaved, against the numpy
    reference (an ulp moves a centre by ~1e-15 m, below the tolerance: the distinct length is
    what a wrong grouping would show in; the next test isolates it)."""
    _compare_sphere_paths(spec, 12, _one_ulp_apart)


def test_that_candidates_sharing_only_their_last_sample_time_do_not_share_sphere_centres():
    """kernels.dynamic_min groups candidates by their sample times, sorted by the last one and
    compared row by row. Two candidates on the same straight path with the same end time but
    different times in between meet a fast sphere at different places: each must get what it
    gets when checked alone."""
    from policy.experts import kernels

    K, J = 8, 4
    lat = np.array([[[20.0, -6.0 + 3.0 * k, -3.0]] for k in range(K)])  # (K, 1, 3): crossing at 3 m per step
    r = np.array([0.5])
    xs = np.linspace(10.0, 30.0, J + 1)
    path = np.stack([xs, np.zeros(J + 1), np.full(J + 1, -3.0)], axis=1)
    pos = np.stack([path, path])
    lattice_x = np.array([[0.0, 1.0, 2.0, 3.0, 4.0], [0.0, 0.5, 1.5, 3.5, 4.0]])
    cmin, cmax = lat.min(axis=0), lat.max(axis=0)
    both = np.full((2, J), 99.0)
    kernels.dynamic_min(pos, lattice_x, lat, r, np.array([0]), both, cmin, cmax, 1e3)
    for c in range(2):
        alone = np.full((1, J), 99.0)
        kernels.dynamic_min(pos[c:c + 1], lattice_x[c:c + 1], lat, r, np.array([0]), alone, cmin, cmax, 1e3)
        np.testing.assert_array_equal(both[c], alone[0])
    assert np.abs(both[0] - both[1]).max() > 0.5  # the two timings really meet the sphere differently


def test_that_a_candidate_beyond_pad_plus_radius_of_a_moving_spheres_swept_box_skips_it():
    """kernels.dynamic_min on three straight paths past one sphere (radius 1 m, drifting +x at
    1 m per lattice step from x = 20 m) with the pad at 2 m. The path through it and the one
    passing 2.5 m from its centre (box 2.5 m < pad + radius = 3 m) get the exact closest
    approach; the path 10 m to the side is beyond pad + radius, so its row is never written and
    keeps its sentinel, where checking it would have given 9 m."""
    from policy.experts import kernels

    K, J = 6, 4
    lat = np.array([[[20.0 + k, 0.0, -3.0]] for k in range(K)])  # (K, 1, 3)
    r, pad = np.array([1.0]), 2.0
    xs = np.linspace(10.0, 30.0, J + 1)
    pos = np.stack([np.stack([xs, np.full(J + 1, y), np.full(J + 1, -3.0)], axis=1) for y in (0.0, 2.5, 10.0)])
    lattice_x = np.tile(np.linspace(0.0, 4.0, J + 1), (3, 1))  # x 10 .. 30 m over steps 0 .. 4
    out = np.full((3, J), 99.0)
    cmin, cmax = lat[0].copy(), lat[K - 1].copy()  # swept box over every row read (0 .. 5)
    kernels.dynamic_min(pos, lattice_x, lat, r, np.array([0]), out, cmin, cmax, pad)
    # the sphere at 20 + k m, the vehicle at 10 + 5 k m: level at k = 2.5, inside piece 2 (k = 2 .. 3)
    assert out[0, 2] == pytest.approx(-1.0, abs=1e-12)
    assert out[0, 1] == pytest.approx(2.0 - 1.0, abs=1e-12)  # at k = 2: 2 m apart
    assert out[1, 2] == pytest.approx(2.5 - 1.0, abs=1e-12)
    np.testing.assert_array_equal(out[2], 99.0)  # skipped: untouched
    ref = np.full((1, J), 99.0)
    kernels.dynamic_min(pos[2:], lattice_x[2:], lat, r, np.array([0]), ref, cmin, cmax, pad=1e3)  # no skip
    assert ref.min() == pytest.approx(10.0 - 1.0, abs=1e-12)


@pytest.mark.parametrize("spec", ["mixed:2000014", "forest:2000015"])
def test_that_per_candidate_starts_and_times_match_the_reference(spec):
    """The dead-end check's continuations start at each candidate's own point, velocity and time."""
    scene = scene_from_spec(spec)
    ref = ObstacleModel(scene, FeasibilityConfig(kernels="numpy"))
    fast = ObstacleModel(scene, FeasibilityConfig(kernels="numba"))
    rng = np.random.default_rng(8)
    n = 60
    p = np.stack([rng.uniform(10.0, 50.0, n), rng.uniform(-8.0, 8.0, n), -rng.uniform(1.0, 9.0, n)], axis=1)
    v0 = np.stack([rng.uniform(3.0, 17.0, n), rng.uniform(-3.0, 3.0, n), rng.uniform(-1.0, 1.0, n)], axis=1)
    d, length = _candidates(rng, n)
    t_s = rng.uniform(0.0, 20.0, n)
    _compare(ref.piece_clearance(p, v0, d, length, t_s, 12.0, samples=3),
             fast.piece_clearance(p, v0, d, length, t_s, 12.0, samples=3))
    # and one start per candidate is the same as flying each candidate alone
    for i in (0, 17, 42):
        one = ref.piece_clearance(p[i], v0[i], d[i:i + 1], length[i:i + 1], float(t_s[i]), 12.0, samples=3)
        np.testing.assert_allclose(ref.piece_clearance(p, v0, d, length, t_s, 12.0, samples=3)[i], one[0], atol=1e-12)


def test_that_numpy_and_compiled_experts_fly_the_same_flight():
    from policy.runner import FlightConfig, fly

    scene = scene_from_spec("mixed:2000016")
    a = fly(make_policy("sps", kernels="numpy"), scene, FlightConfig(speed_m_s=13.0)).summary()
    b = fly(make_policy("sps", kernels="numba"), scene, FlightConfig(speed_m_s=13.0)).summary()
    assert a["outcome"] == b["outcome"]
    assert math.isclose(a["final_x_m"], b["final_x_m"], abs_tol=1e-6)
    assert math.isclose(a["min_clearance_m"], b["min_clearance_m"], abs_tol=1e-6)


def _obs(v_set: float) -> Observation:
    pos, t_s = (10.0, 0.0, -3.0), 5.0
    st = VehicleState(int(t_s * 1e6), pos, (v_set, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    return Observation(t_s, t_s, st, v_set, 60.0, 3.0)


def test_that_the_dead_end_check_turns_away_from_a_pocket_the_one_step_search_flies_into():
    # a wall of spheres 14 m ahead across |y| <= 3 m: every path to the 10 m sphere is clear, but
    # from the end of the straight ones no continuation within ±30° gets past the wall
    wall_y = np.arange(-3.0, 3.01, 1.0)
    centres = np.stack([np.full_like(wall_y, 24.0), wall_y, np.full_like(wall_y, -3.0)], axis=1)
    scene = Scene(kind="static", static=StaticSpheres(centres, np.full(len(wall_y), 0.8)))
    v_set = 10.0
    plain = SpsExpert(SpsConfig(directions="xy", radius_min_m=0.0, radius_time_s=1.0))
    deep = SpsExpert(SpsConfig(directions="xy", radius_min_m=0.0, radius_time_s=1.0, feasibility=FeasibilityConfig(continuation_steps=1)))
    for pol in (plain, deep):
        pol.reset(scene, v_set)
        pol.act(_obs(v_set))
    margin = plain.feas.d_safety_m
    # the one-step search sees a clear, well-aligned path and takes (nearly) the straight one
    assert plain.last.clearance_m[plain.last.index] > margin
    chosen_plain = plain.last.waypoints_ned_m[plain.last.index]
    # judged with the continuation piece, that choice is a dead end ...
    same = int(np.argmin(np.linalg.norm(deep.last.waypoints_ned_m - chosen_plain, axis=1)))
    assert deep.last.piece_clearance_m[same, -1] < 0.0
    # ... and the deep search picks a candidate whose continuation clears the wall by the margin
    assert deep.last.piece_clearance_m.shape[1] == plain.last.piece_clearance_m.shape[1] + 1
    assert deep.last.clearance_m[deep.last.index] > margin
    assert abs(deep.last.waypoints_ned_m[deep.last.index][1]) > abs(chosen_plain[1]) + 1.0


@pytest.mark.parametrize("spec, expert", [("static:2000017", "sps"), ("mixed:2000018", "sps"), ("mixed:2000018", "grid"),
                                          ("forest:2000019", "sps")])
def test_that_the_one_call_decision_chooses_as_the_python_selection_does(spec, expert):
    """kernels.decide (the compiled path) against evaluate + select on the numpy reference, at
    states along a course: the same choice, margin, relaxation steps and horizon, including
    states where every candidate is blocked (the horizon and margin relaxations)."""
    scene = scene_from_spec(spec)
    fast, ref = make_policy(expert), make_policy(expert, kernels="numpy")
    rng = np.random.default_rng(9)
    relaxed = 0
    for p in (fast, ref):
        p.reset(scene, 13.0)
    for _ in range(40):
        pos = (rng.uniform(5.0, 50.0), rng.uniform(-6.0, 6.0), -rng.uniform(2.0, 5.0))
        vel = (rng.uniform(5.0, 13.0), rng.uniform(-2.0, 2.0), 0.0)
        t_s = rng.uniform(0.0, 15.0)
        obs = Observation(t_s, t_s, VehicleState(int(t_s * 1e6), pos, vel, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                          13.0, 60.0, 3.0)
        a, b = fast.act(obs), ref.act(obs)
        ea, eb = fast.last, ref.last
        assert (ea.index, ea.relax_steps, ea.horizon_pieces) == (eb.index, eb.relax_steps, eb.horizon_pieces)
        assert math.isclose(ea.margin_m, eb.margin_m, abs_tol=1e-12)
        np.testing.assert_allclose(a.vel_ned_m_s, b.vel_ned_m_s, atol=1e-9)
        near = eb.clearance_m < _EXACT_BELOW_M
        np.testing.assert_allclose(ea.score[near], eb.score[near], atol=1e-6)
        relaxed += ea.relax_steps > 0 or ea.horizon_pieces < fast.feas.path_samples
    assert relaxed >= 3  # the draw reaches the relaxation branches


_TRAPPED = dict(trapped_speed_factor=0.5, trapped_margin_m=0.3)


@pytest.mark.parametrize("spec, expert, kw", [("static:2000017", "sps", {}), ("mixed:2000018", "sps", {}),
                                              ("mixed:2000018", "grid", {}), ("forest:2000019", "sps", {}),
                                              ("mixed:2000018", "sps", dict(preset="student_xy")),
                                              ("static:2000017", "sps", _TRAPPED)])
def test_that_the_one_call_act_flies_the_same_command_as_the_step_by_step_one(spec, expert, kw):
    """CandidateExpert.act decides in one compiled call (kernels.decide_state: waypoints, check,
    choice and direction) where it can; the step-by-step path (waypoints in numpy, _evaluate,
    select) must give the same command and the same decision, bit for bit, along one course,
    and both must leave the same direction for the continuity term."""
    scene = scene_from_spec(spec)
    one, steps = make_policy(expert, **kw), make_policy(expert, **kw)
    for p in (one, steps):
        p.reset(scene, 13.0)
    steps._state_path = False
    assert one._state_path
    rng = np.random.default_rng(10)
    trapped = 0
    for k in range(40):
        pos = (rng.uniform(5.0, 50.0), rng.uniform(-6.0, 6.0), -rng.uniform(2.0, 5.0))
        vel = (rng.uniform(5.0, 13.0), rng.uniform(-2.0, 2.0), rng.uniform(-0.5, 0.5))
        t_s = 0.5 * k  # forward in time, as in flight: the moving spheres' lattice grows on the way
        obs = Observation(t_s, t_s, VehicleState(int(t_s * 1e6), pos, vel, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
                          13.0, 60.0, 3.0)
        a, b = one.act(obs), steps.act(obs)
        np.testing.assert_array_equal(np.array(a.vel_ned_m_s), np.array(b.vel_ned_m_s))
        assert a.hold_alt_m == b.hold_alt_m or (math.isnan(a.hold_alt_m) and math.isnan(b.hold_alt_m))
        ea, eb = one.last, steps.last
        fields = ("index", "relax_steps", "horizon_pieces", "margin_m")
        assert [getattr(ea, f) for f in fields] == [getattr(eb, f) for f in fields]
        for f in ("waypoints_ned_m", "clearance_m", "score", "piece_clearance_m"):
            np.testing.assert_array_equal(getattr(ea, f), getattr(eb, f))
        np.testing.assert_array_equal(one.prev_dir, steps.prev_dir)
        trapped += ea.clearance_m[ea.index] <= 0.3
    if "trapped_speed_factor" in kw:
        assert trapped > 0  # the slowed-down command was compared too


@pytest.mark.parametrize("spec, expert", [("mixed:2000018", "sps"), ("forest:2000019", "grid")])
def test_that_reset_loads_the_compiled_decision_with_the_types_act_calls_it_with(spec, expert, monkeypatch):
    """reset() calls kernels.decide_state once (CandidateExpert._load_kernel), so that numba's
    load or compile happens there and not in the flight's first decision. That only works if
    it passes the argument types act passes (numba keeps one compiled version per signature):
    plain floats even for an int time, the read-only shared axis, the scene's own arrays."""
    import numba

    from policy.experts import kernels

    calls: list[tuple] = []
    real = kernels.decide_state

    def record(*args):
        calls.append(tuple(numba.typeof(a) for a in args))
        return real(*args)

    monkeypatch.setattr(kernels, "decide_state", record)
    pol = make_policy(expert)
    pol.reset(scene_from_spec(spec), 13.0)
    assert len(calls) == 1
    st = VehicleState(0, (1.0, 0.0, -3.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for t_s in (0, 0.5, 7.25):  # an int time too
        pol.act(Observation(t_s, t_s, st, 13.0, 60, 3))
    assert len(calls) >= 4 and all(c == calls[0] for c in calls[1:])


def test_that_asking_for_the_waypoints_before_the_first_decision_changes_nothing():
    """waypoints() and the compiled act share one cache of the waypoint offsets; the act's
    output buffers are sized on their own, so a caller that asks for the waypoints first (a
    plot, a debugger) gets the same first command as one that does not, and the same waypoints."""
    from policy.experts.common import COURSE_FRAME

    scene = scene_from_spec("static:2000017")
    asked, plain = make_policy("sps"), make_policy("sps")
    for p in (asked, plain):
        p.reset(scene, 13.0)
    wp = asked.waypoints(np.array([10.0, 0.0, -3.0]), COURSE_FRAME)
    obs = _obs(13.0)
    np.testing.assert_array_equal(np.array(asked.act(obs).vel_ned_m_s), np.array(plain.act(obs).vel_ned_m_s))
    np.testing.assert_array_equal(asked.last.waypoints_ned_m, wp)  # _obs puts the vehicle at (10, 0, -3)


@pytest.mark.parametrize("kw, n, per", [({}, 8, 4), ({"preset": "paper"}, 4, 8)], ids=["default", "paper"])
def test_that_the_coinciding_sps_waypoints_are_the_straight_ones(kw, n, per):
    sps = make_policy("sps", **kw)
    sps.reset(scene_from_spec("static:2000017"), 13.0)
    first = sps.coinciding()
    assert len(first) == n * per and np.count_nonzero(first != np.arange(n * per)) == n - 1
    assert set(first[::per]) == {0}  # φ = 0 of each direction is the straight waypoint


def test_that_the_acceleration_limited_response_predicts_a_hard_turn_of_the_sitl():
    """A 30° turn at 17 m/s in the SITL (the in-process runner's vehicle and OFFBOARD path, flown
    by tools/fit_response.py): the first-order model without a limit (default) runs ahead of the
    vehicle by most of a metre; with the limit of 15 m/s² (delay 0.2 s, τ 0.2 s, fitted on 5-17
    m/s, 10-30° turns: README.md) it stays within 0.3 m over the 1.2 s a decision's path spans.
    Its end velocity is the derivative of the path (the dead-end check starts there)."""
    import sys

    from tests.conftest import ROOT

    sys.path.insert(0, str(ROOT / "tools"))
    from fit_response import turn, worst_error_m  # noqa: E402

    flight = turn(17.0, 30.0)
    _, _, v0, d = flight

    def error(**kw) -> float:
        return worst_error_m(flight, 17.0, FeasibilityConfig(**kw))

    limited = dict(response_delay_s=0.2, response_tau_s=0.2, response_accel_max_m_s2=15.0)
    assert error() > 0.6 and error(**limited) < 0.3
    m = ObstacleModel(Scene(kind="static"), FeasibilityConfig(**limited))
    L, h = 17.0 * 0.9, 1e-4
    a = m.predicted_path(np.zeros(3), v0, d[None], np.array([L - 17.0 * h]), 17.0, samples=1)[1][0, -1]
    b = m.predicted_path(np.zeros(3), v0, d[None], np.array([L + 17.0 * h]), 17.0, samples=1)[1][0, -1]
    np.testing.assert_allclose(m.end_velocity(v0, d[None], np.array([L]), 17.0)[0], (b - a) / (2 * h), atol=1e-3)


@pytest.mark.parametrize("kernels", ["numba", "numpy"])
def test_that_the_response_path_climbs_no_faster_than_the_controller_lets_it(kernels):
    # 45° up at 17 m/s commands 12 m/s of climb; the controller clamps it to MPC_Z_VEL_MAX_UP = 3
    clamp = dict(response_vz_up_max_m_s=3.0, response_vz_down_max_m_s=2.0)
    m = ObstacleModel(Scene(kind="static"), FeasibilityConfig(kernels=kernels, **clamp))
    d = np.array([[math.sqrt(0.5), 0.0, -math.sqrt(0.5)]])
    v0 = np.array([17.0, 0.0, 0.0])
    _, pos = m.predicted_path(np.zeros(3), v0, d, np.array([17.0]), 17.0, samples=1)
    climb = -pos[0, -1, 2]
    assert 0.0 < climb <= 3.0 * 1.0  # 1 s of flight at most 3 m/s up
    free = ObstacleModel(Scene(kind="static"), FeasibilityConfig())  # the default: unclamped
    assert -free.predicted_path(np.zeros(3), v0, d, np.array([17.0]), 17.0, samples=1)[1][0, -1, 2] > 6.0
    # the compiled paths are the same paths: a sphere 2 m above the clamped path's end is found
    # 2 m away (minus the vehicle radius), not passed through as the unclamped path would
    p0 = np.array([0.0, 0.0, -3.0])  # 3 m up, clear of the ground and the 10 m ceiling
    end = p0 + pos[0, -1]
    scene = Scene(kind="static", static=StaticSpheres((end + np.array([0.0, 0.0, -2.0]))[None], np.array([0.5])))
    c = ObstacleModel(scene, FeasibilityConfig(kernels=kernels, **clamp)).piece_clearance(p0, v0, d, np.array([17.0]), 0.0, 17.0)
    assert math.isclose(float(c.min()), 2.0 - 0.5 - 0.15, abs_tol=1e-6)
