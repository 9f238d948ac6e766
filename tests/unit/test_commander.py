"""Commander rules against a real Simulation (JSBSim is cheap enough to be the fixture)."""
import pytest

from sitl.commander import NavState
from sitl.control import TrajectorySetpoint
from sitl.sim import Simulation
from tests.mav_client import M


def _texts(sim):
    return [t.text for t in sim.commander.texts]


def test_that_arming_is_refused_with_a_reason_after_a_collision_or_on_an_empty_battery():
    sim = Simulation()
    sim.commander.collided = True
    assert sim.commander.arm(True) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("collided" in t for t in _texts(sim))
    sim = Simulation()
    sim.commander.battery_remaining = 0.01
    assert sim.commander.arm(True) == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert any("battery" in t for t in _texts(sim))
    assert sim.commander.arm(True, force=True) == M.MAV_RESULT_ACCEPTED


def test_that_disarming_in_flight_needs_force_and_idle_disarms_after_the_preflight_timeout():
    sim = Simulation()
    c = sim.commander
    c.takeoff(3.0, sim.state)
    c.arm(True)
    sim.run_for(4.0)
    assert not c.landed
    assert c.arm(False) == M.MAV_RESULT_TEMPORARILY_REJECTED and c.armed
    sim2 = Simulation()
    sim2.params.set("COM_DISARM_PRFLT", 2.0)
    sim2.commander.arm(True)
    sim2.run_for(1.9)
    assert sim2.commander.armed
    sim2.run_for(0.2)
    assert not sim2.commander.armed
    assert "Disarmed: no takeoff" in _texts(sim2)


def test_that_offboard_on_the_ground_idles_until_a_climb_is_commanded():
    sim = Simulation()
    c = sim.commander
    c.arm(True)
    c.offboard_setpoint(TrajectorySetpoint(vel_ned_m_s=(0.0, 0.0, 0.0)))
    assert c.set_mode(NavState.OFFBOARD, sim.state) == 0
    for _ in range(30):
        c.offboard_setpoint(TrajectorySetpoint(vel_ned_m_s=(0.0, 0.0, 0.0)))
        sim.run_for(1 / 30)
    assert c.landed and sim.motor_cmd == pytest.approx((0.05,) * 4)
    for _ in range(60):
        c.offboard_setpoint(TrajectorySetpoint(vel_ned_m_s=(0.0, 0.0, -1.0)))
        sim.run_for(1 / 30)
    assert not c.landed and -sim.state.pos_ned_m[2] > 1.0


@pytest.mark.parametrize("requested_m, climbs_to_m, says_minimum", [
    (-484.0, 2.5, True),  # MAVProxy's "takeoff 4": p7 = 4 m AMSL, 484 m below home
    (2.45, 2.5, False),  # within 10 cm of the minimum: raised silently (PX4)
    (6.0, 6.0, False),
])
def test_that_a_takeoff_below_mis_takeoff_alt_is_raised_to_it_as_px4_does(requested_m, climbs_to_m, says_minimum):
    sim = Simulation()
    c = sim.commander
    assert c.takeoff(requested_m, sim.state) == M.MAV_RESULT_ACCEPTED
    assert c.arm(True) == M.MAV_RESULT_ACCEPTED
    sim.run_for(8.0)
    assert c.nav_state == NavState.AUTO_LOITER
    assert -sim.state.pos_ned_m[2] == pytest.approx(climbs_to_m, abs=0.15)
    assert any("Using minimum takeoff altitude: 2.50 m" in t for t in _texts(sim)) == says_minimum
