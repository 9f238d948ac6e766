"""Companion configuration (frozen, validated)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

__all__ = ["CompanionConfig"]


@dataclass(frozen=True)
class CompanionConfig:
    """``python -m autopilot_bridge``: the ONNX policy flies the autopilot over MAVLink offboard.

    ``mavlink_url`` is any pymavlink URL: ``udpin:0.0.0.0:14540`` (PX4 SITL's API link, the
    default), ``udpout:192.168.1.10:14580``, ``/dev/ttyAMA0,921600`` for a flight controller on a
    serial port. ``mission``: ``auto`` arms, takes off, switches to OFFBOARD and flies to the
    goal; ``wait`` never arms and only flies while a ground station has put the vehicle in OFFBOARD.
    """

    model: Path
    mavlink_url: str = "udpin:127.0.0.1:14540"
    vehicle: str = "quad0"
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    speed_m_s: float = 5.0
    course_alt_m: float = 3.0
    goal_x_m: float = 60.0
    mission: str = "auto"  # auto | wait
    end_action: str = "hold"  # hold | land
    setpoint_rate_hz: float = 30.0  # >= 20: PX4 needs > 2 Hz, MAVSDK streams 20 Hz
    max_frame_age_s: float = 0.1  # older frames (simulated clock) -> zero-velocity hold
    telemetry_timeout_s: float = 1.0  # no autopilot telemetry this long -> stop commanding
    health_timeout_s: float = 30.0
    takeoff_timeout_s: float = 30.0
    flight_timeout_s: float = 120.0
    # keep-warm: a shadow decision on the latest frame this long (wall clock) before the next
    # frame is due, from the frames' arrival period, while the policy flies; 0 = off. Why and
    # what it costs: autopilot_bridge/companion.py, "Keep-warm". Off in lockstep
    # (tools/fly), where frames follow each other as fast as the stack runs.
    keep_warm_lead_ms: float = 8.0
    sysid: int = 1  # a companion shares the vehicle's system id
    compid: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER

    def __post_init__(self) -> None:
        if self.mission not in ("auto", "wait"):
            raise ValueError(f"mission must be 'auto' or 'wait', got {self.mission!r}")
        if self.end_action not in ("hold", "land"):
            raise ValueError(f"end_action must be 'hold' or 'land', got {self.end_action!r}")
        if not 20.0 <= self.setpoint_rate_hz <= 200.0:
            raise ValueError(f"setpoint_rate_hz must be in [20, 200], got {self.setpoint_rate_hz}")
        if not (0.5 <= self.speed_m_s <= 20.0 and 0.5 <= self.course_alt_m <= 10.0):
            raise ValueError("speed_m_s must be in [0.5, 20] and course_alt_m in [0.5, 10]")
        if not 0.0 <= self.keep_warm_lead_ms < 1000.0:
            raise ValueError(f"keep_warm_lead_ms must be in [0, 1000), got {self.keep_warm_lead_ms}")
        if not (self.max_frame_age_s > 0 and math.isfinite(self.max_frame_age_s)):
            raise ValueError(f"max_frame_age_s must be > 0, got {self.max_frame_age_s}")
