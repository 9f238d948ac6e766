"""The companion computer's loop: perception frames in, ONNX policy, offboard velocity setpoints out.

One thread, one loop (decision: pymavlink is synchronous and the loop is tiny; the Zenoh
subscriber's callback only swaps in the newest frame). The loop sleeps in one ``select`` on the
frame pipe and the MAVLink socket; every iteration polls telemetry, advances the mission state
machine once per new frame (every ``MISSION_IDLE_S`` without frames) and, when a new frame
arrived or ``1/setpoint_rate_hz`` passed, sends
one SET_POSITION_TARGET_LOCAL_NED (LOCAL_NED, velocity xy + altitude hold, yaw 0 = course
heading) stamped with the frame's simulated time, which is also the lockstep answer. The policy
runs once per frame: a keep-alive resend (no new frame within the period) repeats its command.

Perception is part of the health check: the mission leaves "wait for health" only once the
first perception frame has arrived, and until then no setpoint is sent at all. Why (session 8):
a lockstep SITL's clock advances only when a setpoint answers it, and perception's event model
starts at the first state it receives; answering before perception is up let the clock run
while perception started, so the BEMs (and the flight of any model that reads events) depended
on how fast the processes came up. Now the clock stands at t = 0 until perception's first frame,
whatever order the processes are started in (tools/fly also starts the companion last).

Shadow decisions: from take-off on, on each new frame that the policy does not fly (take-off,
the OFFBOARD switch, a ground station's other mode when only flying in OFFBOARD, a stale-frame
hold), the policy still runs once after the frame's setpoint went out, and its command is
dropped: neither sent nor counted, and the flight's frame history is not touched. Why (session 14): idle through the take-off,
the first decision in OFFBOARD was the slowest of each flight (8.3-12.0 ms frame-to-setpoint in
four real-time flights of ``tools/bench companion``, whose p50 was 7.36 ms),
one sample per flight in the latency p99; the session, its memory arena and the caches are now
warm when the policy takes over.

Keep-warm (``keep_warm_lead_ms``, default 8 ms; 0 turns it off, and tools/fly does in
lockstep): while the policy flies, one more shadow decision runs on the latest frame that long
before the next frame is due (the last arrival plus the median of the last 8 arrival periods).
Why (session 14): idle for the 33 ms between frames, the network ran at about twice its
back-to-back time on this 2-core machine (``tools/latency_floor.py``: ONNX paced 2.3-3.6 ms
against 1.2-1.6 back to back), and the first call after a pause was the slowest of three in a
row (a development script). Cost: about one decision's CPU more per frame. Measured by
``tools/bench companion --keep-warm-ms 0`` against ``8``, alternated, without the floor and
with one lockstep run (frame-to-setpoint p50 / p99, ms): 6.79 / 9.91 -> 5.77 / 7.74,
7.82 / 11.06 -> 7.20 / 11.86, 7.82 / 10.86 -> 6.80 / 9.40; the decisions' own CPU fell from
2.69 / 2.97 / 3.11 to 1.91 / 2.61 / 2.46 ms, and the keep-warm runs cost 2.08 / 2.94 / 2.74 ms
per frame. A 4 ms lead was worse (p50 8.30 and 8.67 against 6.43 and 6.10 with 8 ms: the
keep-warm run then often overlaps the frame), 12 ms about the same as 8.

Safety (each with a STATUSTEXT and a log line):
- frame older than ``max_frame_age_s`` on the autopilot's clock, a policy error, a
  NaN output, or frames from a camera whose field of view is not the model's
  (OnnxPolicyRuntime.check_camera; before take-off that is a CompanionError: it never arms)
  -> zero-velocity hold setpoint at the course altitude;
- no autopilot telemetry for ``telemetry_timeout_s`` (wall clock) -> stop sending setpoints, so
  the autopilot's offboard-loss failsafe acts (COM_OF_LOSS_T).
"""
from __future__ import annotations

import collections
import enum
import logging
import math
import time

import numpy as np

