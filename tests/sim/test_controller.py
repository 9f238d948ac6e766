"""The PX4-like cascade on the JSBSim vehicle: the SITL issue's 17 m/s step requirement."""
from __future__ import annotations

import math

import pytest

from sitl.commander import NavState
from sitl.control import TrajectorySetpoint
from sitl.sim import Simulation


def _hovering(alt_m: float = 3.0) -> Simulation:
    sim = Simulation()
    c = sim.commander
    assert c.takeoff(alt_m, sim.state) == 0 and c.arm(True) == 0
    sim.run_for(6.0)
    assert c.nav_state == NavState.AUTO_LOITER
    return sim


def test_that_a_17_m_s_velocity_step_overshoots_under_10_percent_and_holds_altitude():
    sim = _hovering(3.0)
    c = sim.commander
    z0 = sim.state.pos_ned_m[2]
    sp = TrajectorySetpoint(vel_ned_m_s=(17.0, 0.0, 0.0), yaw_rad=0.0)
    c.offboard_setpoint(sp)
    assert c.set_mode(NavState.OFFBOARD, sim.state) == 0
    vmax, zerr = 0.0, 0.0
    for _ in range(8 * 30):
        c.offboard_setpoint(sp)
        sim.run_for(1 / 30)
        vmax = max(vmax, sim.state.vel_ned_m_s[0])
        zerr = max(zerr, abs(sim.state.pos_ned_m[2] - z0))
    assert vmax <= 17.0 * 1.10
    assert sim.state.vel_ned_m_s[0] == pytest.approx(17.0, abs=0.3)  # it gets there
    assert zerr <= 0.5
    assert abs(sim.state.pos_ned_m[1]) < 0.2


def test_that_hold_keeps_position_and_takeoff_reaches_the_altitude():
    sim = _hovering(4.0)
    p = sim.state.pos_ned_m
    assert -p[2] == pytest.approx(4.0, abs=0.15)
    sim.run_for(3.0)
    q = sim.state.pos_ned_m
    assert math.dist(p, q) < 0.1


def test_that_speed_and_tilt_limits_are_parameters():
    sim = _hovering(3.0)
    sim.params.set("MPC_XY_VEL_MAX", 8.0)
    sim.params.set("MPC_TILTMAX_AIR", 25.0)
    c = sim.commander
    sp = TrajectorySetpoint(vel_ned_m_s=(17.0, 0.0, 0.0), yaw_rad=0.0)
    c.offboard_setpoint(sp)
    c.set_mode(NavState.OFFBOARD, sim.state)
    max_tilt = 0.0
    for _ in range(6 * 30):
        c.offboard_setpoint(sp)
        sim.run_for(1 / 30)
        r, p, _ = sim.state.euler_rad
        max_tilt = max(max_tilt, math.degrees(math.acos(math.cos(r) * math.cos(p))))
    assert sim.state.vel_ned_m_s[0] == pytest.approx(8.0, abs=0.3)
    assert max_tilt <= 25.0 + 3.0  # attitude-loop transients only
