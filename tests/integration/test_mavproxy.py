"""The real MAVProxy console (``mavproxy.py``, unmodified) flies the SITL on the GCS link (14550).

MAVProxy drives a PX4 vehicle with these console commands: ``arm throttle``, ``takeoff ALT``
(MAV_CMD_NAV_TAKEOFF with p7 = ALT, which PX4 reads as AMSL: the vehicle climbs to
``MIS_TAKEOFF_ALT`` and says so), ``long DO_SET_MODE 1 MAIN SUB`` (a raw COMMAND_LONG with
PX4's custom main/sub mode) and ``status GLOBAL_POSITION_INT``. Its ``mode NAME`` command does
not work with PX4 autopilots at all: it hands pymavlink's PX4 mode tuple to ``set_mode``, which
fails before sending (MAVProxy 1.8.75, the same against a real PX4). So landing goes through
``long DO_SET_MODE 1 4 6`` (AUTO.LAND) here.
"""
from __future__ import annotations

import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
INSTANCE, SYSID = 2, 3
MIS_TAKEOFF_ALT_M = 2.5  # sitl.params default
# The SITL at 2x real time: take-off at the PX4-like climb speed takes ~1.5 s of wall time, a
# landing from 2.5 m ~2 s; the deadlines below leave several times that for a loaded machine.


class Console:
    """mavproxy.py on a pipe: write a command, read its output lines."""

    def __init__(self, state_dir: Path) -> None:
        self.p = subprocess.Popen([sys.executable, str(MAVPROXY), "--master=udpin:127.0.0.1:14550", "--nowait",
                                   "--default-modules=mode,arm,cmdlong,misc", f"--state-basedir={state_dir}"],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                  bufsize=1)
        self.lines: queue.Queue[str] = queue.Queue()
        self.log: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.put(line.rstrip())

    def send(self, command: str) -> None:
        assert self.p.stdin is not None
        self.p.stdin.write(command + "\n")
        self.p.stdin.flush()

    def expect(self, pattern: str, timeout_s: float) -> re.Match:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.log.append(line)
            m = re.search(pattern, line)
            if m:
                return m
        raise AssertionError(f"MAVProxy never printed /{pattern}/ in {timeout_s} s; it printed:\n" + "\n".join(self.log[-40:]))

    def relative_alt_m(self) -> float:
        self.send("status GLOBAL_POSITION_INT")
        return int(self.expect(r"GLOBAL_POSITION_INT \{.*relative_alt : (-?\d+)", 5.0).group(1)) / 1000.0

    def close(self) -> None:
        self.p.kill()
        self.p.wait(10)


def test_that_mavproxy_connects_arms_takes_off_and_lands_the_sitl(sitl_factory, tmp_path):
    assert MAVPROXY.is_file(), f"{MAVPROXY} missing: tools/venv.sh installs requirements-gcs.lock"
    with sitl_factory("--instance", str(INSTANCE), "--no-zenoh", "--speed", "2"):
        mp = Console(tmp_path / "mavproxy")
        try:
            mp.expect(rf"Detected vehicle {SYSID}:1", 20.0)
            mp.expect(r"Mode LOITER", 10.0)  # PX4's AUTO_LOITER, decoded by pymavlink's PX4 table
            mp.send("mode")
            mp.expect(r"Available modes:.*OFFBOARD", 5.0)
            mp.send("arm throttle")
            mp.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", 10.0)
            mp.expect(r"^ARMED", 5.0)
            mp.send("takeoff 4")
            mp.expect(r"NAV_TAKEOFF: ACCEPTED", 10.0)
            mp.expect(rf"Using minimum takeoff altitude: {MIS_TAKEOFF_ALT_M:.2f} m", 5.0)
            mp.expect(r"Takeoff complete", 20.0)
            assert mp.relative_alt_m() == pytest.approx(MIS_TAKEOFF_ALT_M, abs=0.2)
            mp.send("long DO_SET_MODE 1 4 6")  # custom mode: main AUTO (4), sub LAND (6)
            mp.expect(r"DO_SET_MODE: ACCEPTED", 10.0)
            mp.expect(r"Mode LAND", 5.0)
            mp.expect(r"^DISARMED", 30.0)  # landed, then auto-disarm (COM_DISARM_LAND)
            assert abs(mp.relative_alt_m()) < 0.2
            assert (tmp_path / "mavproxy" / "mav.tlog").stat().st_size > 0  # MAVProxy's own telemetry log
        finally:
            mp.close()
