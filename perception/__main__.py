"""``python -m perception``: the simulated sensor head on the Zenoh bus.

Data flow (DESIGN.md): subscribe ``fusionfly/<vehicle>/sim/state`` (:class:`sitl.msgs.VehicleState`),
query ``fusionfly/<vehicle>/sim/scene`` once at start, run :class:`perception.sensor_head.SensorHead`
per received state, publish ``fusionfly/<vehicle>/perception/frame`` (:mod:`perception.msgs`).

Rules, one per line:
- Scene: queried at start, retried every ``scene_retry_s`` until the SITL answers; an error
  reply (a SITL without ``--scene``) or no answer within ``scene_timeout_s`` is a
  :class:`PerceptionError` (exit code 2, with the reason).
- Frames are published on the control grid: one per ``1 / frame_rate_hz`` of simulated time
  (default 30 Hz, the SITL's control rate; the SITL always publishes the states at those
  instants). Each frame's BEM covers the whole control window since the previous frame, as
  in training (policy.frames). States in between (the SITL's ``--state-rate``, default 300 Hz)
  are rendered as they arrive (:meth:`SensorHead.advance`: true intermediate poses, events
  pending), so at a control instant only the span since the last state is left to render.
- Free running: latest-only. The subscriber keeps only the newest state; a dropped state only
  makes the next span longer (the sub-frame count adapts to the span); a frame is published
  for the first state at or past each control instant. Sub-frames are capped at
  ``REALTIME_MAX_SUBFRAMES`` per control window (lockstep: the configured 48), so near
  obstacles the renderer keeps up with the clock and the BEM gets coarser rather than late;
  every span between states is one sub-frame at most (``span_subframes``) and the state just
  before a control instant is left to the window, so a frame is one render after its state
  arrives.
- Lockstep (``lockstep=True``): every state is taken in arrival order (a FIFO), because the
  SITL waits for the companion's answer to each control period's frame; the states in between
  control instants are not rendered (no latency to hide), so each window is rendered from one
  control instant to the next, exactly as the in-process runner does (policy.frames).
- The first state after a start, or a state older than the last one (the SITL restarted), resets
  the head and publishes a frame with an all-zero BEM (``n_subframes`` = 0); a repeated ``t_us``
  (the lockstep SITL repeats its boundary state while it waits) republishes the frame already
  published for that instant, so a companion that missed it can still answer.
- Frames carry the ``t_us`` and pose of the state they were rendered from; the publisher drops
  (congestion control DROP) rather than queue, so a slow subscriber gets the newest frame.
- SIGINT / SIGTERM: finish the current window, close the session, return 0.

Threads: Zenoh delivers states on its own thread into a small condition-guarded queue; the
main thread renders (the numba kernels release the GIL).
"""
from __future__ import annotations

import argparse
import collections
import dataclasses
import logging
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import zenoh

from perception.camera import DEFAULT_CAMERA, CameraConfig
from perception.msgs import PerceptionFrame, frame_key
from perception.sensor_head import SensorHead, SensorHeadConfig
from perception.subframes import SubframeConfig
from sitl.bus import latency_summary, zenoh_config
from sitl.msgs import StateDecodeError, VehicleState, scene_key, state_key
from sitl.world import Scene, SceneFileError, scene_from_json

__all__ = ["PerceptionConfig", "PerceptionError", "main", "cli"]

log = logging.getLogger("perception")
REALTIME_MAX_SUBFRAMES = 12  # free-running default cap per control window (tools/bench companion)


class PerceptionError(RuntimeError):
    """A failure of the perception process, with the operation that failed."""

    def __init__(self, operation: str, detail: str) -> None:
        super().__init__(f"{operation}: {detail}")
        self.operation, self.detail = operation, detail


