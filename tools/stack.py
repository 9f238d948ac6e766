"""The deployed stack as child processes: SITL, perception and companion, started in order and
stopped together, and :class:`FlightWatch`, which judges the flight from the SITL's ground truth.
Used by ``tools/fly``, ``tools/bench companion`` and the full-stack tests, so all of them launch
exactly the same command lines and end a flight by the same rules.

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
import threading
import time
from pathlib import Path
from typing import IO

ROOT = Path(__file__).resolve().parent.parent

__all__ = ["Stack", "StackError", "FlightWatch"]


class StackError(RuntimeError):
    """A child process failed to come up; the message names it and its log."""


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

    def wait_for_frame(self, timeout_s: float = 60.0) -> None:
        """Block until the perception process has published a frame (its event model has
        started). In lockstep the SITL's clock stands still until someone answers it, so starting
        the companion only after this makes every flight begin with perception's reset at the
        same instant (t = 0): the flight is then a function of the scene and the model only,
        whatever the processes' start-up times (otherwise the companion's setpoints advance the
        clock while perception is still starting, and its event references begin later)."""
        import zenoh

        from perception.msgs import frame_key
        from sitl.bus import zenoh_config

        got = threading.Event()
        session = zenoh.open(zenoh_config(connect=(self.endpoint,)))
        try:
            sub = session.declare_subscriber(frame_key(self.vehicle), lambda _: got.set())
            deadline = time.monotonic() + timeout_s
            while not got.wait(0.05):
                p = self.procs.get("perception")
                if p is not None and p.poll() is not None:
                    raise StackError(f"perception exited with code {p.returncode} before its first frame (see perception.log)")
                if time.monotonic() > deadline:
                    raise StackError(f"no perception frame within {timeout_s:g} s (see perception.log)")
            sub.undeclare()
        finally:
            session.close()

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


class FlightWatch:
    """Ground truth of a flight from the SITL's Zenoh state, judged by the course rules (the
    in-process runner's): collision, leaving the course box while flying, or x >= goal."""

    def __init__(self, stack: Stack, course, goal_x_m: float = 60.0) -> None:
        import zenoh

        from sitl.bus import zenoh_config
        from sitl.msgs import VehicleState, state_key

        self.course, self.goal_x_m = course, goal_x_m
        self.states: list = []
        self.wall_s: list[float] = []  # arrival of each state, monotonic s since the watch opened
        self._t0 = time.monotonic()
        self._lock = threading.Lock()
        self._decode = VehicleState.decode
        self._session = zenoh.open(zenoh_config(connect=(stack.endpoint,)))
        self._sub = self._session.declare_subscriber(state_key(stack.vehicle), self._on_state)

    def _on_state(self, sample) -> None:
        st = self._decode(sample.payload.to_bytes())
        with self._lock:
            self.states.append(st)
            self.wall_s.append(time.monotonic() - self._t0)

    def latest(self):
        with self._lock:
            return self.states[-1] if self.states else None

    def outcome(self) -> tuple[str, str] | None:
        """(outcome, detail) once the flight has ended, else None."""
        st = self.latest()
        if st is None:
            return None
        x, y, alt = st.pos_ned_m[0], st.pos_ned_m[1], -st.pos_ned_m[2]
        if st.collided:
            return "collision", f"at x = {x:.1f} m"
        if not st.landed and not self.course.contains(st.pos_ned_m):
            return "out_of_bounds", f"at ({x:.1f}, {y:.1f}, {alt:.1f})"
        if x >= self.goal_x_m:
            return "success", f"x = {self.goal_x_m:g} m at t = {st.t_us / 1e6:.1f} s"
        return None

    def close(self) -> None:
        self._sub.undeclare()
        self._session.close()
