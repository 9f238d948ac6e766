"""Shared fixtures: real SITL processes on loopback."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pytest

ROOT = Path(__file__).resolve().parents[1]


class SitlProcess:
    def __init__(self, proc: subprocess.Popen, lines: list[str]) -> None:
        self.proc = proc
        self.banner = lines
        self.output = ""  # everything it printed, filled in when it has stopped


@contextmanager
def run_sitl(*args: str, ready_timeout_s: float = 30.0) -> Iterator[SitlProcess]:
    """Start ``python -m sitl`` as a real process; stop it with SIGINT and require exit code 0."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        start_new_session=True,
    )
    lines: list[str] = []
    deadline = time.monotonic() + ready_timeout_s
    try:
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                raise RuntimeError(f"SITL exited early (rc={proc.poll()}): {''.join(lines)}")
            lines.append(line)
            if line.startswith("MAVLink GCS link"):
                break
        else:
            raise RuntimeError(f"SITL not ready after {ready_timeout_s} s: {''.join(lines)}")
        handle = SitlProcess(proc, lines)
        yield handle
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                pytest.fail("SITL did not stop within 15 s of SIGINT")
        rest = proc.stdout.read()
        proc.stdout.close()
    output = "".join(lines) + rest
    handle.output = output
    assert proc.returncode == 0, f"SITL exit code {proc.returncode}: {output}"
    assert "Traceback" not in output, output


@pytest.fixture
def sitl_factory():
    return run_sitl
