"""The companion's command step with a stand-in autopilot link and frame source (the real
ONNX runtime): the policy runs once per frame, keep-alive resends repeat its command."""
from __future__ import annotations

import logging
import sys
import time

import numpy as np
import pytest

from autopilot_bridge.companion import Companion, Phase
from autopilot_bridge.config import CompanionConfig
from autopilot_bridge.frames import Frame
from autopilot_bridge.telemetry import Telemetry
from tests.conftest import ROOT

SIZE = 32


class _Link:
    def __init__(self) -> None:
        self.tel = Telemetry(sysid=1, mode=(6, 0), pos_ned_m=(5.0, 0.0, -3.0), vel_ned_m_s=(5.0, 0.0, 0.0),
                             sim_ms=10_000, last_rx_wall=time.monotonic())
        self.sent: list[tuple[int, float, float, float]] = []

    def setpoint(self, time_boot_ms: int, vx: float, vy: float, z_ned_m: float, yaw_rad: float = 0.0) -> None:
        self.sent.append((time_boot_ms, vx, vy, z_ned_m))

    def statustext(self, severity: int, text: str) -> None:
        pass

    def close(self) -> None:
        pass


class _Frames:
    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    import torch

    from policy.export import export_onnx
    from policy.model import StudentConfig, StudentNet

    torch.manual_seed(5)
    return export_onnx(StudentNet(StudentConfig(variant="fusion", image_size_px=SIZE)), tmp_path_factory.mktemp("m") / "s.onnx")


def _frame(seq: int, t_us: int, rng: np.random.Generator) -> Frame:
    d = np.repeat(rng.uniform(0, 1, (1, SIZE, SIZE)).astype(np.float32), 3, axis=0)
    b = np.repeat((rng.uniform(0, 1, (1, SIZE, SIZE)) > 0.8).astype(np.float32), 3, axis=0)
    return Frame(seq, t_us, d, b, time.perf_counter())


def test_that_the_policy_runs_once_per_frame_and_a_resend_repeats_its_command(model):
    link = _Link()
    comp = Companion(CompanionConfig(model=model, speed_m_s=5.0), link=link, frames=_Frames())
    comp._enter(Phase.FLY)  # frames that arrive from now on are timed
    calls = []
    run = comp.runtime.velocity_command
    comp.runtime.velocity_command = lambda *a: calls.append(a[0]) or run(*a)
    rng = np.random.default_rng(0)
    f1, f2 = _frame(1, 9_990_000, rng), _frame(2, 10_000_000, rng)
    comp._send(time.monotonic(), f1)
    comp._send(time.monotonic(), f1)  # no new frame within the period: the keep-alive resend
    # the vehicle has turned by the next frame: a new state through the state MLP (a random-init
    # backbone at 32 px barely tells two noise images apart, so the images alone need not differ)
    link.tel.vel_ned_m_s = (3.0, 2.5, 0.0)
    comp._send(time.monotonic(), f2)
    assert len(calls) == 2 and calls[0] is f1.depth and calls[1] is f2.depth
    (s1, *v1), (s1b, *v1b), (s2, *v2) = link.sent
    assert s1 == s1b == 9_990 and s2 == 10_000  # stamped with each frame's capture time, ms
    assert v1 == v1b and v1 != v2 and v1[2] == -3.0  # the same command again; altitude held
    assert abs(np.hypot(v1[0], v1[1]) - 5.0) < 1e-4  # unit xy direction scaled by v_set
    assert len(comp.frame_to_setpoint_s) == 2 and all(x >= 0 for x in comp.frame_to_setpoint_s)
    # the policy's share of each frame's latency: the one call it timed, within the whole
    assert len(comp.policy_wall_s) == 2 and all(0 < p <= t for p, t in zip(comp.policy_wall_s, comp.frame_to_setpoint_s))


