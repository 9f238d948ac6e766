"""The SITL process loop: simulation + two MAVLink links + Zenoh state, paced in real time,
faster than real time (``speed_factor``) or in lockstep.

Pacing rules (one comment per rule, as in ArduPilot's SITL JSON example):
- Free running: the simulated clock follows ``wall * speed_factor``; when the CPU cannot keep up
  the simulation runs as fast as it can and the clock falls behind (never skips physics).
- Lockstep: the clock advances one lockstep period (one companion control period) only after a
  SET_POSITION_TARGET_LOCAL_NED whose ``time_boot_ms`` is at least the current simulated time in ms
  has arrived: the answer to the telemetry of that instant. After each advance the SITL sends
  LOCAL_POSITION_NED and ATTITUDE_QUATERNION stamped with the new time and publishes the Zenoh
  state, then waits. Setpoints answer lockstep in every mode but steer only in OFFBOARD (PX4).
- HEARTBEAT is sent on the wall clock at 1 Hz in every mode, even while lockstep waits.
"""
from __future__ import annotations

import logging
import select
import time

from pymavlink.dialects.v20 import common as mavlink

from sitl import telemetry
from sitl.config import SitlConfig
from sitl.handlers import MavlinkHandler
from sitl.link import TlogWriter, UdpLink
from sitl.sim import Simulation, World

__all__ = ["SitlServer"]

log = logging.getLogger("sitl.server")
M = mavlink
_MAX_BATCH_WALL_S = 0.005  # poll the links at least every 5 ms of wall time


