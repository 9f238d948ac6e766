"""SITL issue acceptance: offboard-loss failsafe, two instances side by side, lockstep determinism."""
from __future__ import annotations

import time

import pytest

from tests.mav_client import M, GroundStation

AUTO, LOITER, LAND, OFFBOARD = 4, 3, 6, 6


def _takeoff(gs: GroundStation, timeout_s: float = 20.0) -> None:
    assert gs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan")).result == 0
    assert gs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
    gs.wait_mode(AUTO, LOITER, timeout_s)


def test_that_losing_the_offboard_stream_leaves_offboard_within_the_timeout_then_lands(sitl_factory):
    loss_t_s = 1.0
    with sitl_factory("--instance", "5", "--no-zenoh", "--param", f"COM_OF_LOSS_T={loss_t_s}", "--param", "COM_FAIL_ACT_T=1.0"):
        gs = GroundStation(14545)
        try:
            gs.wait_heartbeat()
            _takeoff(gs)
            t_next = time.monotonic()
            for _ in range(20):  # 1 s of a 20 Hz stream before switching, as MAVSDK does
                gs.velocity_ned(2.0, 0.0, 0.0)
                t_next += 0.05
                time.sleep(max(0.0, t_next - time.monotonic()))
            ack = gs.set_mode(OFFBOARD)
            assert ack.result == M.MAV_RESULT_ACCEPTED
            for _ in range(30):
                gs.velocity_ned(2.0, 0.0, 0.0)
                time.sleep(0.05)
            gs.drain()
            t_stop = time.monotonic()  # the client vanishes
            hb = gs.recv("HEARTBEAT", 5.0, cond=lambda m: gs.mode_of(m) != (OFFBOARD, 0))
            elapsed = time.monotonic() - t_stop
            assert gs.mode_of(hb) == (AUTO, LOITER)
            assert elapsed <= loss_t_s + 0.5, f"left OFFBOARD after {elapsed:.2f} s"
            assert elapsed >= loss_t_s - 0.1
            gs.wait_mode(AUTO, LAND, 3.0)  # hold for COM_FAIL_ACT_T, then the land action
            alt = gs.recv("GLOBAL_POSITION_INT", 2.0).relative_alt / 1000.0
            assert 1.0 < alt < 3.0  # it is descending from the 2.5 m take-off, not falling
        finally:
            gs.close()


def test_that_a_mode_switch_to_offboard_without_setpoints_is_rejected(sitl_factory):
    with sitl_factory("--instance", "5", "--no-zenoh", "--speed", "2"):
        gs = GroundStation(14545)
        try:
            gs.wait_heartbeat()
            _takeoff(gs)
            ack = gs.set_mode(OFFBOARD)
            assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
            text = gs.recv("STATUSTEXT", 3.0)
            assert "Offboard" in text.text
        finally:
            gs.close()


def test_that_two_instances_fly_independently(sitl_factory):
    with sitl_factory("--instance", "0", "--no-zenoh", "--speed", "2"), sitl_factory("--instance", "1", "--no-zenoh", "--speed", "2"):
        a, b = GroundStation(14540), GroundStation(14541)
        try:
            assert a.wait_heartbeat(sysid=1).get_srcSystem() == 1
            assert b.wait_heartbeat(sysid=2).get_srcSystem() == 2
            assert b.param_set("MIS_TAKEOFF_ALT", 5.0, target_system=2).param_value == pytest.approx(5.0)
            _takeoff(b)
            alt_b = b.recv("GLOBAL_POSITION_INT", 5.0).relative_alt / 1000.0
            alt_a = a.recv("GLOBAL_POSITION_INT", 5.0).relative_alt / 1000.0
            hb_a = a.recv("HEARTBEAT", 5.0)
            assert alt_b == pytest.approx(5.0, abs=0.4)
            assert alt_a < 0.2 and not hb_a.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
            _takeoff(a)
            assert a.recv("GLOBAL_POSITION_INT", 5.0).relative_alt / 1000.0 == pytest.approx(2.5, abs=0.4)
            assert b.recv("GLOBAL_POSITION_INT", 5.0).relative_alt / 1000.0 == pytest.approx(5.0, abs=0.4)
        finally:
            a.close()
            b.close()


def _lockstep_flight(sitl_factory, instance: int) -> list[tuple]:
    """Answer every stamped LOCAL_POSITION_NED; script commands on the simulated clock."""
    record: list[tuple] = []
    with sitl_factory("--instance", str(instance), "--no-zenoh", "--lockstep"):
        gs = GroundStation(14540 + instance)
        try:
            gs.wait_heartbeat()
            done = set()
            seen: set[tuple[str, int]] = set()
            vel = (0.0, 0.0, 0.0)
            while True:
                m = gs.recv(["LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "ATTITUDE_QUATERNION"], 10.0)
                key = (m.get_type(), m.time_boot_ms)
                if key in seen:
                    continue  # the SITL repeats boundary telemetry while it waits
                seen.add(key)
                record.append((m.get_type(), *m.to_dict().values()))
                if m.get_type() != "LOCAL_POSITION_NED":
                    continue
                t = m.time_boot_ms
                if t >= 500 and "takeoff" not in done:
                    done.add("takeoff")
                    _takeoff_commands(gs)
                if t >= 4000 and "offboard" not in done:
                    done.add("offboard")
                    vel = (3.0, 1.0, 0.0)
                    gs.velocity_ned(*vel, time_boot_ms=0)  # fresh stream already exists: switch now
                    assert gs.set_mode(OFFBOARD).result == M.MAV_RESULT_ACCEPTED
                if t >= 7000:
                    return record
                gs.velocity_ned(*vel, time_boot_ms=t)
        finally:
            gs.close()


def _takeoff_commands(gs: GroundStation) -> None:
    assert gs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"), float("nan")).result == 0
    assert gs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0


def test_that_lockstep_gives_identical_telemetry_for_identical_commands(sitl_factory):
    first = _lockstep_flight(sitl_factory, 7)
    second = _lockstep_flight(sitl_factory, 7)
    assert len(first) > 400
    assert first == second
    last = [r for r in first if r[0] == "LOCAL_POSITION_NED"][-1]
    x, y = last[2], last[3]
    assert x > 3.0 and y > 0.8  # the offboard leg (3, 1) m/s for 3 s really flew