from autopilot_bridge.config import CompanionConfig
from autopilot_bridge.frames import LatestFrame
from autopilot_bridge.telemetry import M, AutopilotLink
from policy.features import state_features
from policy.runtime import InputError, OnnxPolicyRuntime

__all__ = ["Companion", "Phase", "CompanionError"]

log = logging.getLogger("autopilot_bridge")
# the mission step's period when no new frame comes (health and timeout checks, all in wall
# seconds); with frames it runs once per frame
MISSION_IDLE_S = 0.5


class CompanionError(RuntimeError):
    pass


class Phase(enum.Enum):
    WAIT_HEALTH = "wait for a healthy autopilot"
    TAKEOFF = "take off"
    PRE_OFFBOARD = "stream setpoints before OFFBOARD"
    FLY = "fly the policy"
    DONE = "done"


class Companion:
    def __init__(self, cfg: CompanionConfig, link: AutopilotLink | None = None, frames: LatestFrame | None = None) -> None:
        self.cfg = cfg
        self.runtime = OnnxPolicyRuntime(cfg.model)
        self.history = self.runtime.new_history()  # the model's frame history (policy.history), reset in FLY
        self._shadow_history = self.runtime.new_history()  # the shadow decisions' own (docstring)
        self._shadowed = (-1, -1)  # the last frame (seq, t_us) a shadow decision ran on
        self._arrivals: collections.deque[float] = collections.deque(maxlen=9)  # new frames' arrival_s
        self._warm_at = float("inf")  # time.perf_counter() of the next keep-warm run (inf: none due)
        self.keep_warm_runs = 0
        self.keep_warm_cpu_s = 0.0
        self.link = link or AutopilotLink(cfg.mavlink_url, cfg.sysid, cfg.compid)
        self.frames = frames or LatestFrame(cfg.vehicle, cfg.zenoh_connect, cfg.zenoh_listen)
        self.phase = Phase.WAIT_HEALTH
        self._phase_t = time.monotonic()
        self._last_send = 0.0
        self._last_frame_seq = -1
        self._cmd_frame, self._cmd_vel = (-1, -1), (0.0, 0.0)  # the last frame (seq, t_us) the policy ran on, its command
        self._fly_since = float("inf")  # time.perf_counter() when FLY began
        self._pre_offboard_ms = -1
        self._last_advance = 0.0  # time.monotonic() of the last mission step
        self._holding_reason: str | None = None
        self._camera_bad: tuple[int, int] | None = None  # the last one it refused (logged once)
        self._silent = False
        self.decisions = 0
        self.decision_cpu_s = 0.0
        # per new frame flown: its arrival here -> its setpoint sent (wall s; the last ~5 min at 30 Hz)
        self.frame_to_setpoint_s: collections.deque[float] = collections.deque(maxlen=10_000)
        # the same frames split: arrival -> taken by the loop, and the policy's wall time (s)
        self.frame_to_loop_s: collections.deque[float] = collections.deque(maxlen=10_000)
        self.policy_wall_s: collections.deque[float] = collections.deque(maxlen=10_000)
        self._picked_s = float("nan")  # time.perf_counter() when the loop took the current frame
        self._policy_s = float("nan")
        self._stop = False
        self.exit_reason = ""

    def request_stop(self) -> None:
        self._stop = True

    def close(self) -> None:
        self.frames.close()
        self.link.close()

    # ------------------------------------------------------------------ commands
    def _model_state(self) -> np.ndarray:
        """The policy's state input from the latest telemetry (policy.features)."""
        tel = self.link.tel
        # course y = local-NED y: the course's centre line runs along +x through the start (home)
        return self.runtime.model_state(state_features(tel.vel_ned_m_s, tel.q_frd_to_ned, self.cfg.speed_m_s,
                                                       -tel.pos_ned_m[2], self.cfg.course_alt_m, tel.pos_ned_m[1]))

    def _camera_mismatch(self, frame) -> str | None:
        """None when the frame's native camera is the model's (or unknown); else the reason, logged
        in full once per camera size (check_camera itself passes a size it accepted at once)."""
        cam = frame.camera_px
        if cam is None:
            return None
        try:
            self.runtime.check_camera(*cam)
        except InputError as e:
            if cam != self._camera_bad:
                self._camera_bad = cam
                log.error("%s", e)
            want = self.runtime.camera
            return f"cam {cam[0]}x{cam[1]}, model {want['width_px']}x{want['height_px']}"  # fits a STATUSTEXT
        return None

    def _policy_velocity(self, frame) -> tuple[float, float] | None:
        bad_camera = self._camera_mismatch(frame)
        if bad_camera is not None:  # perception restarted with another camera: hold, say why
            self._hold(bad_camera)
            return None
        feats = self._model_state()
        t0, w0 = time.process_time(), time.perf_counter()
        try:
            last = self.history.last_t_us
            if last is not None and frame.t_us <= last:  # the simulator or perception started again
                log.warning("frame time went back (%d -> %d us): frame history restarted", last, frame.t_us)
                self.history.reset()
            depth, bem = self.history.stack(frame.t_us, frame.depth, frame.bem)
            vx, vy = self.runtime.velocity_command(depth, bem, feats, self.cfg.speed_m_s)
        except Exception as e:  # any runtime failure: hold, say why
            self._hold(f"policy error: {e}")
            return None
        finally:
            self.decision_cpu_s += time.process_time() - t0
            self._policy_s = time.perf_counter() - w0
            self.decisions += 1
        if not (math.isfinite(vx) and math.isfinite(vy)):
            self._hold("policy output NaN")
            return None
        return vx, vy

    def _note_arrival(self, arrival_s: float) -> None:
        """A new frame flown: schedule the keep-warm run at the next frame's expected arrival
        (this one's plus the median of the last arrival periods) less the lead."""
        a = self._arrivals
        a.append(arrival_s)
        if self.cfg.keep_warm_lead_ms <= 0 or len(a) < 3:
            return
        gaps = sorted(y - x for x, y in zip(list(a)[:-1], list(a)[1:]))
        self._warm_at = arrival_s + gaps[len(gaps) // 2] - self.cfg.keep_warm_lead_ms * 1e-3

    def _keep_warm(self, frame) -> None:
        """The keep-warm run (module docstring): a shadow decision on the latest frame, once per
        frame period, counted apart from the decisions."""
        self._warm_at = float("inf")  # until the next frame's arrival schedules the next one
        c0 = time.process_time()
        self._shadow(frame)
        self.keep_warm_runs += 1
        self.keep_warm_cpu_s += time.process_time() - c0

    def _shadow(self, frame) -> None:
        """One dropped decision on ``frame``: a frame the policy does not fly, or the keep-warm
        run (module docstring)."""
        self._shadowed = (frame.seq, frame.t_us)
        try:
            feats = self._model_state()
            self._shadow_history.reset()
            depth, bem = self._shadow_history.stack(frame.t_us, frame.depth, frame.bem)
            self.runtime.velocity_command(depth, bem, feats, self.cfg.speed_m_s)
        except Exception as e:  # the same failure will hold the vehicle once the policy flies
            log.debug("shadow decision failed: %s", e)

    def _hold(self, reason: str) -> None:
        if self._holding_reason != reason:
            self._holding_reason = reason
            log.warning("holding: %s", reason)
            self.link.statustext(M.MAV_SEVERITY_WARNING, f"companion hold: {reason}")

    def _send(self, now: float, frame) -> None:
        tel = self.link.tel
        if now - tel.last_rx_wall > self.cfg.telemetry_timeout_s:
            if not self._silent and tel.last_rx_wall > 0:
                self._silent = True
                log.error("autopilot telemetry lost: no more setpoints (autopilot failsafe takes over)")
            return
        self._silent = False
        if frame is None:  # perception not up yet: no answer, so a lockstep clock stands (docstring)
            return
        vel, timed = (0.0, 0.0), False
        fresh = (tel.sim_ms - frame.t_us / 1000.0) <= self.cfg.max_frame_age_s * 1000.0
        if self.phase == Phase.FLY and (self.cfg.mission == "auto" or tel.offboard):
            if not fresh:
                self._hold(f"perception frame {tel.sim_ms - frame.t_us / 1000.0:.0f} ms old")
            elif (frame.seq, frame.t_us) == self._cmd_frame:  # a keep-alive resend: that frame's command again
                vel = self._cmd_vel
            else:
                v = self._policy_velocity(frame)
                if v is not None:
                    vel = v
                    self._holding_reason = None
                self._cmd_frame, self._cmd_vel = (frame.seq, frame.t_us), vel
                timed = frame.arrival_s >= self._fly_since
        self.link.setpoint(frame.t_us // 1000, vel[0], vel[1], -self.cfg.course_alt_m)
        if self.phase not in (Phase.WAIT_HEALTH, Phase.DONE) and (frame.seq, frame.t_us) not in (self._cmd_frame, self._shadowed):
            self._shadow(frame)  # the policy did not fly this frame: keep it warm (module docstring)
        if timed:  # the policy ran on a frame that arrived while flying
            self.frame_to_setpoint_s.append(time.perf_counter() - frame.arrival_s)
            self.frame_to_loop_s.append(self._picked_s - frame.arrival_s)
            self.policy_wall_s.append(self._policy_s)
        self._last_send = now

    # ------------------------------------------------------------------ mission
    def _advance(self, now: float) -> None:
        cfg, tel, link = self.cfg, self.link.tel, self.link
        elapsed = now - self._phase_t
        if self.phase == Phase.WAIT_HEALTH:
            first = self.frames.latest()
            perception = first is not None
            bad_camera = self._camera_mismatch(first) if perception else None
            if bad_camera is not None:  # never take off on another camera's frames
                link.statustext(M.MAV_SEVERITY_CRITICAL, f"companion: {bad_camera}")
                raise CompanionError(f"perception's frames are not the model's camera ({bad_camera}): "
                                     f"run perception with --width {self.runtime.camera['width_px']} "
                                     f"--height {self.runtime.camera['height_px']} or that aspect ratio")
            if tel.sysid is not None and tel.healthy and tel.home and tel.pos_ms >= 0 and perception:
                self._enter(Phase.TAKEOFF if cfg.mission == "auto" else Phase.FLY)
                if cfg.mission == "auto":
                    link.set_param("MIS_TAKEOFF_ALT", cfg.course_alt_m)
                    if link.command(M.MAV_CMD_NAV_TAKEOFF) != M.MAV_RESULT_ACCEPTED:
                        raise CompanionError("NAV_TAKEOFF refused")
                    if link.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) != M.MAV_RESULT_ACCEPTED:
                        raise CompanionError(f"arming refused: {tel.texts[-1:] or 'no reason given'}")
            elif elapsed > cfg.health_timeout_s:
                raise CompanionError(f"not ready to fly after {cfg.health_timeout_s:.0f} s (heartbeat={tel.sysid is not None}, "
                                     f"sensors={tel.healthy}, home={tel.home}, perception frame={perception})")
        elif self.phase == Phase.TAKEOFF:
            if tel.mode == (4, 3) and abs(-tel.pos_ned_m[2] - cfg.course_alt_m) < 0.3:
                self._enter(Phase.PRE_OFFBOARD)
                self._pre_offboard_ms = self._mission_ms()
            elif elapsed > cfg.takeoff_timeout_s:
                raise CompanionError(f"take-off did not complete within {cfg.takeoff_timeout_s:.0f} s (mode {tel.mode}, "
                                     f"altitude {-tel.pos_ned_m[2]:.1f} m)")
        elif self.phase == Phase.PRE_OFFBOARD:
            if self._mission_ms() - self._pre_offboard_ms >= 500:  # half a second of stream, like MAVSDK's start()
                result = link.command(M.MAV_CMD_DO_SET_MODE, 1 | 128, 6, 0)
                if result != M.MAV_RESULT_ACCEPTED:
                    raise CompanionError(f"OFFBOARD refused (result {result})")
                self._enter(Phase.FLY)
        elif self.phase == Phase.FLY:
            if tel.pos_ned_m[0] >= cfg.goal_x_m:
                self.exit_reason = f"goal reached at x = {tel.pos_ned_m[0]:.1f} m"
                if cfg.end_action == "land":
                    link.command(M.MAV_CMD_NAV_LAND)
                else:
                    link.command(M.MAV_CMD_DO_SET_MODE, 1 | 128, 4, 3)
                self._enter(Phase.DONE)
            elif cfg.mission == "auto" and not tel.offboard and elapsed > 2.0:
                self.exit_reason = f"vehicle left OFFBOARD (mode {tel.mode})"
                self._enter(Phase.DONE)

    def _is_new(self, frame) -> bool:
        """A frame the loop has not answered yet."""
        return frame is not None and frame.seq != self._last_frame_seq

    def _mission_ms(self) -> int:
        """The mission's clock: the newest frame's capture time (ms), else the telemetry's. The
        mission step runs on each new frame, when the telemetry of that instant is in (run());
        timing it by frames keeps a lockstep flight the same from run to run, where the time
        of the last telemetry message parsed depends on when the loop happened to wake."""
        frame = self.frames.latest()
        return frame.t_us // 1000 if frame is not None else self.link.tel.sim_ms

    def _enter(self, phase: Phase) -> None:
        log.info("phase: %s", phase.value)
        if phase == Phase.FLY:
            self._fly_since = time.perf_counter()
            self.history.reset()  # as in training: a flight's frames start at its first decision
        self.phase = phase
        self._phase_t = time.monotonic()

    def run(self) -> int:
        """Fly until the goal (auto) or until stopped; 0 on success, 3 on a mission failure."""
        period = 1.0 / self.cfg.setpoint_rate_hz
        t_start = time.monotonic()
        fd = self.link.fileno()
        fds = () if fd is None else (fd,)
        try:
            while not self._stop and self.phase != Phase.DONE:
                now = time.monotonic()
                self.link.heartbeat(now)
                # sleep on the frame queue and the MAVLink socket together: a new frame wakes the
                # loop at once, and telemetry is parsed as it arrives, not on the frame's path
                # (autopilot_bridge/frames.py); a link without a descriptor is polled every 5 ms
                self.frames.wait(max(min(0.005, period, self._warm_at - time.perf_counter()), 0.0), fds)
                self.link.poll(timeout_s=0.0)
                # the mission step first, on each new frame (or, with none, every
                # MISSION_IDLE_S for the health and timeout checks): a frame is published after
                # the telemetry of its instant (the SITL sends it first in lockstep, and
                # perception renders for milliseconds), so the step sees that instant's state,
                # not whatever part of a telemetry burst had been parsed when the loop woke.
                # Its commands (take-off, OFFBOARD) wait for their ACK, and the frame taken
                # after them is the newest (so the first policy decision in OFFBOARD is made on
                # the frame of that instant, not on the one before it).
                if self._is_new(self.frames.latest()) or time.monotonic() - self._last_advance >= MISSION_IDLE_S:
                    self._advance(time.monotonic())
                    self._last_advance = time.monotonic()
                frame = self.frames.latest()
                self._picked_s = time.perf_counter()
                new_frame = self._is_new(frame)
                now = time.monotonic()
                if new_frame or now - self._last_send >= period:
                    if frame is not None:
                        self._last_frame_seq = frame.seq
                        if new_frame and self.phase == Phase.FLY:
                            self._note_arrival(frame.arrival_s)
                    self._send(now, frame)
                if frame is not None and self.phase == Phase.FLY and time.perf_counter() >= self._warm_at:
                    self._keep_warm(frame)
                if now - t_start > self.cfg.flight_timeout_s:
                    raise CompanionError(f"mission not finished after {self.cfg.flight_timeout_s:.0f} s")
        except CompanionError as e:
            log.error("%s", e)
            self.exit_reason = str(e)
            return 3
        return 0
