"""One simulated vehicle without transport: JSBSim body + PX4-like controller + commander + battery + world.

This is the object both the MAVLink SITL (``sitl.server``) and the in-process closed-loop runner
drive; they differ only in how commands reach it. The clock is an integer count of physics steps,
``t_us = steps * 1e6 // physics_rate_hz``: exact, drift-free and identical in every process.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

from pymavlink.dialects.v20 import common as mavlink

from sitl.battery import Battery, BatteryConfig
from sitl.collision import CollisionMonitor
from sitl.commander import Commander
from sitl.control import MulticopterController, TrajectorySetpoint
from sitl.msgs import VehicleState
from sitl.params import Params
from sitl.vehicle import MOTOR_THRUST_MAX_N, JsbsimQuad, VehicleConfig

__all__ = ["SimConfig", "Simulation", "World"]


class World(Protocol):
    """What the simulation needs from a scene (``sitl.world.Scene`` is one)."""

    def obstacles_at(self, t_s: float): ...  # -> sitl.world.ObstacleSnapshot


@dataclass(frozen=True)
class SimConfig:
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    battery: BatteryConfig = field(default_factory=BatteryConfig)
    vehicle_radius_m: float = 0.15  # collision sphere: rotor tips at 0.0775/0.10 m arms + props
    params: tuple[tuple[str, float], ...] = ()  # PX4 parameter overrides

    def __post_init__(self) -> None:
        if not 0.0 < self.vehicle_radius_m < 2.0:
            raise ValueError(f"vehicle_radius_m must be in (0, 2), got {self.vehicle_radius_m}")


class Simulation:
    def __init__(self, cfg: SimConfig = SimConfig(), world: World | None = None) -> None:
        self.cfg = cfg
        self.params = Params(dict(cfg.params))
        self.vehicle = JsbsimQuad(cfg.vehicle)
        self.dt_s = self.vehicle.dt_s
        self.controller = MulticopterController(self.params, self.dt_s)
        self.commander = Commander(self.params, self.dt_s)
        self.battery = Battery(cfg.battery)
        self.world = world
        self._collisions = CollisionMonitor(world, cfg.vehicle_radius_m, self.dt_s) if world is not None else None
        self.collision_t_us: int | None = None
        self.clearance_m = math.inf  # to the nearest obstacle, this step
        self.steps = 0
        self.motor_cmd = (0.0, 0.0, 0.0, 0.0)
        self.setpoint = TrajectorySetpoint(idle=True)
        self.min_clearance_m = math.inf

    @property
    def t_us(self) -> int:
        return self.steps * 1_000_000 // int(self.cfg.vehicle.physics_rate_hz)

    @property
    def state(self):
        return self.vehicle.state

    def step(self) -> None:
        """Advance exactly one physics period."""
        st = self.vehicle.state
        cmd = self.commander
        self.setpoint = cmd.update(self.t_us, st, self.controller.collective_thrust_norm)
        self.motor_cmd = self.controller.update(st, self.setpoint)
        self.vehicle.step(self.motor_cmd)
        self.steps += 1
        self.battery.update(tuple(u * MOTOR_THRUST_MAX_N for u in self.motor_cmd), self.dt_s)
        cmd.battery_remaining = self.battery.remaining
        if self._collisions is not None:
            st = self.vehicle.state
            c = self._collisions.clearance(st.pos_ned_m, st.vel_ned_m_s, self.t_us / 1e6)
            self.clearance_m = c
            self.min_clearance_m = min(self.min_clearance_m, c)
            if c < 0.0 and not cmd.collided:
                cmd.collided = True
                self.collision_t_us = self.t_us
                p = self.vehicle.state.pos_ned_m
                cmd.say(mavlink.MAV_SEVERITY_CRITICAL, f"Collision at x={p[0]:.1f} y={p[1]:.1f} alt={-p[2]:.1f}")

    def run_until(self, t_us: int) -> None:
        while self.t_us < t_us:
            self.step()

    def run_for(self, duration_s: float) -> None:
        self.run_until(self.t_us + int(round(duration_s * 1e6)))

    def vehicle_state(self, seq: int = 0) -> VehicleState:
        st = self.vehicle.state
        c = self.commander
        return VehicleState(
            t_us=self.t_us,
            pos_ned_m=st.pos_ned_m,
            vel_ned_m_s=st.vel_ned_m_s,
            q_frd_to_ned=st.q_frd_to_ned,
            rates_frd_rad_s=st.rates_frd_rad_s,
            acc_ned_m_s2=st.acc_ned_m_s2,
            armed=c.armed,
            nav_state=int(c.nav_state),
            landed=c.landed,
            collided=c.collided,
            seq=seq,
        )
