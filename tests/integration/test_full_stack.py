"""Companion issue acceptance: SITL + perception + companion as real processes on loopback."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from policy.export import export_onnx
from policy.frames import SensorFrames
from policy.model import StudentConfig, StudentNet
from policy.runner import FlightConfig, fly
from policy.runtime import OnnxPolicyRuntime
from policy.student import StudentPolicy
from perception.sensor_head import SensorHeadConfig
from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))
from stack import FlightWatch, Stack, StackError  # noqa: E402  (tools/stack.py: the same launch as tools/fly)

SIZE = 32
SCENE = "forest:2000002"


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    """A small depth-only student: its frames depend on the pose alone, so runs can be compared."""
    import torch

    torch.manual_seed(3)
    return export_onnx(StudentNet(StudentConfig(variant="depth_only", image_size_px=SIZE)), tmp_path_factory.mktemp("m") / "s.onnx")


@pytest.fixture(scope="module")
def history_model_path(tmp_path_factory):
    """The same, with a frame history (policy.history): channels = now, 0.5 s and 1 s ago."""
    import torch

    torch.manual_seed(3)
    cfg = StudentConfig(variant="depth_only", image_size_px=SIZE, history_frames=3, history_step_s=0.5)
    return export_onnx(StudentNet(cfg), tmp_path_factory.mktemp("mh") / "h.onnx")


def _fly_tool(out: Path, model: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "tools" / "fly"), "--out", str(out), "--model", str(model), *args],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)


def test_that_the_full_stack_flies_a_seeded_course_in_lockstep_and_writes_the_flight_folder(tmp_path, model_path):
    out = tmp_path / "flight"
    r = _fly_tool(out, model_path, "--scene", SCENE, "--speed-mps", "5", "--lockstep", "--instance", "3", "--timeout", "240")
    assert r.returncode in (0, 4), r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    for name in ("record.parquet", "record.csv", "flight.png", "sitl.log", "perception.log", "companion.log"):
        assert (out / name).is_file(), name
    assert list(out.glob("sitl*.tlog"))
    rec = pd.read_parquet(out / "record.parquet")
    assert len(rec[rec.nav_state == 14]) > 50, "the companion never flew the vehicle in OFFBOARD"
    assert rec.armed.any() and (-rec.z_m).max() > 2.5  # it took off to the course altitude
    assert summary["outcome"] in ("success", "collision", "out_of_bounds", "timeout")
    assert f"outcome: {summary['outcome']}" in r.stdout
    # the same --out again is refused before anything starts, and the saved flight is untouched
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    again = _fly_tool(out, model_path, "--scene", SCENE, "--lockstep", "--instance", "3")
    assert again.returncode == 2 and "flight folder already exists" in again.stderr, again.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


@pytest.mark.parametrize("which", ["one_frame", "frame_history"])
def test_that_a_lockstep_multi_process_flight_matches_the_in_process_runner(tmp_path, request, which):
    """Same scene, same model: the transport must not change the flight. An obstacle-free course
    keeps the policy's input a smooth function of the pose, so the comparison measures the
    transport (MAVLink float32 telemetry, Zenoh frames, the take-off choreography), not chaos.
    A model with a frame history must fly in the stack as in the runner (the companion stacks its
    frames; a shape or clock error there would hold the vehicle and part the flights). This
    untrained network's output hardly depends on its input, so the test does not tell which
    earlier frames were picked: tests/unit/test_history.py checks that rule."""
    from sitl.world import Scene, save_scene

    model_path = request.getfixturevalue("model_path" if which == "one_frame" else "history_model_path")
    scene = Scene(kind="static")
    path = tmp_path / "empty.json"
    save_scene(scene, path)
    out = tmp_path / "flight"
    r = _fly_tool(out, model_path, "--scene", str(path), "--speed-mps", "5", "--lockstep", "--instance", "5", "--timeout", "240")
    assert r.returncode in (0, 4), r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    multi = pd.read_parquet(out / "record.parquet")
    multi = multi[multi.nav_state == 14].sort_values("t_s")
    policy = StudentPolicy(OnnxPolicyRuntime(model_path))
    res = fly(policy, scene, FlightConfig(speed_m_s=5.0), frame_source=SensorFrames(scene, SensorHeadConfig(network_size_px=SIZE)))
    assert res.outcome.value == summary["outcome"]
    # Displacement since OFFBOARD began, at equal elapsed simulated time (the clocks differ by the
    # take-off choreography: the companion streams 0.5 s before switching, the runner settles).
    ref = res.record
    tau_ref = ref.t_s.to_numpy() - ref.t_s.iloc[0]
    tau_multi = multi.t_s.to_numpy() - multi.t_s.iloc[0]
    taus = np.linspace(0.0, min(tau_ref[-1], tau_multi[-1]) - 0.1, 30)
    assert taus[-1] > 1.0
    worst = 0.0
    for col in ("x_m", "y_m", "z_m"):
        d_ref = np.interp(taus, tau_ref, ref[col] - ref[col].iloc[0])
        d_multi = np.interp(taus, tau_multi, multi[col] - multi[col].iloc[0])
        worst = max(worst, float(np.max(np.abs(d_ref - d_multi))))
    assert worst < 0.3, f"multi-process and in-process flights differ by {worst:.2f} m"  # stated tolerance


def test_that_mavsdk_sees_offboard_flight_and_stale_frames_make_the_companion_hold(tmp_path, model_path):
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.telemetry.telemetry import FlightMode, Telemetry

    logs = tmp_path
    stack = Stack(logs, instance=4)
    procs = stack.procs
    mav = None
    try:
        stack.start_sitl("static:2000004")
        # a 160x120 camera keeps perception comfortably real time on a loaded 2-core machine
        stack.start_perception(SIZE, "--width", "160", "--height", "120")
        stack.start_companion(model_path, 3.0, "-v")
        mav = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        mav.add_any_connection("udpin://127.0.0.1:14550")
        system = mav.first_autopilot(20.0)
        assert system is not None
        tel = Telemetry(system)
        deadline = time.monotonic() + 60
        while tel.flight_mode() != FlightMode.OFFBOARD and time.monotonic() < deadline:
            time.sleep(0.1)
        assert tel.flight_mode() == FlightMode.OFFBOARD
        n0 = tel.position_velocity_ned().position.north_m
        time.sleep(2.0)
        pv = tel.position_velocity_ned()
        assert tel.flight_mode() == FlightMode.OFFBOARD
        assert abs(pv.position.north_m - n0) > 1.0 or abs(pv.position.east_m) > 1.0  # it is moving
        speed_before = math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s)
        assert speed_before > 1.0
        # perception freezes mid-flight
        procs["perception"].send_signal(signal.SIGSTOP)
        t_stop = time.monotonic()
        time.sleep(2.0)
        pv = tel.position_velocity_ned()
        assert math.hypot(pv.velocity.north_m_s, pv.velocity.east_m_s) < 0.5  # braked to a hold
        assert tel.flight_mode() == FlightMode.OFFBOARD  # the companion holds; no failsafe needed
        assert time.monotonic() - t_stop < 5.0
        procs["perception"].send_signal(signal.SIGCONT)
    finally:
        if mav is not None:
            mav.destroy()
        codes = stack.stop(grace_s=20.0)
    companion_log = (logs / "companion.log").read_text()
    assert "companion hold" in companion_log or "holding: perception frame" in companion_log, companion_log
    assert codes["sitl"] == 0 and codes["perception"] == 0, codes


def test_that_a_lockstep_clock_stands_at_zero_until_perception_has_started(tmp_path, model_path):
    """Until someone answers it, a lockstep SITL's clock stands at t = 0, and the companion answers
    nothing before perception's first frame, even when it is started first. So perception's event
    model always starts at t = 0 and a lockstep flight does not depend on how fast the processes
    came up (before, a slow perception start changed the BEMs, and the flight, of a fusion model).
    tools/fly also starts the companion only after that frame (Stack.wait_for_frame)."""
    import zenoh

    from perception.msgs import PerceptionFrame, frame_key
    from sitl.bus import zenoh_config
    from sitl.world import scene_from_spec

    stack = Stack(tmp_path, instance=9)
    watch = session = None
    frames: list[int] = []
    waited: list[BaseException | None] = []
    try:
        stack.start_sitl("static:2000004", "--lockstep")
        watch = FlightWatch(stack, scene_from_spec("static:2000004").course)
        session = zenoh.open(zenoh_config(connect=(stack.endpoint,)))
        session.declare_subscriber(frame_key(stack.vehicle), lambda s: frames.append(PerceptionFrame.decode(s.payload.to_bytes()).t_us))
        stack.start_perception(SIZE, "--width", "160", "--height", "120", "--lockstep")
        stack.procs["perception"].send_signal(signal.SIGSTOP)  # a perception process that is slow to start

        def wait() -> None:
            try:
                stack.wait_for_frame(timeout_s=90.0)
                waited.append(None)
            except BaseException as e:  # noqa: BLE001  (reported by the assertion below)
                waited.append(e)

        waiter = threading.Thread(target=wait, daemon=True)
        waiter.start()
        stack.start_companion(model_path, 5.0)  # the wrong order, on purpose
        time.sleep(5.0)
        assert waiter.is_alive() and not frames  # still waiting for perception's first frame
        assert stack.procs["companion"].poll() is None  # the companion is up, and waits for it too
        assert watch.states and all(st.t_us == 0 for st in watch.states)  # the SITL's clock stood still
        stack.procs["perception"].send_signal(signal.SIGCONT)
        waiter.join(90.0)
        assert waited == [None], waited
        assert frames[0] == 0  # the event model started at t = 0
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and max(st.t_us for st in watch.states) < 1_000_000:
            time.sleep(0.1)
        assert max(st.t_us for st in watch.states) >= 1_000_000  # the companion answers the clock now
        # a perception process that dies is reported by name instead of waiting forever
        stack.procs["perception"].kill()
        stack.procs["perception"].wait()
        with pytest.raises(StackError, match="perception exited"):
            stack.wait_for_frame(timeout_s=30.0)
    finally:
        if session is not None:
            session.close()
        if watch is not None:
            watch.close()
        stack.stop(grace_s=20.0)
