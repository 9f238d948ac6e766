#!/usr/bin/env python3
"""The floor of the frame-to-setpoint chain on this machine, stage by stage (session 13).

``tools/bench companion`` measures the whole chain: the SITL's state -> Zenoh -> perception
renders the control instant's frame -> Zenoh -> the companion's policy -> MAVLink -> the SITL.
This measures the stages that dominate it, each alone, on the same inputs, paced at the control rate as in flight and back to back for comparison:

1. ``zenoh_state_hop``, ``zenoh_hop``: one Zenoh put of a state-sized and of a frame-sized
   payload (the chain's two hops) from one process to a subscriber callback in another, over
   loopback TCP with the stack's own config (``sitl.bus.zenoh_config``), ``CLOCK_MONOTONIC``
   (system-wide) at the put and at the callback; the payload's packing and ``to_bytes`` included.
2. ``onnx``: ``policy.runtime.OnnxPolicyRuntime.predict`` on one thread, batch 1.
3. ``render``: one depth + grayscale frame of the native camera (``perception.render``) at a
   course pose, into fresh arrays, as the sensor head renders the control instant's frame
   (the events and the BEM of that window are not counted: the floor stays a lower bound).

Paced (one call per 1/30 s, idle between, as in flight) is the figure that applies to the
chain; on this 2-core VM it is about twice the back-to-back one for the network and the render
(session 13: the same slow-down with a busy-wait instead of the sleep, so it is not the CPU's
idle state; with int8 weights too, so not the weights' cache footprint alone). Summed, one
render + one inference + two hops is the least a frame can take here before its setpoint's
MAVLink packet; the benchmark prints that sum beside the chain's measured p50.

Run alone: ``.venv/bin/python tools/latency_floor.py`` (last line: one JSON object).
"""
from __future__ import annotations

import argparse
import json
import struct
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _bootstrap  # noqa: E402

_bootstrap.ensure_venv()

import numpy as np  # noqa: E402

ROOT = _bootstrap.ROOT
RATE_HZ = 30.0
ZENOH_KEY = "fusionfly/latency_floor/hop"
WARM = 20  # Zenoh puts left out at the start


def _percentiles(spans_s: list[float]) -> dict[str, float]:
    a = 1e3 * np.asarray(spans_s, dtype=np.float64)
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)), "n": int(len(a))}


def timed(call, n: int, period_s: float) -> dict[str, float]:
    """p50/p99 wall time of ``call()`` over ``n`` calls, one per ``period_s`` (0: back to back)."""
    spans = []
    next_s = time.perf_counter()
    for _ in range(n):
        if period_s > 0:
            next_s += period_s
            time.sleep(max(0.0, next_s - time.perf_counter()))
        t0 = time.perf_counter()
        call()
        spans.append(time.perf_counter() - t0)
    return _percentiles(spans)


def onnx_floor(rt, n: int) -> dict[str, dict[str, float]]:
    """``rt``: a :class:`policy.runtime.OnnxPolicyRuntime`."""
    rng = np.random.default_rng(0)
    s = rt.image_size_px
    depth = rng.random((3, s, s), dtype=np.float32)
    bem = (rng.random((3, s, s)) < 0.1).astype(np.float32)
    state = rng.random(rt.state_dim, dtype=np.float32)
    for _ in range(20):  # warm-up: first calls allocate
        rt.predict(depth, bem, state)
    return {"back_to_back": timed(lambda: rt.predict(depth, bem, state), n, 0.0),
            "paced": timed(lambda: rt.predict(depth, bem, state), n, 1.0 / RATE_HZ)}


def render_floor(scene_spec: str, n: int) -> dict[str, dict[str, float]]:
    from perception.render import Renderer
    from sitl.world import scene_from_spec

    scene = scene_from_spec(scene_spec)
    r = Renderer()
    pose = {"k": 0}

    def one() -> None:  # along the course line at 5 m/s per frame period, 2 m up, level; fresh arrays
        pose["k"] += 1
        r.render(scene, (2.0 + 5.0 * (pose["k"] % 300) / RATE_HZ, 0.0, -2.0), (1.0, 0.0, 0.0, 0.0), 0.0)

    for _ in range(10):
        one()
    return {"back_to_back": timed(one, n, 0.0), "paced": timed(one, n, 1.0 / RATE_HZ)}