@dataclass(frozen=True)
class PerceptionConfig:
    vehicle: str = "quad0"
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    network_size_px: int = 224
    camera: CameraConfig = DEFAULT_CAMERA
    subframes: SubframeConfig = field(default_factory=SubframeConfig)
    lockstep: bool = False
    frame_rate_hz: float = 30.0  # frames on this grid of simulated time (the SITL's control rate)
    scene_timeout_s: float = 30.0
    scene_retry_s: float = 0.5
    max_windows: int = 0  # stop after this many published frames (tests); 0 = run until a signal
    # sub-frame render threads, this process's own included (SensorHeadConfig.render_threads,
    # where the split is explained); the frames are the same for any count. 0 = auto: 2 in
    # lockstep, where the SITL and the companion wait for the frame and the second core is idle
    # (tools/bench companion, OFFBOARD part: 2.06-2.19x vs 1.47x with one, session 8); 1
    # when free-running, where they share the two cores with it: the real-time p99 latency
    # varied from run to run (24-68 ms) with either count, so no gain was shown there
    render_threads: int = 0
    # sub-frames per control window at most (SubframeConfig.max_count). 0 = auto: the
    # configured 48 in lockstep (the frames training and the in-process runner use); when
    # free-running, REALTIME_MAX_SUBFRAMES, so that the renderer keeps up with the simulated
    # clock near obstacles (then sub-frames lie farther apart than 3 px, a coarser BEM, instead
    # of frames arriving late; README "Real time and lockstep")
    max_subframes: int = 0
    # sub-frames per rendered span (from one rendered state to the next). 0 = auto: planned in
    # lockstep (the training frames); 1 when free-running: every state is one render at most,
    # so the renderer is never more than one render behind the states, and the frame of a
    # control instant goes out one render after its state arrived (README "Real time and
    # lockstep"). -1: always planned (then capped by max_subframes).
    span_subframes: int = 0
    # free-running: for this long after publishing a frame, the states that arrive are not
    # rendered (their span joins the next rendered one, so the window's BEM has fewer
    # sub-frames there), leaving both cores to the companion while it decides on that frame.
    # Why (session 13): a sub-frame rendered beside the policy slowed it (both compete for
    # the 2 cores). Over four pairs of real-time runs, alternated, the frame-to-setpoint p99
    # fell from 11.59 / 12.07 / 12.85 / 12.63 to 11.36 / 9.76 / 10.90 / 11.61 ms with 6 ms,
    # and the policy's p99 wall time (three pairs) from 5.2-7.7 to 3.6-5.8 ms; the p50 rose in
    # three pairs of four, by up to 0.75 ms (cause not found). Pair 4 is `tools/bench companion
    # --render-holdoff-ms 0` against `6`; pairs 1-3 ran a development build switched by an
    # environment variable, and pair 2's figures were computed from its latency.csv files.
    # Lockstep renders no state between control instants, so it does not apply there.
    render_holdoff_ms: float = 6.0

    @property
    def span_n(self) -> int | None:
        """The ``n_subframes`` of :meth:`SensorHead.advance` / ``window`` (None: planned)."""
        n = self.span_subframes or (-1 if self.lockstep else 1)
        return None if n < 0 else n

    @property
    def threads(self) -> int:
        return self.render_threads or (2 if self.lockstep else 1)

    @property
    def head_subframes(self) -> SubframeConfig:
        cap = self.max_subframes or (self.subframes.max_count if self.lockstep else REALTIME_MAX_SUBFRAMES)
        return dataclasses.replace(self.subframes, max_count=cap, min_count=min(self.subframes.min_count, cap))

    def __post_init__(self) -> None:
        if not self.vehicle or "/" in self.vehicle or "*" in self.vehicle:
            raise ValueError(f"vehicle name must be a non-empty key segment, got {self.vehicle!r}")
        if not 8 <= self.network_size_px <= 2048:
            raise ValueError(f"network size must be 8..2048 px, got {self.network_size_px}")
        if not (self.scene_timeout_s > 0 and self.scene_retry_s > 0):
            raise ValueError("scene_timeout_s and scene_retry_s must be > 0")
        if self.max_windows < 0:
            raise ValueError("max_windows must be >= 0")
        if self.max_subframes < 0:
            raise ValueError(f"max_subframes must be >= 0 (0: auto), got {self.max_subframes}")
        if self.render_threads < 0:
            raise ValueError(f"render_threads must be >= 0 (0: auto), got {self.render_threads}")
        if self.span_subframes < -1:
            raise ValueError(f"span_subframes must be >= -1 (0: auto, -1: planned), got {self.span_subframes}")
        if not 0 < self.frame_rate_hz <= 1000:
            raise ValueError(f"frame rate must be in (0, 1000] Hz, got {self.frame_rate_hz}")
        if not 0 <= self.render_holdoff_ms < 1000.0 / self.frame_rate_hz:
            raise ValueError(f"render_holdoff_ms must be in [0, one frame period), got {self.render_holdoff_ms}")


def query_scene(session: zenoh.Session, vehicle: str, timeout_s: float, retry_s: float,
                stop: threading.Event | None = None) -> Scene:
    """The SITL's scene, retrying until it answers (see the module rules)."""
    key = scene_key(vehicle)
    deadline = time.monotonic() + timeout_s
    while True:
        for reply in session.get(key, timeout=retry_s):
            if reply.ok is not None:
                try:
                    return scene_from_json(reply.ok.payload.to_bytes(), source=key)
                except SceneFileError as e:
                    raise PerceptionError(f"scene query {key}", f"bad scene: {e}") from None
            raise PerceptionError(f"scene query {key}", f"the SITL answered an error: "
                                  f"{reply.err.payload.to_string()} (start it with --scene)")
        if time.monotonic() >= deadline or (stop is not None and stop.is_set()):
            raise PerceptionError(f"scene query {key}", f"no answer within {timeout_s:g} s "
                                  "(is the SITL running with Zenoh on the same endpoints?)")
        time.sleep(min(retry_s, 0.1))