class SitlServer:
    def __init__(self, cfg: SitlConfig, world: World | None = None, scene_json: str | None = None) -> None:
        self.cfg = cfg
        self.sim = Simulation(cfg.sim, world)
        self.tlog = None
        if cfg.log_dir is not None:
            stamp = time.strftime("%Y%m%d-%H%M%S")
            self.tlog = TlogWriter(cfg.log_dir / f"sitl{cfg.instance}-{stamp}.tlog")
        api_local, api_remote = cfg.api_ports
        gcs_local, gcs_remote = cfg.gcs_ports
        self.links: list[UdpLink] = []
        try:
            self.links.append(UdpLink("api", (cfg.bind_host, api_local), (cfg.remote_host, api_remote), cfg.sysid, tlog=self.tlog))
            self.links.append(UdpLink("gcs", (cfg.bind_host, gcs_local), (cfg.remote_host, gcs_remote), cfg.sysid, tlog=self.tlog))
        except OSError:
            self.close()
            raise
        self._answered_ms = -1
        self.handler = MavlinkHandler(self.sim, cfg.sysid, on_setpoint_stamp=self._on_stamp)
        self.bus = None
        if cfg.zenoh:
            from sitl.bus import StateBus, zenoh_config

            self.bus = StateBus(
                cfg.vehicle, zenoh_config(cfg.zenoh_connect, cfg.zenoh_listen), (lambda: scene_json) if scene_json else None
            )
        rate = int(cfg.sim.vehicle.physics_rate_hz)
        self._state_every = max(1, round(rate / cfg.state_rate_hz))
        self._control_steps = round(rate / cfg.lockstep_rate_hz)  # physics steps per control period
        self._stop = False
        # (stamp ms, arrival µs on the continuous simulated clock, nav_state at arrival)
        self._latency: list[tuple[int, float, int]] | None = [] if cfg.latency_log is not None else None
        self._wall0, self._sim0_us = time.monotonic(), 0
        self._hb_nav = self.sim.commander.nav_state
        self._hb_next = 0.0

    # ------------------------------------------------------------------ lifecycle
    def describe(self) -> list[str]:
        api, gcs = self.links
        lines = [
            f"MAVLink API link  udp {api.local[0]}:{api.local[1]} -> {api.remote[0]}:{api.remote[1]}  "
            f"(MAVSDK / companion: udpin://0.0.0.0:{api.default_remote[1]})",
            f"MAVLink GCS link  udp {gcs.local[0]}:{gcs.local[1]} -> {gcs.remote[0]}:{gcs.remote[1]}  "
            f"(QGroundControl: auto-connects on UDP {gcs.default_remote[1]}; MAVProxy: mavproxy.py --master=udpin:0.0.0.0:{gcs.default_remote[1]})",
        ]
        if self.bus is not None:
            lines.append(
                f"Zenoh             state fusionfly/{self.cfg.vehicle}/sim/state, scene fusionfly/{self.cfg.vehicle}/sim/scene"
            )
        if self.tlog is not None:
            lines.append(f"Telemetry log     {self.tlog.path}")
        return lines

    def request_stop(self) -> None:
        self._stop = True

    def close(self) -> None:
        if getattr(self, "_latency", None) is not None:
            # stamp = the frame's capture time (ms); latency = arrival - stamp on the simulated clock
            lines = ["stamp_ms,arrival_us,latency_ms,nav_state"] + [
                f"{s},{a:.0f},{(a - s * 1000) / 1000:.3f},{n}" for s, a, n in self._latency]
            self.cfg.latency_log.write_text("\n".join(lines) + "\n")
        for link in self.links:
            link.close()
        if self.tlog is not None:
            self.tlog.close()
        if getattr(self, "bus", None) is not None:
            self.bus.close()
            self.bus = None

    # ------------------------------------------------------------------ internals
    def _on_stamp(self, time_boot_ms: int) -> None:
        self._answered_ms = max(self._answered_ms, time_boot_ms)
        if self._latency is not None and time_boot_ms > 0 and not self.cfg.lockstep:
            # arrival on the continuous simulated clock (the integer step clock is 3.3 ms coarse)
            now_us = self._sim0_us + (time.monotonic() - self._wall0) * self.cfg.speed_factor * 1e6
            self._latency.append((time_boot_ms, now_us, self.sim.commander.nav_state))

    def _poll(self, timeout_s: float) -> None:
        if timeout_s > 0:
            try:
                select.select(self.links, [], [], timeout_s)
            except InterruptedError:
                return
        for link in self.links:
            for msg in link.receive():
                self.handler.handle(link, msg)
        self._mode_heartbeat()

    def _mode_heartbeat(self) -> None:
        # A mode change is announced at once (a failsafe must not wait up to 1 s to be seen);
        # arming is not, so MAVSDK's offboard stream trap (mavlink.md §4) is never sprung.
        if self.sim.commander.nav_state != self._hb_nav:
            self._heartbeat()
            self._hb_next = time.monotonic() + 1.0

    def _heartbeat(self) -> None:
        self._hb_nav = self.sim.commander.nav_state
        hb = telemetry.heartbeat(self.sim)
        for link in self.links:
            link.send(hb)

    def _step(self) -> None:
        sim = self.sim
        sim.step()
        if sim.commander.nav_state != self._hb_nav:
            self._mode_heartbeat()
        # the state rate, plus every control-period boundary (the perception frame grid).
        # Free running, published before the MAVLink telemetry is built and sent: the state
        # starts perception's render, the first stage of the frame-to-setpoint latency (tools/
        # bench companion). In lockstep the boundary state goes out last, in
        # _lockstep_boundary, after all of that instant's telemetry: then its frame cannot
        # reach the companion before the telemetry of the same instant, and every decision
        # sees the same state (session 9: a flight differed once in three runs without it).
        boundary = sim.steps % self._control_steps == 0
        due = boundary or sim.steps % self._state_every == 0
        if self.bus is not None and due and not (self.cfg.lockstep and boundary):
            self.bus.publish(sim.vehicle_state(self.bus.seq))
        t = sim.t_us
        built: dict[int, M.MAVLink_message] = {}  # a message due on both links is built once
        for link in self.links:
            for msg_id in self.handler.schedule(link).due(t):
                msg = built.get(msg_id)
                if msg is None:
                    msg = built[msg_id] = telemetry.BUILDERS[msg_id](sim)
                link.send(msg)
        texts = sim.commander.texts
        while texts:
            st = texts.popleft()
            msg = M.MAVLink_statustext_message(st.severity, st.text.encode())
            for link in self.links:
                link.send(msg)

    def _lockstep_boundary(self) -> None:
        sim = self.sim
        for link in self.links:
            link.send(telemetry.BUILDERS[M.MAVLINK_MSG_ID_LOCAL_POSITION_NED](sim))
            link.send(telemetry.BUILDERS[M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION](sim))
        # The boundary state goes out after the boundary telemetry (see _step). A resend repeats
        # it: a perception process that joined late renders it, one that already did
        # republishes its frame for the same instant.
        if self.bus is not None:
            self.bus.publish(sim.vehicle_state(self.bus.seq))

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        cfg = self.cfg
        sim = self.sim
        dt_us = 1e6 / cfg.sim.vehicle.physics_rate_hz
        end_us = cfg.duration_s * 1e6
        self._hb_next = time.monotonic()
        wall0, sim0 = time.monotonic(), sim.t_us
        self._wall0, self._sim0_us = wall0, sim0
        if cfg.lockstep:
            self._lockstep_boundary()
        while not self._stop and sim.t_us < end_us:
            now = time.monotonic()
            if now >= self._hb_next:
                self._heartbeat()
                if cfg.lockstep:
                    # UDP may lose the boundary telemetry, or nobody listened yet: repeat it
                    # with each heartbeat while waiting, so a late client can answer.
                    self._lockstep_boundary()
                self._hb_next = self._hb_next + 1.0 if now - self._hb_next < 1.0 else now + 1.0
            hb_next = self._hb_next
            if cfg.lockstep:
                if self._answered_ms >= sim.t_us // 1000:
                    for _ in range(self._control_steps):
                        self._step()
                    self._lockstep_boundary()
                    self._poll(0.0)
                else:
                    self._poll(min(max(hb_next - now, 0.0), 0.05))
                continue
            target_us = sim0 + (now - wall0) * cfg.speed_factor * 1e6
            deadline = now + _MAX_BATCH_WALL_S
            while sim.t_us + dt_us <= target_us and sim.t_us < end_us:
                self._step()
                if time.monotonic() > deadline:
                    break
            wait_s = (sim.t_us + dt_us - target_us) / (cfg.speed_factor * 1e6)
            self._poll(min(max(wait_s, 0.0), max(hb_next - time.monotonic(), 0.0), 0.05))
        return 0