def _zenoh_sub(port: int, n: int, timeout_s: float) -> int:
    """Child: listen on ``port`` and take samples until sample ``n − 1`` has come or
    ``timeout_s`` passed; print ``{seq: span_s}`` as JSON (what came: a lost sample is absent)."""
    import threading

    import zenoh

    from sitl.bus import zenoh_config

    spans: dict[int, float] = {}
    done = threading.Event()

    def on_sample(sample) -> None:
        t_put, seq = struct.unpack_from("<dI", sample.payload.to_bytes())
        spans[seq] = time.clock_gettime(time.CLOCK_MONOTONIC) - t_put
        if seq >= n - 1:
            done.set()

    session = zenoh.open(zenoh_config(listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        sub = session.declare_subscriber(ZENOH_KEY, on_sample)
        print("ready", flush=True)
        done.wait(timeout_s)
        sub.undeclare()
    finally:
        session.close()
    print(json.dumps(spans), flush=True)
    return 0


def zenoh_floor(port: int, n: int, payload_bytes: int) -> dict[str, float]:
    """One-way hop of ``n`` puts of ``payload_bytes``, paced at the control rate, after
    ``WARM`` puts while the peers finish meeting (left out). ``n`` in the result counts the
    samples that arrived; ``lost`` those that did not (the stack's publishers drop rather
    than block, and so does this one)."""
    import zenoh

    from sitl.bus import zenoh_config

    total = n + WARM
    wait_s = total / RATE_HZ + 10.0
    child = subprocess.Popen([sys.executable, __file__, "--zenoh-sub", str(port), str(total), str(wait_s)],
                             stdout=subprocess.PIPE, text=True)
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError(f"the Zenoh subscriber process did not start (is TCP port {port} free?)")
        session = zenoh.open(zenoh_config(connect=(f"tcp/127.0.0.1:{port}",)))
        try:
            pub = session.declare_publisher(ZENOH_KEY, congestion_control=zenoh.CongestionControl.DROP)
            time.sleep(1.0)  # the peers meet
            pad = bytes(max(0, payload_bytes - 12))
            next_s = time.perf_counter()
            for seq in range(total):
                next_s += 1.0 / RATE_HZ
                time.sleep(max(0.0, next_s - time.perf_counter()))
                pub.put(struct.pack("<dI", time.clock_gettime(time.CLOCK_MONOTONIC), seq) + pad)
            out, _ = child.communicate(timeout=wait_s + 20.0)
        finally:
            session.close()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    got = {int(k): v for k, v in json.loads(out.strip().splitlines()[-1]).items()}
    spans = [got[k] for k in sorted(got) if k >= WARM]
    if not spans:
        raise RuntimeError("no Zenoh sample reached the subscriber process")
    return {**_percentiles(spans), "lost": n - len(spans)}


def frame_payload_bytes(size_px: int) -> int:
    """Bytes of one encoded perception frame of ``size_px``: an empty frame through
    :meth:`perception.msgs.PerceptionFrame.encode` itself."""
    from perception.msgs import PerceptionFrame

    blank = np.zeros((size_px, size_px), np.float32)
    return len(PerceptionFrame.from_network_input(0, 0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), blank, blank,
                                                  width_px=1, height_px=1, n_subframes=0, depth_min_m=0.1,
                                                  depth_max_m=20.0).encode())


def measure(model: Path, scene: str, n: int, port: int) -> dict:
    """Every figure of the module docstring, and their sum (``chain_floor_p50_ms``)."""
    from policy.runtime import OnnxPolicyRuntime
    from sitl.msgs import STATE_STRUCT

    rt = OnnxPolicyRuntime(model)
    payload = frame_payload_bytes(rt.image_size_px)
    state_hop = zenoh_floor(port, n, STATE_STRUCT.size)
    hop = zenoh_floor(port, n, payload)
    onnx = onnx_floor(rt, n)
    render = render_floor(scene, n)
    chain = state_hop["p50_ms"] + hop["p50_ms"] + onnx["paced"]["p50_ms"] + render["paced"]["p50_ms"]
    return {"zenoh_state_hop": state_hop, "zenoh_hop": hop, "onnx": onnx, "render": render,
            "chain_floor_p50_ms": chain, "payload_bytes": payload, "state_bytes": STATE_STRUCT.size}


def print_table(f: dict) -> None:
    onnx, render = f["onnx"], f["render"]
    for what, hop, size in (("state", f["zenoh_state_hop"], f["state_bytes"]), ("frame", f["zenoh_hop"], f["payload_bytes"])):
        lost = f", {hop['lost']} of {hop['n'] + hop['lost']} lost" if hop["lost"] else ""
        print(f"  {f'Zenoh hop, {what} ({size} B), paced, p50 / p99':47s} {hop['p50_ms']:6.2f} / {hop['p99_ms']:.2f} ms{lost}")
    for name, d in (("ONNX policy", onnx), ("render one frame", render)):
        print(f"  {name + ', paced (back to back), p50':47s} {d['paced']['p50_ms']:6.2f} ms ({d['back_to_back']['p50_ms']:.2f})"
              f"   p99 {d['paced']['p99_ms']:.2f} ms")
    print(f"  {'floor: the 2 hops + render + policy, p50':47s} {f['chain_floor_p50_ms']:6.2f} ms")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", type=Path, default=ROOT / "models" / "student_fusion.onnx")
    ap.add_argument("--scene", default="static:2000001")
    ap.add_argument("--samples", type=int, default=300, help="calls (and Zenoh samples) per figure")
    ap.add_argument("--port", type=int, default=17499, help="loopback TCP port of the Zenoh hop")
    ap.add_argument("--zenoh-sub", nargs=3, metavar=("PORT", "N", "TIMEOUT_S"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.zenoh_sub:
        return _zenoh_sub(int(a.zenoh_sub[0]), int(a.zenoh_sub[1]), float(a.zenoh_sub[2]))
    if a.samples < 10:
        ap.error("--samples must be >= 10")
    if not a.model.is_file():
        ap.error(f"model file not found: {a.model}")
    f = measure(a.model, a.scene, a.samples, a.port)
    print_table(f)
    print(json.dumps(f))
    return 0


if __name__ == "__main__":
    sys.exit(main())
