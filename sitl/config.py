"""SITL process configuration (frozen; validated on construction)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from sitl.sim import SimConfig

__all__ = ["SitlConfig"]


@dataclass(frozen=True)
class SitlConfig:
    """Everything ``python -m sitl`` / ``tools/launch_sitl`` needs.

    Ports follow PX4 SITL (``px4-rc.mavlink``): the API link binds 14580+N and sends to 14540+N,
    the GCS link binds 18570+N and sends to 14550. MAV_SYS_ID is N+1.
    """

    instance: int = 0
    sim: SimConfig = field(default_factory=SimConfig)
    speed_factor: float = 1.0  # simulated seconds per wall second when free running
    lockstep: bool = False
    lockstep_rate_hz: float = 30.0  # one lockstep period = one control period of the companion
    bind_host: str = "127.0.0.1"
    remote_host: str = "127.0.0.1"
    log_dir: Path | None = None
    scene: str | None = None  # "static:17", "forest:3" or a scene file
    vehicle_name: str | None = None  # Zenoh key segment; default "quad<instance>"
    zenoh: bool = True
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    # Zenoh ground-truth state rate (sim time), plus every control boundary. Every physics step by
    # default: perception renders each state's span as it arrives, so the shorter the spans, the
    # less is left to render at a control instant (lower frame-to-setpoint latency in
    # tools/bench companion)
    state_rate_hz: float = 300.0
    duration_s: float = math.inf  # stop after this much simulated time (tests, benchmarks)
    latency_log: Path | None = None  # CSV of stamped setpoints' arrival latency (tools/bench companion)

    def __post_init__(self) -> None:
        if not 0 <= self.instance <= 9:
            raise ValueError(f"instance must be 0..9 (ports 14540+N), got {self.instance}")
        if not (self.speed_factor > 0 and math.isfinite(self.speed_factor)):
            raise ValueError(f"speed factor must be a positive number, got {self.speed_factor}")
        steps = self.sim.vehicle.physics_rate_hz / self.lockstep_rate_hz
        if self.lockstep_rate_hz <= 0 or abs(steps - round(steps)) > 1e-9:
            raise ValueError(
                f"lockstep rate {self.lockstep_rate_hz} Hz must divide the physics rate "
                f"{self.sim.vehicle.physics_rate_hz} Hz"
            )
        if not 0 < self.state_rate_hz <= self.sim.vehicle.physics_rate_hz:
            raise ValueError(f"state rate must be in (0, physics rate], got {self.state_rate_hz}")

    @property
    def sysid(self) -> int:
        return self.instance + 1

    @property
    def api_ports(self) -> tuple[int, int]:
        """(local bind, remote) of the offboard/API link."""
        return 14580 + self.instance, 14540 + self.instance

    @property
    def gcs_ports(self) -> tuple[int, int]:
        return 18570 + self.instance, 14550

    @property
    def vehicle(self) -> str:
        return self.vehicle_name or f"quad{self.instance}"