def test_that_frames_the_policy_does_not_fly_get_a_shadow_decision_whose_command_is_dropped(model):
    # before the policy flies, each new frame still runs it once (warm for the first decision),
    # after the hold setpoint; nothing of it is sent, counted or kept in the flight's history
    link = _Link()
    comp = Companion(CompanionConfig(model=model, speed_m_s=5.0), link=link, frames=_Frames())
    comp._enter(Phase.PRE_OFFBOARD)
    calls = []
    run = comp.runtime.velocity_command
    comp.runtime.velocity_command = lambda *a: calls.append(a[0]) or run(*a)
    rng = np.random.default_rng(1)
    f1, f2, f3 = _frame(1, 9_960_000, rng), _frame(2, 9_990_000, rng), _frame(3, 10_000_000, rng)
    comp._send(time.monotonic(), f1)
    comp._send(time.monotonic(), f1)  # a keep-alive resend: no second shadow decision
    comp._send(time.monotonic(), f2)
    assert len(calls) == 2 and calls[0] is f1.depth and calls[1] is f2.depth
    assert [v[1:3] for v in link.sent] == [(0.0, 0.0)] * 3  # hold setpoints only
    assert comp.decisions == 0 and comp.history.last_t_us is None and not comp.frame_to_setpoint_s
    comp._enter(Phase.FLY)
    comp._send(time.monotonic(), f3)  # the policy flies it: one call, no shadow besides
    assert len(calls) == 3 and calls[2] is f3.depth and comp.decisions == 1
    assert abs(np.hypot(*link.sent[-1][1:3]) - 5.0) < 1e-4


def test_that_the_keep_warm_run_is_due_its_lead_before_the_next_frame_and_once_per_frame(model):
    comp = Companion(CompanionConfig(model=model, keep_warm_lead_ms=8.0), link=_Link(), frames=_Frames())
    comp._note_arrival(10.0)
    comp._note_arrival(10.0333)
    assert comp._warm_at == float("inf")  # no arrival period known yet
    for t in (10.0667, 10.1333, 10.1667):  # one frame late by a period
        comp._note_arrival(t)
    # the median of the periods (33.3 ms, not the 66.7 ms gap), less the lead, after the last arrival
    assert comp._warm_at == pytest.approx(10.1667 + 0.0333 - 0.008, abs=1e-4)
    comp._keep_warm(_frame(5, 10_166_700, np.random.default_rng(2)))  # it ran: none due until the next frame
    assert comp._warm_at == float("inf") and comp.keep_warm_runs == 1
    off = Companion(CompanionConfig(model=model, keep_warm_lead_ms=0.0), link=_Link(), frames=_Frames())
    for t in (1.0, 1.1, 1.2, 1.3):
        off._note_arrival(t)
    assert off._warm_at == float("inf")
    with pytest.raises(ValueError, match="keep_warm_lead_ms"):
        CompanionConfig(model=model, keep_warm_lead_ms=-1.0)


class _Autopilot(_Link):
    """Healthy and ready, accepting every command (records them)."""

    def __init__(self) -> None:
        super().__init__()
        self.tel.healthy, self.tel.home, self.tel.pos_ms, self.tel.mode = True, True, 0, (0, 0)
        self.commands: list[int] = []

    def set_param(self, name: str, value: float) -> None:
        pass

    def command(self, cmd: int, *params: float) -> int:
        from autopilot_bridge.telemetry import M

        self.commands.append(cmd)
        return M.MAV_RESULT_ACCEPTED


class _OneFrame(_Frames):
    def __init__(self) -> None:
        self.frame = None

    def latest(self):
        return self.frame


def test_that_the_companion_neither_answers_nor_arms_before_perception_s_first_frame(model):
    """No setpoint (a lockstep clock stands) and no take-off before a frame; then both."""
    from autopilot_bridge.telemetry import M

    link, frames = _Autopilot(), _OneFrame()
    comp = Companion(CompanionConfig(model=model, speed_m_s=5.0), link=link, frames=frames)
    for _ in range(3):
        comp._advance(time.monotonic())
        comp._send(time.monotonic(), frames.latest())
    assert comp.phase == Phase.WAIT_HEALTH and link.sent == [] and link.commands == []
    frames.frame = _frame(1, 0, np.random.default_rng(1))
    comp._advance(time.monotonic())
    comp._send(time.monotonic(), frames.latest())
    assert comp.phase == Phase.TAKEOFF
    assert link.commands == [M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_COMPONENT_ARM_DISARM]
    assert [s[0] for s in link.sent] == [0]  # answered, stamped with the frame's capture time


