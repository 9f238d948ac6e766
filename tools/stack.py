"""The deployed stack as child processes: SITL, perception and companion, started in order and
stopped together. Used by ``tools/fly``, ``tools/bench companion`` and the full-stack tests, so
all three launch exactly the same command lines.

Instance ``n`` shifts every port like PX4 SITL: MAVLink API link 14540 + n (the companion's
``udpin``), GCS link 14550 (QGC, MAVProxy, MAVSDK), Zenoh router ``tcp/127.0.0.1:17450 + n``
(the SITL listens, the others connect), vehicle name ``quad<n>``. Each child runs in its own
session (Ctrl-C in the terminal reaches only the parent, which then stops them in reverse
order with SIGINT, then SIGKILL after a grace period) and logs to ``<logs>/<name>.log``.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO

ROOT = Path(__file__).resolve().parent.parent

__all__ = ["Stack"]


class Stack:
    def __init__(self, logs: Path, instance: int = 0) -> None:
        self.logs = Path(logs)
        self.instance = instance
        self.endpoint = f"tcp/127.0.0.1:{17450 + instance}"
        self.vehicle = f"quad{instance}"
        self.procs: dict[str, subprocess.Popen] = {}
        self._files: list[IO] = []

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        """``python -m <args>`` as child ``name``."""
        log = open(self.logs / f"{name}.log", "w")
        self._files.append(log)
        p = subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.procs[name] = p
        return p

    def start_sitl(self, scene: str, *extra: str, settle_s: float = 1.0) -> subprocess.Popen:
        """The SITL with ``scene``, the Zenoh listener and ``extra`` options (pacing, logs)."""
        p = self.start("sitl", ["sitl", "--instance", str(self.instance), "--scene", scene,
                                "--zenoh-listen", self.endpoint, *extra])
        time.sleep(settle_s)  # its Zenoh listener is up before the others connect
        return p

    def start_perception(self, size_px: int, *extra: str) -> subprocess.Popen:
        return self.start("perception", ["perception", "--vehicle", self.vehicle, "--zenoh-connect", self.endpoint,
                                         "--size", str(size_px), *extra])

    def start_companion(self, model: Path, speed_mps: float, *extra: str) -> subprocess.Popen:
        return self.start("companion", ["autopilot_bridge", "--model", str(model),
                                        "--mavlink", f"udpin:127.0.0.1:{14540 + self.instance}",
                                        "--vehicle", self.vehicle, "--zenoh-connect", self.endpoint,
                                        "--speed-mps", str(speed_mps), *extra])

    def failed(self) -> tuple[str, int] | None:
        """(name, exit code) of a child that ended on its own (the companion may end with 0)."""
        for name, p in self.procs.items():
            rc = p.poll()
            if rc is not None and not (name == "companion" and rc == 0):
                return name, rc
        return None

    def stop(self, grace_s: float = 15.0) -> dict[str, int]:
        """SIGINT to every running child, last started first (SIGCONT first, in case one was
        stopped); SIGKILL after ``grace_s``."""
        for p in reversed(list(self.procs.values())):
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGCONT)
                    p.send_signal(signal.SIGINT)
                except ProcessLookupError:
                    pass
        codes = {}
        for name, p in self.procs.items():
            try:
                codes[name] = p.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = p.wait()
        for f in self._files:
            f.close()
        self._files.clear()
        return codes

    def __enter__(self) -> "Stack":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