class _StateQueue:
    """States from the Zenoh thread: keep-latest (free running) or FIFO (lockstep)."""

    def __init__(self, lockstep: bool) -> None:
        self._q: collections.deque[VehicleState] = collections.deque(maxlen=None if lockstep else 1)
        self._cv = threading.Condition()
        self.bad = 0
        self.arrival: dict[int, float] = {}  # t_us -> wall time of arrival (the last 64 states)

    def on_sample(self, sample: zenoh.Sample) -> None:
        arrival = time.perf_counter()  # before decoding: the decode is on the frame's path too
        try:
            st = VehicleState.decode(sample.payload.to_bytes())
        except StateDecodeError as e:
            self.bad += 1
            log.warning("dropped a bad state: %s", e)
            return
        with self._cv:
            self._q.append(st)
            self.arrival[st.t_us] = arrival
            if len(self.arrival) > 64:
                self.arrival.pop(next(iter(self.arrival)))
            self._cv.notify()

    def get(self, timeout_s: float) -> VehicleState | None:
        with self._cv:
            if not self._q:
                self._cv.wait(timeout_s)
            return self._q.popleft() if self._q else None


def main(cfg: PerceptionConfig) -> int:
    """Run until SIGINT/SIGTERM (or ``cfg.max_windows`` frames); returns 0, or 2 on a
    :class:`PerceptionError` (printed)."""
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    session = zenoh.open(zenoh_config(cfg.zenoh_connect, cfg.zenoh_listen))
    try:
        head_cfg = SensorHeadConfig(camera=cfg.camera, subframes=cfg.head_subframes, network_size_px=cfg.network_size_px,
                                    render_threads=cfg.threads)
        head = SensorHead(head_cfg)
        queue = _StateQueue(cfg.lockstep)
        sub = session.declare_subscriber(state_key(cfg.vehicle), queue.on_sample)
        pub = session.declare_publisher(frame_key(cfg.vehicle), congestion_control=zenoh.CongestionControl.DROP)
        try:
            scene = query_scene(session, cfg.vehicle, cfg.scene_timeout_s, cfg.scene_retry_s, stop)
        except PerceptionError as e:
            if stop.is_set():
                return 0
            print(f"perception: {e}", file=sys.stderr, flush=True)
            return 2
        mode = "lockstep (every state)" if cfg.lockstep else "latest state"
        print(f"fusionfly perception for {cfg.vehicle}: scene {scene.kind}:{scene.seed}, "
              f"{cfg.camera.width_px}x{cfg.camera.height_px} -> {cfg.network_size_px}px, {mode}", flush=True)
        print(f"Zenoh             state {state_key(cfg.vehicle)} -> frame {frame_key(cfg.vehicle)}", flush=True)
        try:
            seq = _run(cfg, head, scene, queue, pub, stop)
        finally:
            head.close()
        sub.undeclare()
        pub.undeclare()
        print(f"perception stopped after {seq} frames", flush=True)
        return 0
    finally:
        session.close()
        for s, h in previous.items():
            signal.signal(s, h)


