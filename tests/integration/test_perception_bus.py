"""Issue 3 acceptance (bus): the real SITL with a scene, the real perception process and
subscribers on loopback, multicast scouting off (explicit endpoints)."""
from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest
import zenoh

from perception.msgs import PerceptionFrame, frame_key
from sitl.bus import zenoh_config
from sitl.msgs import VehicleState, scene_key, state_key
from sitl.world import TEST_SEEDS, generate_scene, scene_from_json, scene_to_json
from tests.conftest import ROOT, run_module

INSTANCE = 6
VEHICLE = f"quad{INSTANCE}"
SEED = TEST_SEEDS.start + 3
ENDPOINT = "tcp/127.0.0.1:17473"


def run_perception(*args: str, ready_timeout_s: float = 40.0):
    """``python -m perception`` as a real process; stopped with SIGINT, exit code 0 required."""
    return run_module("perception", *args, ready_prefix="Zenoh", ready_timeout_s=ready_timeout_s)


@pytest.fixture(scope="module")
def stack():
    """SITL (scene, Zenoh listening) + perception (connecting), shared by the tests below."""
    from tests.conftest import run_sitl

    with run_sitl("--instance", str(INSTANCE), "--scene", f"static:{SEED}", "--zenoh-listen", ENDPOINT,
                  "--state-rate", "50"):
        with run_perception("--vehicle", VEHICLE, "--zenoh-connect", ENDPOINT, "--size", "96"):
            yield


class _Recorder:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.states: dict[int, VehicleState] = {}
        self.frames: list[PerceptionFrame] = []

    def on_state(self, sample: zenoh.Sample) -> None:
        st = VehicleState.decode(sample.payload.to_bytes())
        with self.lock:
            self.states[st.t_us] = st

    def on_frame(self, sample: zenoh.Sample) -> None:
        fr = PerceptionFrame.decode(sample.payload.to_bytes())
        with self.lock:
            self.frames.append(fr)


def _wait(cond, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


def test_that_frames_carry_the_timestamp_and_pose_of_the_state_they_were_rendered_from(stack):
    rec = _Recorder()
    with zenoh.open(zenoh_config(connect=(ENDPOINT,))) as session:
        subs = [session.declare_subscriber(state_key(VEHICLE), rec.on_state),
                session.declare_subscriber(frame_key(VEHICLE), rec.on_frame)]
        _wait(lambda: len(rec.frames) >= 15, 20.0)
        time.sleep(0.1)  # the states of the last frames have arrived
        for s in subs:
            s.undeclare()
    with rec.lock:
        frames, states = list(rec.frames), dict(rec.states)
    assert all(b.seq > a.seq and b.t_us > a.t_us for a, b in zip(frames, frames[1:]))
    # one frame per 1/30 s control window (the SITL publishes those instants; states in between
    # at 50 Hz are rendered but not published). While perception warms up (first renders, JIT
    # caches) the latest-only queue may skip boundary states: then a frame goes out for the
    # first state past the boundary. In the steady state (after 3 frames) at most one is off.
    def on_grid(t_us: int) -> bool:
        return abs(t_us - round(t_us * 30 / 1e6) * 1e6 / 30) <= 1.0

    steady = [f.t_us for f in frames[3:]]
    assert sum(map(on_grid, steady)) >= len(steady) - 1, [f.t_us for f in frames]
    gaps = [b - a for a, b in zip(steady, steady[1:]) if on_grid(a) and on_grid(b)]
    assert gaps and all(abs(g * 30 / 1e6 - round(g * 30 / 1e6)) * 1e6 / 30 <= 1.0 and g > 0 for g in gaps), steady
    matched = [f for f in frames if f.t_us in states]
    # Every frame stamped with a state we also saw (the very first may predate our subscription).
    assert len(matched) >= len(frames) - 1
    for f in matched:
        st = states[f.t_us]
        assert f.pos_ned_m == st.pos_ned_m and f.q_frd_to_ned == st.q_frd_to_ned
        assert f.depth.shape == f.bem.shape == (96, 96)
        # the head's first frame has no window behind it (n_subframes 0, an all-zero BEM, see
        # perception/msgs.py); every later one rendered at least one sub-frame
        assert f.n_subframes >= 1 if f.seq > 0 else (f.n_subframes == 0 and not f.bem.any())
        assert 0.0 <= float(f.depth.min()) and float(f.depth.max()) <= 1.0
        assert (f.width_px, f.height_px) == (320, 240)


def test_that_a_slow_subscriber_gets_the_newest_frame_not_a_backlog(stack):
    rec = _Recorder()
    with zenoh.open(zenoh_config(connect=(ENDPOINT,))) as session:
        fast = session.declare_subscriber(frame_key(VEHICLE), rec.on_frame)
        slow = session.declare_subscriber(frame_key(VEHICLE), zenoh.handlers.RingChannel(1))
        _wait(lambda: len(rec.frames) >= 2, 20.0)
        time.sleep(1.5)  # the slow consumer is busy while frames keep arriving
        with rec.lock:
            seen = [f.t_us for f in rec.frames]
        got = PerceptionFrame.decode(slow.recv().payload.to_bytes())
        after = slow.try_recv()  # nothing queued behind it, or a frame newer still
        fast.undeclare()
        slow.undeclare()
    assert len(seen) >= 5  # many frames were published meanwhile
    assert got.t_us >= seen[-1]  # the newest one (or one newer still), not the oldest
    assert after is None or PerceptionFrame.decode(after.payload.to_bytes()).t_us > got.t_us


def test_that_the_scene_queryable_answer_equals_the_scene_generated_from_the_spec(stack):
    with zenoh.open(zenoh_config(connect=(ENDPOINT,))) as session:
        replies = [r for r in session.get(scene_key(VEHICLE), timeout=5.0)]
    assert len(replies) == 1 and replies[0].ok is not None
    text = replies[0].ok.payload.to_bytes().decode()
    want = generate_scene("static", SEED)
    assert text == scene_to_json(want)
    got = scene_from_json(text)
    assert got.n_spheres == want.n_spheres > 100
    assert (got.obstacles_at(0.0).sphere_centers_ned_m == want.obstacles_at(0.0).sphere_centers_ned_m).all()


def test_that_perception_without_a_sitl_scene_exits_with_a_clear_error():
    r = subprocess.run([sys.executable, "-m", "perception", "--vehicle", "nosuch", "--zenoh-connect",
                        "tcp/127.0.0.1:17474", "--scene-timeout", "1.5"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2
    assert "scene query fusionfly/nosuch/sim/scene: no answer within 1.5 s" in r.stderr
    assert "Traceback" not in r.stderr
