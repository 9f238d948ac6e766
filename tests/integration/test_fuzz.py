"""SITL issue acceptance: thousands of random and mutated datagrams on both links.

The vehicle must keep its 1 Hz heartbeat throughout and a MAVSDK flight must work afterwards.
The fuzz sockets are bound to the ports the real clients use next, so the links re-target to
them exactly as they would to a client that vanished and came back."""
from __future__ import annotations

import math
import socket
import time

import numpy as np

from tests.integration.mavsdk_mission import check_mission, fly_mission
from tests.mav_client import M

N_DATAGRAMS = 6000


def _valid_frames(rng: np.random.Generator) -> list[bytes]:
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    nan = math.nan
    msgs = [
        M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        M.MAVLink_command_long_message(7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(7, 1, 42424, 0, nan, nan, nan, nan, nan, nan, nan),
        M.MAVLink_command_long_message(99, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(7, 1, M.MAV_CMD_DO_SET_MODE, 0, nan, nan, nan, 0, 0, 0, 0),
        M.MAVLink_command_long_message(7, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 1e9, -5, 0, 0, 0, 0, 0),
        M.MAVLink_param_set_message(7, 1, b"MPC_XY_VEL_MAX", nan, 9),
        M.MAVLink_param_set_message(7, 1, b"NOT_A_PARAM", 1.0, 9),
        M.MAVLink_param_request_read_message(7, 1, b"", 9999),
        M.MAVLink_set_position_target_local_ned_message(0, 7, 1, 1, 0x9C7, 0, 0, 0, 1000.0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_local_ned_message(0, 7, 1, 1, 0x9C7, 0, 0, 0, nan, nan, nan, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_local_ned_message(0, 7, 1, 12, 0x9C7, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_mission_request_list_message(7, 1, 255),
    ]
    frames = [m.pack(mav) for m in msgs]
    mav1 = M.MAVLink(None, srcSystem=255, srcComponent=190)
    mav1.WIRE_PROTOCOL_VERSION = "1.0"
    frames.append(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav1, force_mavlink1=True))
    return frames


def _fuzz_datagram(rng: np.random.Generator, frames: list[bytes]) -> bytes:
    kind = rng.integers(0, 5)
    if kind == 0:  # random bytes
        return rng.bytes(int(rng.integers(0, 300)))
    base = bytearray(frames[int(rng.integers(0, len(frames)))])
    if kind == 1:  # bit flips
        for _ in range(int(rng.integers(1, 6))):
            i = int(rng.integers(0, len(base)))
            base[i] ^= 1 << int(rng.integers(0, 8))
    elif kind == 2:  # truncated
        base = base[: int(rng.integers(0, len(base)))]
    elif kind == 3:  # several frames glued with garbage
        base += rng.bytes(int(rng.integers(0, 20))) + frames[int(rng.integers(0, len(frames)))]
    return bytes(base)  # kind 4: a valid but hostile frame, as is


def test_that_fuzzed_links_keep_the_heartbeat_and_a_mavsdk_flight_still_works(sitl_factory):
    rng = np.random.default_rng(20261213)
    frames = _valid_frames(rng)
    with sitl_factory("--instance", "6", "--no-zenoh", "--verbose") as sitl:
        api = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        api.bind(("127.0.0.1", 14546))  # the port MAVSDK listens on below
        gcs.bind(("127.0.0.1", 14550))
        api.settimeout(0.0)
        parser = M.MAVLink(None)
        parser.robust_parsing = True
        heartbeats: list[float] = []
        t0 = time.monotonic()
        for i in range(N_DATAGRAMS):
            for sock, port in ((api, 14586), (gcs, 18576)):
                sock.sendto(_fuzz_datagram(rng, frames), ("127.0.0.1", port))
            if i % 20 == 0:
                time.sleep(0.015)
                while True:
                    try:
                        data = api.recv(65535)
                    except BlockingIOError:
                        break
                    for m in parser.parse_buffer(data) or []:
                        if m.get_type() == "HEARTBEAT":
                            heartbeats.append(time.monotonic() - t0)
        duration = time.monotonic() - t0
        api.close()
        gcs.close()
        gaps = np.diff([0.0, *heartbeats, duration])
        assert duration > 3.0
        assert len(heartbeats) >= int(duration) - 1
        assert gaps.max() < 1.6, f"heartbeat gap {gaps.max():.2f} s during the fuzz"
        log = fly_mission(14546)
    check_mission(log)
    # the fuzz reached the vehicle and was dropped with reasons, not silently
    for reason in ("malformed", "other-system", "setpoint-absurd", "setpoint-nan", "setpoint-frame"):
        assert reason in sitl.output, reason