def test_that_the_companion_holds_on_frames_of_another_camera_and_says_why(model, caplog):
    """Frames from a camera other than the model's get no policy command: the companion holds,
    logs the full reason once and tells the ground station the two sizes in one STATUSTEXT
    (50 bytes, as AutopilotLink.statustext cuts it). Before take-off it refuses to fly at all."""
    from autopilot_bridge.companion import CompanionError
    from perception.camera import DEFAULT_CAMERA

    texts: list[str] = []
    link = _Link()
    link.statustext = lambda severity, text: texts.append(text.encode()[:50].decode())  # type: ignore[method-assign]
    comp = Companion(CompanionConfig(model=model, speed_m_s=5.0), link=link, frames=_Frames())
    f = _frame(1, 0, np.random.default_rng(2))
    native = (DEFAULT_CAMERA.width_px, DEFAULT_CAMERA.height_px)
    ok = Frame(f.seq, f.t_us, f.depth, f.bem, f.arrival_s, native)
    assert np.hypot(*comp._policy_velocity(ok)) == pytest.approx(5.0, rel=1e-5)
    half = Frame(f.seq, f.t_us, f.depth, f.bem, f.arrival_s, (native[0] // 2, native[1] // 2))
    assert np.hypot(*comp._policy_velocity(half)) == pytest.approx(5.0, rel=1e-5)  # the same field of view
    square = Frame(f.seq, f.t_us, f.depth, f.bem, f.arrival_s, (224, 224))
    with caplog.at_level(logging.ERROR, logger="autopilot_bridge.companion"):
        assert comp._policy_velocity(square) is None and comp._policy_velocity(square) is None
    assert texts == [f"companion hold: cam 224x224, model {native[0]}x{native[1]}"]
    assert [r.getMessage()[:29] for r in caplog.records] == ["frames come from a 224x224 ca"]  # once, in full
    assert np.hypot(*comp._policy_velocity(ok)) == pytest.approx(5.0, rel=1e-5)  # the model's camera again

    link2, frames = _Autopilot(), _OneFrame()  # healthy, home set: ready to take off but for the camera
    link2.statustext = lambda severity, text: texts.append(text)  # type: ignore[method-assign]
    comp2 = Companion(CompanionConfig(model=model, speed_m_s=5.0), link=link2, frames=frames)
    frames.frame = square
    w, h = native
    with pytest.raises(CompanionError, match=rf"not the model's camera \(cam 224x224, model {w}x{h}\): run perception "
                                             rf"with --width {w} --height {h}"):
        comp2._advance(time.monotonic())
    assert link2.commands == [] and comp2.phase == Phase.WAIT_HEALTH  # no take-off, no arming
    assert texts[-1] == f"companion: cam 224x224, model {w}x{h}"


_IMPORT_PROBE = """
import math, sys
from pathlib import Path
import numpy as np
import autopilot_bridge.__main__
from autopilot_bridge.companion import Companion
from autopilot_bridge.config import CompanionConfig
comp = Companion(CompanionConfig(model=Path(sys.argv[1]), mavlink_url="udpin:127.0.0.1:14799", vehicle="quadprobe",
                                 zenoh_connect=("tcp/127.0.0.1:17799",), speed_m_s=5.0))
comp.link.tel.pos_ned_m, comp.link.tel.vel_ned_m_s = (1.0, 0.5, -3.0), (4.0, 0.2, 0.0)
s = comp.runtime.image_size_px
class Frame:
    t_us = 0
    camera_px = None
    depth = np.full((3, s, s), 0.5, np.float32)
    bem = np.zeros((3, s, s), np.float32)
vx, vy = comp._policy_velocity(Frame())
comp.close()
print(round(math.hypot(vx, vy), 6))
print(" ".join(sorted({m.split(".")[0] for m, mod in list(sys.modules.items())
                       if "site-packages" in str(getattr(mod, "__file__", None) or "")})))
print(" ".join(sorted(m for m in sys.modules if m.split(".")[0] in ("sitl", "perception", "policy", "autopilot_bridge"))))
"""


def test_that_the_companion_runs_a_decision_with_numpy_onnxruntime_pymavlink_and_zenoh_only(model):
    """Issue #6: torch, JSBSim and the renderer are never imported by the companion. A fresh
    interpreter builds the companion (MAVLink link, Zenoh session, ONNX runtime) and makes one
    policy decision; then every third-party package and every project module it loaded is listed."""
    import subprocess

    r = subprocess.run([sys.executable, "-c", _IMPORT_PROBE, str(model)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    speed, third_party, ours = r.stdout.strip().splitlines()
    assert float(speed) == 5.0  # a unit xy direction times v_set: the decision ran
    # fastcrc is pymavlink's CRC dependency; _distutils_hack is setuptools' site hook
    assert set(third_party.split()) <= {"numpy", "onnxruntime", "pymavlink", "zenoh", "fastcrc", "_distutils_hack"}, third_party
    assert {"numpy", "onnxruntime", "pymavlink", "zenoh"} <= set(third_party.split())
    assert set(ours.split()) <= {"autopilot_bridge", "autopilot_bridge.__main__", "autopilot_bridge.companion",
                                 "autopilot_bridge.config", "autopilot_bridge.frames", "autopilot_bridge.telemetry",
                                 "perception", "perception.msgs", "policy", "policy.camera_contract", "policy.features", "policy.history",
                                 "policy.runtime",
                                 "sitl", "sitl.bus", "sitl.msgs"}, ours


def test_that_the_frame_wait_wakes_on_a_new_frame_and_on_a_readable_link():
    """LatestFrame.wait over a real Zenoh session on loopback: a published frame wakes it (True,
    and the frame is the latest), a readable descriptor (the MAVLink socket's stand-in) wakes it
    without a frame (False), and a frame is reported once."""
    import socket

    import zenoh

    from autopilot_bridge.frames import LatestFrame
    from perception.msgs import PerceptionFrame
    from sitl.bus import zenoh_config

    endpoint = "tcp/127.0.0.1:17491"
    frames = LatestFrame("quadw", listen=(endpoint,))
    a, b = socket.socketpair()
    try:
        with zenoh.open(zenoh_config(connect=(endpoint,))) as session:
            pub = session.declare_publisher("fusionfly/quadw/perception/frame")
            msg = PerceptionFrame.from_network_input(7, 233_333, (1.0, 0.0, -3.0), (1.0, 0.0, 0.0, 0.0),
                                                     np.full((SIZE, SIZE), 0.5), np.zeros((SIZE, SIZE)),
                                                     width_px=320, height_px=240, n_subframes=3,
                                                     depth_min_m=0.1, depth_max_m=20.0)
            deadline = time.monotonic() + 10.0
            while frames.latest() is None:  # the subscription is matched once a put arrives
                assert time.monotonic() < deadline, "no frame arrived over loopback"
                pub.put(msg.encode())
                frames.wait(0.05, (a.fileno(),))
            assert frames.latest().seq == 7 and frames.latest().t_us == 233_333
            for _ in range(50):  # let puts still in flight arrive
                if not frames.wait(0.2, (a.fileno(),)):
                    break
            b.send(b"x")  # telemetry arrives: the wait ends, with no new frame
            t0 = time.monotonic()
            assert frames.wait(30.0, (a.fileno(),)) is False and time.monotonic() - t0 < 15.0
            a.recv(1)
            pub.put(PerceptionFrame.from_network_input(8, 266_667, (1.2, 0.0, -3.0), (1.0, 0.0, 0.0, 0.0),
                                                       np.full((SIZE, SIZE), 0.5), np.zeros((SIZE, SIZE)),
                                                       width_px=320, height_px=240, n_subframes=3,
                                                       depth_min_m=0.1, depth_max_m=20.0).encode())
            assert frames.wait(30.0, (a.fileno(),)) is True and frames.latest().seq == 8
            assert frames.wait(0.05, (a.fileno(),)) is False  # nothing new since: reported once
            pub.undeclare()
    finally:
        frames.close()
        a.close()
        b.close()
