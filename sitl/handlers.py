"""Incoming MAVLink: commands, parameters, missions and offboard setpoints, answered like PX4.

Every COMMAND_LONG/COMMAND_INT addressed to us gets one COMMAND_ACK whose target is the sender's
sysid/compid (MAVSDK drops ACKs addressed elsewhere). Messages for another system id are dropped
and counted. Nothing a client sends can raise out of :meth:`MavlinkHandler.handle`: a message the
vehicle cannot use is dropped with a reason, and the vehicle keeps flying.
"""
from __future__ import annotations

import logging
import math
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from sitl import telemetry
from sitl.commander import NavState, nav_state_from_px4_mode
from sitl.link import UdpLink
from sitl.offboard import SetpointRejected, position_target_to_setpoint
from sitl.params import ParamError
from sitl.sim import Simulation

__all__ = ["MavlinkHandler"]

M = mavlink
log = logging.getLogger("sitl.handlers")
NAN = math.nan



class MavlinkHandler:
    def __init__(self, sim: Simulation, sysid: int, on_setpoint_stamp: Callable[[int], None] | None = None) -> None:
        self.sim = sim
        self.sysid = sysid
        self.on_setpoint_stamp = on_setpoint_stamp  # lockstep: time_boot_ms of each setpoint
        self.schedules: dict[str, telemetry.StreamSchedule] = {}
        self._warned: set[str] = set()
        self._dispatch = {
            "COMMAND_LONG": self._command_long,
            "COMMAND_INT": self._command_int,
            "PARAM_REQUEST_LIST": self._param_list,
            "PARAM_REQUEST_READ": self._param_read,
            "PARAM_SET": self._param_set,
            "MISSION_REQUEST_LIST": self._mission_list,
            "MISSION_CLEAR_ALL": self._mission_clear,
            "MISSION_COUNT": self._mission_count,
            "SET_POSITION_TARGET_LOCAL_NED": self._set_position_target,
            "PING": self._ping,
            "TIMESYNC": self._timesync,
        }

    def schedule(self, link: UdpLink) -> telemetry.StreamSchedule:
        sched = self.schedules.get(link.name)
        if sched is None:
            sched = self.schedules[link.name] = telemetry.StreamSchedule()
        return sched

    # ------------------------------------------------------------------ entry
    def handle(self, link: UdpLink, msg: M.MAVLink_message) -> None:
        if msg.get_msgbuf()[:1] == b"\xfe":
            link.drops["mavlink1-frame-accepted"] += 1  # PX4 accepts v1 too; we answer in v2
        fn = self._dispatch.get(msg.get_type())
        if fn is None:
            return  # HEARTBEAT, SYSTEM_TIME, ... need no answer
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.sysid):
            link.drop("other-system")
            return
        try:
            fn(link, msg)
        except Exception as e:  # a handler bug must not take the vehicle down
            link.drop(f"handler-error:{msg.get_type()}")
            log.exception("error handling %s: %s", msg.get_type(), e)

    def _say_once(self, key: str, severity: int, text: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            self.sim.commander.say(severity, text)

    # ------------------------------------------------------------------ commands
    def _ack(self, link: UdpLink, msg: M.MAVLink_message, command: int, result: int) -> None:
        link.send(M.MAVLink_command_ack_message(command, result, 255, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    def _command_long(self, link: UdpLink, msg: M.MAVLink_message) -> None:
        if msg.target_component not in (0, 1):
            link.drop("other-component")
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(link, msg, msg.command, p, alt_amsl_m=msg.param7)

    def _command_int(self, link: UdpLink, msg: M.MAVLink_message) -> None:
        if msg.target_component not in (0, 1):
            link.drop("other-component")
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._command(link, msg, msg.command, p, alt_amsl_m=msg.z)

    def _command(self, link: UdpLink, msg, cmd: int, p: tuple, alt_amsl_m: float) -> None:
        sim = self.sim
        c = sim.commander
        st = sim.state
        result = M.MAV_RESULT_UNSUPPORTED
        after: Callable[[], None] | None = None
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            result = c.arm(p[0] >= 0.5, force=int(p[1]) == 21196 if math.isfinite(p[1]) else False)
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            alt = alt_amsl_m - sim.cfg.vehicle.home_alt_m if math.isfinite(alt_amsl_m) else NAN
            result = c.takeoff(alt, st)
        elif cmd == M.MAV_CMD_NAV_LAND:
            result = c.set_mode(NavState.AUTO_LAND, st)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = c.set_mode(NavState.AUTO_RTL, st)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            state = None
            if math.isfinite(p[1]) and math.isfinite(p[2]) and int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                state = nav_state_from_px4_mode(int(p[1]) & 0xFF, int(p[2]) & 0xFF)
            if state is None:
                c.say(M.MAV_SEVERITY_WARNING, f"Mode change denied: unsupported mode {p[1]:.0f}/{p[2]:.0f}")
                result = M.MAV_RESULT_UNSUPPORTED
            else:
                result = c.set_mode(state, st)
        elif cmd in (M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, M.MAV_CMD_GET_HOME_POSITION):
            requested = {
                M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                M.MAV_CMD_REQUEST_PROTOCOL_VERSION: 300,
                M.MAV_CMD_GET_HOME_POSITION: M.MAVLINK_MSG_ID_HOME_POSITION,
            }.get(cmd, int(p[0]) if math.isfinite(p[0]) else -1)
            reply = self._requested_message(requested)
            if reply is not None:
                result = M.MAV_RESULT_ACCEPTED
                after = lambda: link.send(reply)  # noqa: E731  (ACK first, then the message)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = math.isfinite(p[0]) and math.isfinite(p[1]) and self.schedule(link).set_interval(int(p[0]), p[1])
            result = M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_UNSUPPORTED
        self._ack(link, msg, cmd, result)
        if after:
            after()

    def _requested_message(self, msg_id: int) -> M.MAVLink_message | None:
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return telemetry.autopilot_version(self.sysid)
        # PROTOCOL_VERSION (300) is not in pymavlink's dialects: UNSUPPORTED, which QGC accepts
        # (mavlink.md §5) and then assumes MAVLink 2 from AUTOPILOT_VERSION's capabilities.
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return telemetry.heartbeat(self.sim)
        return telemetry.build(msg_id, self.sim)  # None -> UNSUPPORTED (AVAILABLE_MODES, metadata, ...)

    # ------------------------------------------------------------------ parameters
    def _param_list(self, link: UdpLink, msg) -> None:
        params = self.sim.params
        n = len(params)
        for i, spec, value in params:
            link.send(telemetry.param_value(spec, value, i, n))

    def _param_read(self, link: UdpLink, msg) -> None:
        params = self.sim.params
        try:
            if msg.param_index >= 0:
                i, spec, value = list(params)[msg.param_index]
            else:
                name = _param_name(msg.param_id)
                spec, i, value = params.spec(name), params.index(name), params.get(name)
        except (IndexError, ParamError):
            link.drop("unknown-parameter")
            return
        link.send(telemetry.param_value(spec, value, i, len(params)))

    def _param_set(self, link: UdpLink, msg) -> None:
        params = self.sim.params
        name = _param_name(msg.param_id)
        try:
            spec = params.spec(name)
        except ParamError:
            link.drop("unknown-parameter")
            self.sim.commander.say(M.MAV_SEVERITY_WARNING, f"Parameter {name} unknown")
            return
        try:
            params.set(name, telemetry.decode_param(spec, msg.param_value))
        except ParamError as e:
            self.sim.commander.say(M.MAV_SEVERITY_WARNING, str(e))  # echo the unchanged value below
        link.send(telemetry.param_value(spec, params.get(name), params.index(name), len(params)))

    # ------------------------------------------------------------------ missions (always empty)
    def _mission_list(self, link: UdpLink, msg) -> None:
        link.send(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type))

    def _mission_clear(self, link: UdpLink, msg) -> None:
        link.send(M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), M.MAV_MISSION_ACCEPTED, msg.mission_type))

    def _mission_count(self, link: UdpLink, msg) -> None:
        result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED
        link.send(M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result, msg.mission_type))

    # ------------------------------------------------------------------ misc
    def _ping(self, link: UdpLink, msg) -> None:
        if msg.target_system == 0:  # a request: answer it
            link.send(M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()))

    def _timesync(self, link: UdpLink, msg) -> None:
        if msg.tc1 == 0:
            link.send(M.MAVLink_timesync_message(self.sim.t_us * 1000, msg.ts1, msg.get_srcSystem(), msg.get_srcComponent()))

    # ------------------------------------------------------------------ offboard
    def _set_position_target(self, link: UdpLink, msg) -> None:
        try:
            sp = position_target_to_setpoint(
                msg.coordinate_frame, msg.type_mask, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz),
                msg.yaw, msg.yaw_rate, self.sim.state,
            )
        except SetpointRejected as e:
            link.drop(e.reason)
            self._say_once(e.reason, M.MAV_SEVERITY_WARNING, str(e))
            return
        self.sim.commander.offboard_setpoint(sp)
        if self.on_setpoint_stamp is not None:
            self.on_setpoint_stamp(msg.time_boot_ms)


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]
