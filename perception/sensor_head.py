"""The simulated sensor head: sub-frames → events → BEM → network input, per control window.

Given the vehicle state at the previous control instant and at the current one, the head
renders ``n`` sub-frames at ``t_a + i/n·(t_b − t_a)`` (i = 1..n; poses from
:func:`perception.subframes.interpolate_pose`, dynamic obstacles at each sub-frame's own time),
feeds their grayscale to the event model, and returns the depth of the last sub-frame (the
control instant itself) with the BEM of the window ``(t_a, t_b]``. ``n`` comes from
:mod:`perception.subframes` using the previous window's depth image. With no refractory period
the events are only counted (no event list is built), which is the fast path; ask for
``keep_events=True`` to get them.

Buffers: the intermediate sub-frames are rendered into one scratch frame owned by the head
(with render threads, into a small ring of kept frames instead: the one the event model is
reading, plus two ahead per render thread); the last
one (the control instant) into fresh arrays, so a :class:`SensorOutput` stays valid after the
next window.

Default sub-frame spacing: adaptive, at most 3 px of image motion between rendered frames
(``SubframeConfig.max_px_per_subframe``). Measured by ``tools/bench perception`` against
1-px spacing over the whole 17 m/s flight line (98 windows): BEM IoU 0.9675 at 3 px and 0.9715
at 2.5 px in the static medium scene (29.1 vs 33.0 sub-frames per window), 0.985 / 0.987 in
the forest. Over only the first 12 windows the static scene is harder (0.951 at 3 px, 0.957
at 2.5 px). 3 px keeps the 0.95 target with the sensor head in real time on one core.
Events are synthesised at the native resolution: a half-resolution grayscale would cut the
rendering by 4× but its BEM, upsampled, cannot agree pixel for pixel with a native one.
"""
from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from perception.bem import NETWORK_SIZE_PX, bem_from_counts, network_input
from perception.camera import DEFAULT_CAMERA, CameraConfig
from perception.events import EventConfig, EventSimulator
from perception.render import Renderer
from perception.subframes import SubframeConfig, flow_bound_px_s, interpolate_pose, subframe_count
from perception.texture import TextureConfig
from sitl.frames import R_CAM_FROM_BODY, quat_to_rotmat
from sitl.msgs import VehicleState
from sitl.world.scene import Scene

__all__ = ["SensorHeadConfig", "SensorOutput", "SensorHead"]


@dataclass(frozen=True)
class SensorHeadConfig:
    camera: CameraConfig = DEFAULT_CAMERA
    events: EventConfig = field(default_factory=EventConfig)
    subframes: SubframeConfig = field(default_factory=SubframeConfig)
    texture: TextureConfig = field(default_factory=TextureConfig)
    network_size_px: int = NETWORK_SIZE_PX
    max_obstacle_speed_m_s: float = 0.0  # added to the flow bound for dynamic scenes
    # threads rendering a span's sub-frames, the calling thread included (the render kernels
    # release the GIL; events stay in order on the calling thread, so the output is the same
    # for any count, tested). 1: render in the calling thread only. n > 1: n − 1 pool threads
    # and the calling thread share the sub-frames out by demand (_render_in_order): the calling
    # thread feeds the event model and renders whenever the next frame it needs is not ready.
    # Lockstep windows of the static course at 5 m/s, 18.7 sub-frames each (a development
    # timing script, 150 windows, run three times alternated, session 14): 2 threads 11.6 /
    # 12.2 / 11.8 ms per window by demand, 13.9 / 13.7 / 18.7 ms with session 13's fixed
    # share (the calling thread every third frame); 3 threads by demand 13.5-13.9 ms.
    render_threads: int = 1

    def __post_init__(self) -> None:
        if self.render_threads < 1:
            raise ValueError(f"render_threads must be >= 1, got {self.render_threads}")


@dataclass(frozen=True)
class SensorOutput:
    t_us: int
    depth_m: np.ndarray  # (H, W) float32, native resolution
    gray: np.ndarray  # (H, W) float32 DN
    bem: np.ndarray  # (H, W) uint8
    net_depth: np.ndarray  # (3, S, S) float32 in [0, 1]
    net_bem: np.ndarray  # (3, S, S) float32
    n_subframes: int
    events: np.ndarray | None = None


