"""tools/launch_sitl: link lines, clean exit on SIGTERM, .tlog, bad arguments, Zenoh state."""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
import zenoh
from pymavlink import mavutil

from sitl.bus import zenoh_config
from sitl.msgs import VehicleState, state_key
from tests.conftest import ROOT
from tests.mav_client import GroundStation


def test_that_launch_sitl_prints_each_link_and_exits_0_on_sigterm(tmp_path):
    proc = subprocess.Popen(
        [str(ROOT / "tools" / "launch_sitl"), "--instance", "8", "--no-zenoh", "--log-dir", str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
    )
    lines = [proc.stdout.readline() for _ in range(4)]
    assert lines[1].startswith("MAVLink API link  udp 127.0.0.1:14588 -> 127.0.0.1:14548"), lines
    assert lines[2].startswith("MAVLink GCS link  udp 127.0.0.1:18578 -> 127.0.0.1:14550"), lines
    assert lines[3].startswith("Telemetry log"), lines
    gs = GroundStation(14548)
    gs.wait_heartbeat()
    gs.recv("ATTITUDE", 2.0)
    gs.close()
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0
    proc.stdout.close()
    tlogs = list(tmp_path.glob("*.tlog"))
    assert len(tlogs) == 1
    log = mavutil.mavlink_connection(str(tlogs[0]))
    counts: dict[str, int] = {}
    last_stamp = 0.0
    while (m := log.recv_match()) is not None:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        assert m._timestamp >= last_stamp  # tlog stamps are monotonic
        last_stamp = m._timestamp
    assert counts.get("HEARTBEAT", 0) >= 2
    assert counts.get("ATTITUDE", 0) >= 50  # 50 Hz for more than a second


@pytest.mark.parametrize(
    "args, message",
    [
        (["--speed", "-1"], "positive"),
        (["--home", "100,0,0"], "latitude"),
        (["--home", "abc"], "LAT,LON,ALT"),
        (["--instance", "12"], "instance"),
        (["--param", "NOT_A_PARAM=1"], "unknown parameter"),
        (["--param", "MPC_XY_VEL_MAX=500"], "outside"),
        (["--lockstep-rate", "7"], "divide"),
    ],
)
def test_that_bad_command_line_values_get_a_clear_error(args, message):
    r = subprocess.run([sys.executable, "-m", "sitl", *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert message in r.stderr, r.stderr


def test_that_a_busy_port_is_reported_not_raised(sitl_factory):
    with sitl_factory("--instance", "9", "--no-zenoh"):
        r = subprocess.run([sys.executable, "-m", "sitl", "--instance", "9", "--no-zenoh"], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "cannot bind UDP 127.0.0.1:14589" in r.stderr
    assert "Traceback" not in r.stderr


def test_that_ground_truth_state_arrives_on_zenoh_at_the_configured_rate(sitl_factory):
    endpoint = "tcp/127.0.0.1:17461"
    with sitl_factory("--instance", "9", "--zenoh-listen", endpoint, "--state-rate", "50", "--speed", "2"):
        states: list[VehicleState] = []
        with zenoh.open(zenoh_config(connect=(endpoint,))) as session:
            sub = session.declare_subscriber(state_key("quad9"), lambda s: states.append(VehicleState.decode(s.payload.to_bytes())))
            deadline = time.monotonic() + 10
            while len(states) < 60 and time.monotonic() < deadline:
                time.sleep(0.05)
            sub.undeclare()
    assert len(states) >= 60
    # 50 Hz on the simulated clock, plus every 1/30 s control boundary (the perception frame
    # grid; the clock is steps * 1e6 // 300): exactly those instants, none dropped on loopback
    ts = [st.t_us for st in states]
    boundary = {int(k * 10 * 1e6 // 300) for k in range(ts[0] // 33_333, ts[-1] // 33_333 + 2)}
    want = sorted({t for t in range(ts[0] - ts[0] % 20_000, ts[-1] + 1, 20_000)} | boundary)
    want = [t for t in want if ts[0] <= t <= ts[-1]]
    assert ts == want
    assert all(b.seq == a.seq + 1 for a, b in zip(states, states[1:]))
    last = states[-1]
    assert not last.armed and last.landed
    assert last.pos_ned_m[2] == pytest.approx(-0.046, abs=0.01)  # resting on its legs
    assert sum(q * q for q in last.q_frd_to_ned) == pytest.approx(1.0, abs=1e-9)
