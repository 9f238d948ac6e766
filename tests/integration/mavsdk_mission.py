"""The MAVSDK v4 flight of the SITL issue's acceptance list, shared by two tests."""
from __future__ import annotations

import time
from dataclasses import dataclass

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action.action import Action
from mavsdk.plugins.offboard.offboard import Offboard, VelocityBodyYawspeed, VelocityNedYaw
from mavsdk.plugins.telemetry.telemetry import FlightMode, LandedState, Telemetry


@dataclass
class MissionLog:
    health_all_ok: bool
    takeoff_alt_readback_m: float
    alt_after_takeoff_m: float
    mode_after_takeoff: FlightMode
    north_moved_m: float
    max_alt_error_north_m: float
    east_moved_body_m: float
    north_drift_body_m: float
    mode_after_stop: FlightMode
    landed_state: LandedState
    armed_at_end: bool


def _wait(pred, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise TimeoutError(what)


def fly_mission(port: int) -> MissionLog:
    mav = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        mav.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = mav.first_autopilot(15.0)
        assert system is not None, "MAVSDK did not discover the autopilot"
        tel, act, off = Telemetry(system), Action(system), Offboard(system)

        def all_ok() -> bool:
            h = tel.health()
            return all((h.is_gyrometer_calibration_ok, h.is_accelerometer_calibration_ok, h.is_magnetometer_calibration_ok,
                        h.is_local_position_ok, h.is_global_position_ok, h.is_home_position_ok))

        _wait(all_ok, 10.0, "health all ok")
        act.set_takeoff_altitude(3.0)
        readback = act.get_takeoff_altitude()
        act.arm()
        act.takeoff()
        _wait(lambda: tel.flight_mode() == FlightMode.HOLD and tel.position_velocity_ned().position.down_m < -2.5, 15.0, "take-off")
        time.sleep(1.0)
        alt_takeoff = -tel.position_velocity_ned().position.down_m
        mode_takeoff = tel.flight_mode()

        off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        off.start()
        p0 = tel.position_velocity_ned().position
        off.set_velocity_ned(VelocityNedYaw(5.0, 0.0, 0.0, 0.0))
        t_end = time.monotonic() + 4.0
        max_alt_err = 0.0
        while time.monotonic() < t_end:
            max_alt_err = max(max_alt_err, abs(-tel.position_velocity_ned().position.down_m - alt_takeoff))
            time.sleep(0.05)
        p1 = tel.position_velocity_ned().position
        off.set_velocity_body(VelocityBodyYawspeed(0.0, 3.0, 0.0, 0.0))
        # let the 5 m/s north motion decay before measuring the body-frame leg
        time.sleep(2.0)
        p2 = tel.position_velocity_ned().position
        time.sleep(2.0)
        p3 = tel.position_velocity_ned().position
        off.stop()
        time.sleep(1.5)
        mode_stop = tel.flight_mode()
        act.land()
        _wait(lambda: not tel.armed(), 30.0, "land and auto-disarm")
        return MissionLog(
            health_all_ok=all_ok(),
            takeoff_alt_readback_m=readback,
            alt_after_takeoff_m=alt_takeoff,
            mode_after_takeoff=mode_takeoff,
            north_moved_m=p1.north_m - p0.north_m,
            max_alt_error_north_m=max_alt_err,
            east_moved_body_m=p3.east_m - p2.east_m,
            north_drift_body_m=p3.north_m - p2.north_m,
            mode_after_stop=mode_stop,
            landed_state=tel.landed_state(),
            armed_at_end=tel.armed(),
        )
    finally:
        mav.destroy()


def check_mission(log: MissionLog) -> None:
    assert log.health_all_ok
    assert log.takeoff_alt_readback_m == 3.0
    assert abs(log.alt_after_takeoff_m - 3.0) <= 0.4, log
    assert log.mode_after_takeoff == FlightMode.HOLD
    assert 14.0 <= log.north_moved_m <= 21.0, log  # 5 m/s for 4 s, less the acceleration phase
    assert log.max_alt_error_north_m <= 1.0, log
    # 3 m/s to the right for 2 s at yaw 0 = east; the north leg has decayed by then
    assert 5.0 <= log.east_moved_body_m <= 6.6, log
    assert abs(log.north_drift_body_m) <= 0.5, log
    assert log.mode_after_stop == FlightMode.HOLD
    assert log.landed_state == LandedState.ON_GROUND
    assert not log.armed_at_end
