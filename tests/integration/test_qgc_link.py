"""SITL issue acceptance: a pymavlink client behaving like QGroundControl on the GCS link (14550)."""
from __future__ import annotations

import struct

import pytest

from sitl.params import PARAM_SPECS, INT32
from tests.mav_client import M, GroundStation, custom_mode

AUTO, TAKEOFF, LOITER, LAND = 4, 2, 3, 6


@pytest.fixture
def qgc(sitl_factory):
    with sitl_factory("--instance", "4", "--no-zenoh", "--speed", "2"):
        gs = GroundStation(14550)
        gs.wait_heartbeat(sysid=5)
        yield gs
        gs.close()


def test_that_the_full_parameter_set_downloads_with_bytewise_ints_and_set_is_echoed(qgc):
    qgc.conn.mav.param_request_list_send(qgc.target, 1)
    got = {}
    while len(got) < len(PARAM_SPECS):
        m = qgc.recv("PARAM_VALUE", 5.0)
        got[m.param_index] = m
    assert sorted(got) == list(range(len(PARAM_SPECS)))
    assert all(m.param_count == len(PARAM_SPECS) for m in got.values())
    by_name = {m.param_id: m for m in got.values()}
    autostart = by_name["SYS_AUTOSTART"]
    assert autostart.param_type == INT32
    assert struct.unpack("<i", struct.pack("<f", autostart.param_value))[0] == 4001  # bytewise, not 4001.0
    # PARAM_SET echoes name, type and the new value
    qgc.conn.mav.param_set_send(qgc.target, 1, b"MPC_XY_VEL_MAX", 18.5, M.MAV_PARAM_TYPE_REAL32)
    echo = qgc.recv("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "MPC_XY_VEL_MAX")
    assert echo.param_value == pytest.approx(18.5) and echo.param_type == M.MAV_PARAM_TYPE_REAL32
    # an out-of-range value is refused: the echo carries the unchanged value
    qgc.conn.mav.param_set_send(qgc.target, 1, b"MPC_XY_VEL_MAX", 1000.0, M.MAV_PARAM_TYPE_REAL32)
    echo = qgc.recv("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "MPC_XY_VEL_MAX")
    assert echo.param_value == pytest.approx(18.5)
    qgc.conn.mav.param_request_read_send(qgc.target, 1, b"MIS_TAKEOFF_ALT", -1)
    assert qgc.recv("PARAM_VALUE", 3.0, cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT").param_value == pytest.approx(2.5)


def test_that_missions_fences_and_rally_points_are_empty_lists(qgc):
    for mission_type in (0, 1, 2):
        qgc.conn.mav.mission_request_list_send(qgc.target, 1, mission_type)
        count = qgc.recv("MISSION_COUNT", 3.0, cond=lambda m: m.mission_type == mission_type)
        assert count.count == 0
        assert (count.target_system, count.target_component) == (255, 190)


def test_that_autopilot_version_advertises_mavlink2_after_an_ack(qgc):
    ack = qgc.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (255, 190)
    ver = qgc.recv("AUTOPILOT_VERSION", 3.0)
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
    # PROTOCOL_VERSION: UNSUPPORTED is one of the two answers QGC handles (mavlink.md §5)
    assert qgc.command(M.MAV_CMD_REQUEST_MESSAGE, 300).result == M.MAV_RESULT_UNSUPPORTED
    assert qgc.command(M.MAV_CMD_REQUEST_MESSAGE, 435).result == M.MAV_RESULT_UNSUPPORTED  # AVAILABLE_MODES


def test_that_an_unknown_command_is_unsupported_and_a_foreign_system_is_ignored(qgc):
    assert qgc.command(31337).result == M.MAV_RESULT_UNSUPPORTED
    qgc.drain()
    qgc.conn.mav.command_long_send(77, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    with pytest.raises(TimeoutError):
        qgc.recv("COMMAND_ACK", 1.5)
    assert not qgc.recv("HEARTBEAT", 2.0).base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_that_takeoff_sent_while_disarmed_climbs_after_arming_and_land_mode_disarms(qgc):
    amsl_home = qgc.recv("GLOBAL_POSITION_INT", 3.0).alt / 1000.0 - qgc.recv("GLOBAL_POSITION_INT", 3.0).relative_alt / 1000.0
    # QGC: NAV_TAKEOFF with p1=-1, p7 = AMSL target, while disarmed; then it arms
    ack = qgc.command(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, float("nan"), float("nan"), float("nan"), amsl_home + 4.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    qgc.wait_mode(AUTO, TAKEOFF, 3.0)
    assert qgc.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    qgc.wait_mode(AUTO, LOITER, 15.0)
    alt = qgc.recv("GLOBAL_POSITION_INT", 3.0).relative_alt / 1000.0
    assert alt == pytest.approx(4.0, abs=0.4)
    ess = qgc.recv("EXTENDED_SYS_STATE", 3.0)
    assert ess.landed_state == M.MAV_LANDED_STATE_IN_AIR
    # QGC lands with DO_SET_MODE AUTO_LAND
    assert qgc.set_mode(AUTO, LAND).result == M.MAV_RESULT_ACCEPTED
    hb = qgc.recv("HEARTBEAT", 30.0, cond=lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert qgc.recv("EXTENDED_SYS_STATE", 3.0).landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert qgc.recv("GLOBAL_POSITION_INT", 3.0).relative_alt / 1000.0 < 0.2


def test_that_set_message_interval_changes_a_stream_rate_on_the_simulated_clock(qgc):
    ack = qgc.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 100_000)  # 10 Hz
    assert ack.result == M.MAV_RESULT_ACCEPTED
    qgc.drain()
    qgc.recv("ATTITUDE", 3.0)  # the first one after the change may still be on the old phase
    stamps = [qgc.recv("ATTITUDE", 3.0).time_boot_ms for _ in range(10)]
    deltas = [b - a for a, b in zip(stamps, stamps[1:])]
    # Every gap is a whole number of 100 ms periods, within one 300 Hz physics step (3.3 ms) plus the
    # 1 ms stamp rounding: a step batch on a loaded machine may send one late. At most one gap may be
    # two periods (a datagram lost); none is near the old 50 Hz (20 ms).
    tol_ms = 1000 / 300 + 1
    assert all(round(d / 100) >= 1 and abs(d - 100 * round(d / 100)) <= tol_ms for d in deltas), deltas
    assert sum(abs(d - 100) <= tol_ms for d in deltas) >= len(deltas) - 1, deltas
    # over the whole run the rate is 10 Hz on the simulated clock (lateness does not accumulate)
    periods = sum(round(d / 100) for d in deltas)
    assert (stamps[-1] - stamps[0]) == pytest.approx(100 * periods, abs=tol_ms)
    assert qgc.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1).result == M.MAV_RESULT_ACCEPTED
    qgc.drain()
    with pytest.raises(TimeoutError):
        qgc.recv("ATTITUDE", 1.0)  # stopped
    assert qgc.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 31337, 1000).result == M.MAV_RESULT_UNSUPPORTED


def test_that_command_int_is_answered_like_command_long(qgc):
    qgc.conn.mav.command_int_send(qgc.target, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_REQUEST_MESSAGE, 0, 0,
                                  M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0.0)
    ack = qgc.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE)
    assert ack.result == M.MAV_RESULT_ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
    home = qgc.recv("HOME_POSITION", 3.0)
    assert home.latitude == round(47.397742 * 1e7) and home.altitude == 488_000