def _cam_motion(state: VehicleState) -> tuple[np.ndarray, np.ndarray]:
    r_ned_frd = quat_to_rotmat(state.q_frd_to_ned)
    vel = np.nan_to_num(np.asarray(state.vel_ned_m_s, dtype=np.float64))
    rates = np.nan_to_num(np.asarray(state.rates_frd_rad_s, dtype=np.float64))
    return R_CAM_FROM_BODY @ (r_ned_frd.T @ vel), R_CAM_FROM_BODY @ rates


class _FrameShare:
    """The frames of one span shared out among render threads (SensorHead._render_in_order):
    indices are taken in order, below the oldest frame not yet consumed plus ``slots`` (frame
    i renders into ring slot i % slots, so at most ``slots − 1`` ahead of the one being read).
    A render thread's error stops the taking and is raised in the consumer, which never waits
    forever on a frame that will not come."""

    def __init__(self, n: int, slots: int) -> None:
        self.frames: list = [None] * n
        self._n, self._slots = n, slots
        self._next = 0  # the next index to take
        self._free_below = 0  # frames below this one are consumed: their slots are free
        self._stopped = False
        self._error: tuple[int, BaseException] | None = None  # (the sub-frame, the render thread's error)
        self._cv = threading.Condition()

    def _open(self) -> bool:
        return self._next < self._n and self._next < self._free_below + self._slots

    def take(self, wait: bool) -> int | None:
        """The next frame's index for the caller to render, or None: none left, stopped, or
        (``wait=False``) every slot in use."""
        with self._cv:
            while wait and not self._open() and self._next < self._n and not self._stopped and self._error is None:
                self._cv.wait()
            if self._stopped or self._error is not None or not self._open():
                return None
            self._next += 1
            return self._next - 1

    def put(self, i: int, frame) -> None:
        with self._cv:
            self.frames[i] = frame
            self._cv.notify_all()

    def fail(self, i: int, error: BaseException) -> None:
        """Sub-frame ``i`` will not come: its render raised ``error``."""
        with self._cv:
            self._error = (i, error)
            self._cv.notify_all()

    def ready(self, i: int) -> bool:
        return self.frames[i] is not None

    def wait_for(self, i: int) -> None:
        with self._cv:
            while self.frames[i] is None:
                if self._error is not None:
                    j, e = self._error
                    raise RuntimeError(f"a render thread failed on sub-frame {j}") from e
                self._cv.wait()

    def consumed(self, i: int) -> None:
        with self._cv:
            self._free_below = i + 1
            self._cv.notify_all()

    def stop(self) -> None:
        with self._cv:
            self._stopped = True
            self._cv.notify_all()


