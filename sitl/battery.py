"""A simple 4S LiPo: rotor power from momentum theory, linear open-circuit voltage, internal resistance.

Per-rotor induced power P_i = T_i^1.5 / sqrt(2 rho A) divided by a figure of merit times motor
efficiency (0.5 overall), plus 0.5 A of avionics. Hover (7.4 N total) draws about 7 A, full
throttle (34 N) about 70 A, so a 1500 mAh pack lasts about 12 minutes in hover. Thrust does not sag
with voltage (PX4 compensates the sag with battery-voltage scaling of the thrust command).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["BatteryConfig", "Battery"]

_RHO = 1.225
_DISK_AREA_M2 = math.pi * 0.0635**2  # 5 inch propeller


@dataclass(frozen=True)
class BatteryConfig:
    cells: int = 4
    capacity_mah: float = 1500.0
    cell_full_v: float = 4.2
    cell_empty_v: float = 3.3
    internal_resistance_ohm: float = 0.02
    efficiency: float = 0.5
    avionics_current_a: float = 0.5


class Battery:
    def __init__(self, cfg: BatteryConfig = BatteryConfig()) -> None:
        self.cfg = cfg
        self.consumed_mah = 0.0
        self.current_a = cfg.avionics_current_a
        self.voltage_v = cfg.cells * cfg.cell_full_v

    @property
    def remaining(self) -> float:
        """State of charge in [0, 1]."""
        return max(0.0, 1.0 - self.consumed_mah / self.cfg.capacity_mah)

    def update(self, thrusts_n: tuple[float, ...], dt_s: float) -> None:
        c = self.cfg
        ocv = c.cells * (c.cell_empty_v + (c.cell_full_v - c.cell_empty_v) * self.remaining)
        k = 1.0 / math.sqrt(2.0 * _RHO * _DISK_AREA_M2)
        power_w = sum(max(t, 0.0) ** 1.5 for t in thrusts_n) * k / c.efficiency
        self.current_a = c.avionics_current_a + power_w / max(ocv, 1.0)
        self.voltage_v = ocv - self.current_a * c.internal_resistance_ohm
        self.consumed_mah += self.current_a * dt_s / 3.6
