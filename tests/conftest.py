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


class StackProcess:
    """A started ``python -m <package>``: its Popen, banner lines and (after exit) all output."""

    def __init__(self, proc: subprocess.Popen, lines: list[str]) -> None:
        self.proc = proc
        self.banner = lines
        self.output = ""  # everything it printed, filled in when it has stopped


@contextmanager
def run_module(module: str, *args: str, ready_prefix: str, ready_timeout_s: float = 40.0) -> Iterator[StackProcess]:
    """Start ``python -m <module>`` as a real process and wait for a line starting with
    ``ready_prefix``; stop it with SIGINT and require exit code 0 and no traceback."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", module, *args],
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
                raise RuntimeError(f"{module} exited early (rc={proc.poll()}): {''.join(lines)}")
            lines.append(line)
            if line.startswith(ready_prefix):
                break
        else:
            raise RuntimeError(f"{module} not ready after {ready_timeout_s} s: {''.join(lines)}")
        handle = StackProcess(proc, lines)
        yield handle
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
                pytest.fail(f"{module} did not stop within 15 s of SIGINT")
        rest = proc.stdout.read()
        proc.stdout.close()
    output = "".join(lines) + rest
    handle.output = output
    assert proc.returncode == 0, f"{module} exit code {proc.returncode}: {output}"
    assert "Traceback" not in output, output


def run_sitl(*args: str, ready_timeout_s: float = 30.0):
    """``python -m sitl``: ready once it has printed its GCS link line."""
    return run_module("sitl", *args, ready_prefix="MAVLink GCS link", ready_timeout_s=ready_timeout_s)


@pytest.fixture
def sitl_factory():
    return run_sitl