def _run(cfg: PerceptionConfig, head: SensorHead, scene: Scene, queue: _StateQueue,
         pub: zenoh.Publisher, stop: threading.Event,
         clock: Callable[[], float] = time.perf_counter) -> int:
    """The loop: states in, frames out (module docstring). ``clock``: wall seconds, for the
    latency figures and the render holdoff (tests give a simulated one)."""
    cam = cfg.camera
    period_us = 1e6 / cfg.frame_rate_hz
    span_n = cfg.span_n
    prev_t_us = -1  # the last state received (rendered or not)
    last: VehicleState | None = None
    last_frame_t_us, next_frame_us = -1, math.inf
    last_payload = b""
    seq = 0
    delays: collections.deque[float] = collections.deque(maxlen=10_000)  # the last ~5 min at 30 Hz
    to_loop: collections.deque[float] = collections.deque(maxlen=10_000)  # of which: arrival -> taken
    windows: collections.deque[float] = collections.deque(maxlen=10_000)  # of which: the window's wall time
    holdoff_until = 0.0  # clock() until which no state between control instants is rendered
    while not stop.is_set() and not (cfg.max_windows and seq >= cfg.max_windows):
        st = queue.get(0.1)
        if st is None:
            continue
        taken = clock()
        if last is not None and st.t_us in (last.t_us, prev_t_us):
            if st.t_us == last_frame_t_us:
                pub.put(last_payload)  # a repeated state: nothing new to render, say it again
            continue
        if last is None or st.t_us < last.t_us:
            out = head.reset(scene, st)  # first state, or the SITL's clock restarted
        elif st.t_us + 1 >= next_frame_us:  # 1 µs: the SITL's integer clock floors the grid
            out = head.window(scene, st, n_subframes=span_n)
            windows.append(clock() - taken)
        elif cfg.lockstep:
            # no latency to hide: a window spans control instant to control instant, rendered
            # as the in-process runner renders it (policy.frames)
            continue
        elif st.t_us + (st.t_us - prev_t_us) + 1 < next_frame_us:
            # not the last state before the control instant: render it now (the one just before
            # is left to the window, so the renderer is idle when the control state arrives),
            # unless the companion is still deciding on the frame just published (holdoff)
            if clock() >= holdoff_until and head.due(st):
                head.advance(scene, st, n_subframes=span_n)
            last, prev_t_us = st, st.t_us
            continue
        else:
            prev_t_us = st.t_us
            continue
        last, prev_t_us = st, st.t_us
        last_frame_t_us = st.t_us
        next_frame_us = (math.floor((st.t_us + 1) / period_us) + 1) * period_us
        msg = PerceptionFrame.from_network_input(seq, st.t_us, st.pos_ned_m, st.q_frd_to_ned, out.net_depth,
                                                 out.net_bem, width_px=cam.width_px, height_px=cam.height_px,
                                                 n_subframes=out.n_subframes, depth_min_m=cam.depth_min_m,
                                                 depth_max_m=cam.depth_max_m)
        last_payload = msg.encode()
        pub.put(last_payload)
        holdoff_until = clock() + cfg.render_holdoff_ms * 1e-3
        seq += 1
        t_in = queue.arrival.get(st.t_us)
        if t_in is not None:
            delays.append(clock() - t_in)
            to_loop.append(taken - t_in)
    for what, xs in (("state arrival -> frame published", delays), ("  of which arrival -> taken by the loop", to_loop),
                     ("  of which the window (render, events, BEM)", windows)):
        line = latency_summary(what, xs)
        if line:
            log.info("%s", line)
    return seq


def _endpoints(values: list[str]) -> tuple[str, ...]:
    return tuple(v for v in values if v)


def cli(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="launch_perception", description="fusionfly perception: depth + BEM frames on Zenoh")
    ap.add_argument("--vehicle", default="quad0", help="Zenoh vehicle name (the SITL's, default quad0)")
    ap.add_argument("--zenoh-connect", action="append", default=[], help="Zenoh connect endpoint, e.g. tcp/127.0.0.1:7447")
    ap.add_argument("--zenoh-listen", action="append", default=[], help="Zenoh listen endpoint")
    ap.add_argument("--size", type=int, default=224, help="network image size S (px) of the published frames")
    ap.add_argument("--width", type=int, default=DEFAULT_CAMERA.width_px, help="native camera width, px")
    ap.add_argument("--height", type=int, default=DEFAULT_CAMERA.height_px, help="native camera height, px")
    ap.add_argument("--lockstep", action="store_true", help="render every state in order (SITL --lockstep)")
    ap.add_argument("--frame-rate", type=float, default=30.0, help="frames per second of simulated time (the SITL's control rate)")
    ap.add_argument("--scene-timeout", type=float, default=30.0, help="seconds to wait for the SITL's scene")
    ap.add_argument("--render-threads", type=int, default=0,
                    help="threads rendering sub-frames, same frames for any count (0: 2 in lockstep, else 1)")
    ap.add_argument("--max-subframes", type=int, default=0,
                    help=f"sub-frames per control window at most when spans are planned (0: 48 in lockstep, "
                         f"{REALTIME_MAX_SUBFRAMES} free-running with --span-subframes -1)")
    ap.add_argument("--span-subframes", type=int, default=0,
                    help="sub-frames per rendered span between states (0: planned in lockstep, 1 free-running; -1: always planned)")
    ap.add_argument("--render-holdoff-ms", type=float, default=PerceptionConfig.render_holdoff_ms,
                    help="free-running: ms after a published frame in which arriving states are not rendered "
                         "(the companion decides meanwhile; 0: render every due state)")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING, format="%(name)s: %(message)s")
    try:
        cfg = PerceptionConfig(vehicle=a.vehicle, zenoh_connect=_endpoints(a.zenoh_connect),
                               zenoh_listen=_endpoints(a.zenoh_listen), network_size_px=a.size,
                               camera=DEFAULT_CAMERA.with_size(a.width, a.height), lockstep=a.lockstep,
                               frame_rate_hz=a.frame_rate, render_threads=a.render_threads,
                               max_subframes=a.max_subframes, span_subframes=a.span_subframes,
                               render_holdoff_ms=a.render_holdoff_ms,
                               scene_timeout_s=a.scene_timeout)
    except ValueError as e:
        ap.error(str(e))
    return main(cfg)


if __name__ == "__main__":
    sys.exit(cli())