class SensorHead:
    def __init__(self, cfg: SensorHeadConfig = SensorHeadConfig()) -> None:
        self.cfg = cfg
        self.renderer = Renderer(cfg.camera, cfg.texture)
        self.events = EventSimulator(cfg.events, cfg.camera.height_px, cfg.camera.width_px)
        self._rays = cfg.camera.rays_cam()
        self._scratch = self.renderer.new_frame()
        self._last: VehicleState | None = None
        self._last_depth: np.ndarray | None = None
        self._pending_subframes = 0  # rendered since the last window (advance spans included)
        self._depth_version = 0  # bumped by every render into _last_depth (the scratch is reused)
        self._flow_version = -1  # the depth version _flow_cache was computed on
        self._flow_cache: dict[int, float] = {}
        self._pending_events: list[np.ndarray] = []
        self._pool = (ThreadPoolExecutor(cfg.render_threads - 1, thread_name_prefix="render")
                      if cfg.render_threads > 1 else None)
        # with a pool, every sub-frame renders into a kept buffer (a fresh 320×240 frame per
        # sub-frame is ~0.9 MB of new pages each time): the one consumed, plus 2 ahead per thread
        self._ring = [self.renderer.new_frame() for _ in range(2 * cfg.render_threads + 1)] if self._pool else []

    def close(self) -> None:
        """Stop the render threads (if any)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def reset(self, scene: Scene, state: VehicleState) -> SensorOutput:
        """Start (or restart) at ``state``: the event references are its grayscale. Returns its
        frame with an all-zero BEM (no window yet) and ``n_subframes`` = 0."""
        frame = self.renderer.render(scene, state.pos_ned_m, state.q_frd_to_ned, state.t_us * 1e-6)
        self.events.reset(frame.gray, float(state.t_us))
        self._last, self._last_depth = state, frame.depth_m
        self._depth_version += 1
        self._pending_subframes, self._pending_events = 0, []
        bem = np.zeros(frame.depth_m.shape, np.uint8)
        cam = self.cfg.camera
        nd, nb = network_input(frame.depth_m, bem, depth_min_m=cam.depth_min_m, depth_max_m=cam.depth_max_m,
                               size_px=self.cfg.network_size_px)
        return SensorOutput(state.t_us, frame.depth_m, frame.gray, bem, nd, nb, 0)

    def _flow_px_s(self, state: VehicleState) -> float:
        """Flow bound over the span from the last rendered state to ``state``: the larger of
        the two end states' bounds on the last rendered depth (cached per state and depth: a
        skipped state leaves both unchanged)."""
        if self._flow_version != self._depth_version:
            self._flow_version, self._flow_cache = self._depth_version, {}
        flows = []
        for s in (self._last, state):
            f = self._flow_cache.get(s.t_us)
            if f is None:
                v, w = _cam_motion(s)
                f = self._flow_cache[s.t_us] = flow_bound_px_s(
                    self.cfg.camera, v, w, depth_m=self._last_depth, extra_speed_m_s=self.cfg.max_obstacle_speed_m_s,
                    rays_cam=self._rays)
            flows.append(f)
        return max(flows)

    def plan(self, state: VehicleState) -> int:
        """Sub-frame count for the window ending at ``state``."""
        assert self._last is not None
        return subframe_count(self.cfg.subframes, self._flow_px_s(state), (state.t_us - self._last.t_us) * 1e-6)

    def due(self, state: VehicleState) -> bool:
        """Whether some pixel may have moved ``max_px_per_subframe`` since the last rendered
        state (adaptive mode; always in fixed mode): :meth:`advance` renders only then."""
        assert self._last is not None
        sub = self.cfg.subframes
        if sub.mode == "fixed":
            return True
        return self._flow_px_s(state) * (state.t_us - self._last.t_us) * 1e-6 >= sub.max_px_per_subframe

    def _span(self, scene: Scene, state: VehicleState, keep_events: bool, n_subframes: int | None,
              final_fresh: bool):
        """Render the sub-frames from the last state to ``state`` (poses: Hermite position and
        slerp attitude between the two) and feed them to the event model."""
        if self._last is None:
            raise ValueError("SensorHead.window before reset(scene, state)")
        a = self._last
        if not state.t_us > a.t_us:
            raise ValueError(f"state time {state.t_us} us is not after the previous one ({a.t_us} us)")
        n = self.plan(state) if n_subframes is None else int(n_subframes)
        dt_s = (state.t_us - a.t_us) * 1e-6
        v0 = np.nan_to_num(np.asarray(a.vel_ned_m_s, dtype=np.float64))
        v1 = np.nan_to_num(np.asarray(state.vel_ned_m_s, dtype=np.float64))
        poses = []
        for i in range(1, n + 1):
            tau = i / n
            if i == n:
                pos, q = state.pos_ned_m, state.q_frd_to_ned
            else:
                pos, q = interpolate_pose(a.pos_ned_m, v0, a.q_frd_to_ned, state.pos_ned_m, v1,
                                          state.q_frd_to_ned, dt_s, tau)
            poses.append((pos, q, a.t_us + tau * (state.t_us - a.t_us)))
        frame = None
        for i, frame in enumerate(self._render_in_order(scene, poses, final_fresh)):  # to its end: joins the pool
            t_us = poses[i][2]
            ev = self.events.step(frame.gray, t_us, events=keep_events)
            if keep_events and ev is not None:
                self._pending_events.append(ev)
        assert frame is not None
        self._last, self._last_depth = state, frame.depth_m
        self._depth_version += 1
        self._pending_subframes += n
        return frame

    def _render_in_order(self, scene: Scene, poses: list, final_fresh: bool):
        """The span's frames in time order. Here: rendered into the scratch buffer (the last
        into a fresh one when it is the window's). With a pool (``render_threads`` > 1), the
        frames are shared out as they come: every render thread, this one included, takes the
        next frame not yet taken, into the ring slot of its index, at most ``len(ring) − 1``
        ahead of the frame the event model is consuming; this thread takes one whenever the
        frame it must hand over next is not ready yet, and otherwise feeds the event model.
        Why (session 14): with a fixed share (this thread every third frame) the pool thread
        was the bottleneck of a lockstep window (11.8 of 15.6 ms busy, this thread waiting
        3.6 ms for it); sharing by demand keeps both threads busy whatever the event model's
        cost relative to a render."""
        n = len(poses)

        def render(i: int, out):
            pos, q, t_us = poses[i]
            return self.renderer.render(scene, pos, q, t_us * 1e-6, out=out)

        if self._pool is None or n == 1:
            for i in range(n):
                yield render(i, None if final_fresh and i == n - 1 else self._scratch)
            return
        ring = self._ring
        share = _FrameShare(n, len(ring))

        def out_for(i: int):
            return None if final_fresh and i == n - 1 else ring[i % len(ring)]

        def worker() -> None:
            i = -1
            try:
                while (i := share.take(wait=True)) is not None:
                    share.put(i, render(i, out_for(i)))
            except BaseException as e:
                share.fail(i, e)
                raise

        workers = []
        try:
            workers.extend(self._pool.submit(worker) for _ in range(self.cfg.render_threads - 1))
            for i in range(n):
                while not share.ready(i):
                    j = share.take(wait=False)
                    if j is None:
                        share.wait_for(i)
                        break
                    share.put(j, render(j, out_for(j)))
                yield share.frames[i]
                share.consumed(i)
        finally:  # the span's end, or an error here or downstream: no render may outlive the span
            share.stop()
            for w in workers:
                w.exception()  # waits (an error that no consumed frame needed is dropped with the span)

    def advance(self, scene: Scene, state: VehicleState, *, keep_events: bool = False,
                n_subframes: int | None = None) -> int:
        """Render up to ``state`` without closing the window: its events stay pending for the
        next :meth:`window`. A process that receives states faster than it publishes frames
        renders each state's span as it arrives (true intermediate poses), so at the control
        instant only the last span is left. A state the image has not yet moved a sub-frame's
        spacing from the last rendered one is skipped (:meth:`due`): the next span starts from
        the earlier state. Returns the sub-frames rendered (0: skipped)."""
        if n_subframes is None and not self.due(state):
            return 0
        before = self._pending_subframes
        self._span(scene, state, keep_events, n_subframes, final_fresh=False)
        return self._pending_subframes - before

    def window(self, scene: Scene, state: VehicleState, *, keep_events: bool = False,
               n_subframes: int | None = None) -> SensorOutput:
        """Advance to ``state`` (a later time than the last call) and encode the window since
        the previous :meth:`window` (or :meth:`reset`), including any :meth:`advance` spans."""
        frame = self._span(scene, state, keep_events, n_subframes, final_fresh=True)
        bem = bem_from_counts(self.events.pop_net_counts())
        cam = self.cfg.camera
        nd, nb = network_input(frame.depth_m, bem, depth_min_m=cam.depth_min_m,
                               depth_max_m=cam.depth_max_m, size_px=self.cfg.network_size_px)
        events = np.concatenate(self._pending_events) if keep_events and self._pending_events else None
        n, self._pending_subframes, self._pending_events = self._pending_subframes, 0, []
        return SensorOutput(state.t_us, frame.depth_m, frame.gray, bem, nd, nb, n, events)
