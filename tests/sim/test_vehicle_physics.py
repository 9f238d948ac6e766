"""The JSBSim fusionquad against closed-form physics."""
from __future__ import annotations

import math

import pytest

from sitl.control import GRAVITY_M_S2, mix
from sitl.vehicle import (ARM_X_M, ARM_Y_M, INERTIA_KG_M2, MASS_KG, MOTOR_THRUST_MAX_N,
                          YAW_TORQUE_PER_N_M, JsbsimQuad, VehicleConfig)

HOVER = MASS_KG * GRAVITY_M_S2 / (4 * MOTOR_THRUST_MAX_N)
RHO = 1.225
CDA_XY_M2 = 0.024


def _airborne(alt_m: float = 20.0) -> JsbsimQuad:
    q = JsbsimQuad(VehicleConfig())
    q._fdm["ic/h-agl-ft"] = alt_m / 0.3048
    q._fdm.run_ic()
    q.state = q._read(acc=(0.0, 0.0, 0.0))
    return q


def test_that_thrust_to_weight_is_about_4_6():
    assert 4 * MOTOR_THRUST_MAX_N / (MASS_KG * GRAVITY_M_S2) == pytest.approx(4.6, abs=0.1)


def test_that_it_rests_on_its_legs_and_free_falls_at_g():
    q = JsbsimQuad(VehicleConfig())
    for _ in range(300):
        q.step((0, 0, 0, 0))
    assert q.state.pos_ned_m[2] == pytest.approx(-0.046, abs=0.005)
    assert abs(q.state.vel_ned_m_s[2]) < 1e-3
    f = _airborne()
    for _ in range(30):  # 0.1 s: drag is negligible below 1 m/s
        f.step((0, 0, 0, 0))
    assert f.state.acc_ned_m_s2[2] == pytest.approx(GRAVITY_M_S2, rel=0.01)


def test_that_hover_thrust_balances_gravity_after_the_motor_lag():
    q = _airborne()
    for _ in range(300):  # 1 s, 30 motor time constants
        q.step((HOVER,) * 4)
    assert abs(q.state.acc_ned_m_s2[2]) < 0.02


def test_that_the_motor_time_constant_is_33_ms():
    q = _airborne()
    target = 0.8
    t63 = None
    for i in range(1, 120):
        q.step((target,) * 4)
        if t63 is None and q.motor_out_norm[0] >= target * (1 - math.exp(-1)):
            t63 = i * q.dt_s
    assert t63 == pytest.approx(0.033, abs=0.004)


@pytest.mark.parametrize("motor", [0, 1, 2, 3])
def test_that_each_rotor_makes_the_moments_of_its_arm_and_spin(motor):
    """Rotor i at (x, y) with spin s and thrust T: L = -y T, M = x T, N = s kappa T (PX4 quad-X)."""
    q = _airborne()
    cmd = [HOVER] * 4
    cmd[motor] += 0.1
    for _ in range(10):
        q.step(tuple(cmd))
    thrust_n = [u * MOTOR_THRUST_MAX_N for u in q.motor_out_norm]
    arms = [(ARM_X_M, ARM_Y_M, 1), (-ARM_X_M, -ARM_Y_M, 1), (ARM_X_M, -ARM_Y_M, -1), (-ARM_X_M, ARM_Y_M, -1)]
    expect = (
        sum(-y * t for (x, y, s), t in zip(arms, thrust_n)),
        sum(x * t for (x, y, s), t in zip(arms, thrust_n)),
        sum(s * YAW_TORQUE_PER_N_M * t for (x, y, s), t in zip(arms, thrust_n)),
    )
    lbsft_nm = 1.3558179483
    got = tuple(q._fdm.get_property_value(f"moments/{a}-external-lbsft") * lbsft_nm for a in "lmn")
    assert got == pytest.approx(expect, rel=1e-3, abs=1e-6)
    x, y, s = arms[motor]
    assert math.copysign(1, got[0]) == -math.copysign(1, y) and math.copysign(1, got[1]) == math.copysign(1, x)
    assert math.copysign(1, got[2]) == s
    # and the body responds with the angular acceleration I^-1 tau (rates still tiny after 33 ms)
    pdot = q._fdm.get_property_value("accelerations/pdot-rad_sec2")
    assert pdot == pytest.approx(got[0] / INERTIA_KG_M2[0], rel=0.03)


def test_that_level_drag_at_17_m_s_costs_a_realistic_tilt():
    """Steady level flight: tan(tilt) = D / (m g), D = 1/2 rho CdA v^2 (about 30 deg at 17 m/s)."""
    from sitl.control import MulticopterController, TrajectorySetpoint
    from sitl.params import Params

    q = _airborne(5.0)
    ctl = MulticopterController(Params(), q.dt_s)
    sp = TrajectorySetpoint(pos_ned_m=(math.nan, math.nan, -5.0), vel_ned_m_s=(17.0, 0.0, math.nan), yaw_rad=0.0)
    for _ in range(300 * 8):
        q.step(ctl.update(q.state, sp))
    v = q.state.vel_ned_m_s[0]
    drag = 0.5 * RHO * CDA_XY_M2 * v * v
    expect_deg = math.degrees(math.atan2(drag, MASS_KG * GRAVITY_M_S2))
    assert v == pytest.approx(17.0, abs=0.1)
    assert -math.degrees(q.state.euler_rad[1]) == pytest.approx(expect_deg, abs=1.5)
    assert 25.0 < expect_deg < 35.0


def test_that_the_mixer_inverts_the_effectiveness_matrix():
    thrust, torque = 8.0, (0.05, -0.03, 0.01)
    u = mix(thrust, torque)
    t = [ui * MOTOR_THRUST_MAX_N for ui in u]
    xy = [(ARM_X_M, ARM_Y_M, 1), (-ARM_X_M, -ARM_Y_M, 1), (ARM_X_M, -ARM_Y_M, -1), (-ARM_X_M, ARM_Y_M, -1)]
    assert sum(t) == pytest.approx(thrust)
    assert sum(-y * ti for (x, y, s), ti in zip(xy, t)) == pytest.approx(torque[0])
    assert sum(x * ti for (x, y, s), ti in zip(xy, t)) == pytest.approx(torque[1])
    assert sum(s * YAW_TORQUE_PER_N_M * ti for (x, y, s), ti in zip(xy, t)) == pytest.approx(torque[2])
    sat = mix(40.0, (0.0, 0.0, 1.0))  # impossible demand: stays within [0, 1]
    assert all(0.0 <= v <= 1.0 for v in sat)
