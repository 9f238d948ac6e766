"""The fusionquad rigid body: JSBSim at a fixed physics rate, read and written in SI at one boundary.

JSBSim owns the 6-DoF dynamics, the four first-order motor lags (tau = 33 ms), rotor forces at
their arm positions, yaw reaction torques, quadratic drag and the ground contacts; the airframe
is ``sitl/models/aircraft/fusionquad/fusionquad.xml``. This module converts JSBSim's imperial
properties into the stack's SI, local-NED state once per step and batches the property I/O the
controller needs (each property access from Python costs about a microsecond).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import jsbsim

from sitl.frames import euler_to_quat

__all__ = ["VehicleConfig", "RigidBodyState", "JsbsimQuad", "MODEL_ROOT", "MOTOR_THRUST_MAX_N"]

MODEL_ROOT = Path(__file__).resolve().parent / "models"
FT_M = 0.3048
MOTOR_THRUST_MAX_N = 8.5  # per rotor, must match fusionquad.xml
ARM_X_M = 0.0775
ARM_Y_M = 0.10
YAW_TORQUE_PER_N_M = 0.022
MASS_KG = 0.75
INERTIA_KG_M2 = (0.0025, 0.0021, 0.0043)
# CG height above the ground when resting on the contacts (spring compressed), measured, m.
REST_HEIGHT_M = 0.0463


@dataclass(frozen=True)
class VehicleConfig:
    physics_rate_hz: float = 300.0
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0  # AMSL; JSBSim's own terrain stays at sea level, see JsbsimQuad
    initial_yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if not (250.0 <= self.physics_rate_hz <= 2000.0):
            raise ValueError(f"physics_rate_hz must be in [250, 2000], got {self.physics_rate_hz}")
        if not (-90.0 <= self.home_lat_deg <= 90.0):
            raise ValueError(f"home latitude {self.home_lat_deg} outside [-90, 90] deg")
        if not (-180.0 <= self.home_lon_deg <= 180.0):
            raise ValueError(f"home longitude {self.home_lon_deg} outside [-180, 180] deg")
        if not math.isfinite(self.home_alt_m) or abs(self.home_alt_m) > 9000.0:
            raise ValueError(f"home altitude {self.home_alt_m} m is not a plausible AMSL altitude")


@dataclass
class RigidBodyState:
    """Ground truth of the CG. NED origin = ground point under the vehicle at boot."""

    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    q_frd_to_ned: tuple[float, float, float, float]
    euler_rad: tuple[float, float, float]  # roll, pitch, yaw
    rates_frd_rad_s: tuple[float, float, float]
    acc_ned_m_s2: tuple[float, float, float]


class JsbsimQuad:
    """One JSBSim instance. ``step(motor_cmd)`` advances exactly one physics period."""

    _READ = (
        "position/from-start-neu-n-ft",
        "position/from-start-neu-e-ft",
        "position/h-agl-ft",
        "velocities/v-north-fps",
        "velocities/v-east-fps",
        "velocities/v-down-fps",
        "attitude/phi-rad",
        "attitude/theta-rad",
        "attitude/psi-rad",
        "velocities/p-rad_sec",
        "velocities/q-rad_sec",
        "velocities/r-rad_sec",
    )

    def __init__(self, cfg: VehicleConfig) -> None:
        self.cfg = cfg
        self.dt_s = 1.0 / cfg.physics_rate_hz
        # JSBSim prints its banner and a version warning on stdout; silence it at the fd level.
        self._fdm = _quiet(lambda: self._load())
        self._cmd_props = [f"fcs/motor-cmd-norm[{i}]" for i in range(4)]
        self._last_vel = (0.0, 0.0, 0.0)
        self.state = self._read(acc=(0.0, 0.0, 0.0))

    def _load(self) -> "jsbsim.FGFDMExec":
        fdm = jsbsim.FGFDMExec(str(MODEL_ROOT), None)
        fdm.set_debug_level(0)
        # dt before the model: JSBSim's filters (the motor lags) take their coefficients at load.
        fdm.set_dt(self.dt_s)
        if not fdm.load_model("fusionquad"):
            raise RuntimeError(f"JSBSim could not load fusionquad from {MODEL_ROOT}")
        # JSBSim flies over its own sea-level terrain at home lat/lon; the AMSL home altitude is
        # added only when reporting (GLOBAL_POSITION_INT), which keeps the air density at sea level.
        fdm["ic/lat-geod-deg"] = self.cfg.home_lat_deg
        fdm["ic/long-gc-deg"] = self.cfg.home_lon_deg
        fdm["ic/h-agl-ft"] = REST_HEIGHT_M / FT_M
        fdm["ic/psi-true-rad"] = self.cfg.initial_yaw_rad % (2 * math.pi)
        if not fdm.run_ic():
            raise RuntimeError("JSBSim run_ic failed")
        return fdm

    def _read(self, acc: tuple[float, float, float]) -> RigidBodyState:
        get = self._fdm.get_property_value
        n, e, h, vn, ve, vd, phi, theta, psi, p, q, r = [get(k) for k in self._READ]
        return RigidBodyState(
            pos_ned_m=(n * FT_M, e * FT_M, -h * FT_M),
            vel_ned_m_s=(vn * FT_M, ve * FT_M, vd * FT_M),
            q_frd_to_ned=euler_to_quat(phi, theta, psi),
            euler_rad=(phi, theta, psi),
            rates_frd_rad_s=(p, q, r),
            acc_ned_m_s2=acc,
        )

    def step(self, motor_cmd: tuple[float, float, float, float]) -> RigidBodyState:
        """Apply normalised motor commands in [0, 1] (PX4 order) and advance one period."""
        setp = self._fdm.set_property_value
        for prop, u in zip(self._cmd_props, motor_cmd):
            setp(prop, u)
        self._fdm.run()
        v0 = self.state.vel_ned_m_s
        st = self._read(acc=(0.0, 0.0, 0.0))
        inv = 1.0 / self.dt_s
        st.acc_ned_m_s2 = (
            (st.vel_ned_m_s[0] - v0[0]) * inv,
            (st.vel_ned_m_s[1] - v0[1]) * inv,
            (st.vel_ned_m_s[2] - v0[2]) * inv,
        )
        self.state = st
        return st

    @property
    def motor_out_norm(self) -> tuple[float, ...]:
        get = self._fdm.get_property_value
        return tuple(get(f"fcs/motor-out-norm[{i}]") for i in range(4))


def _quiet(fn):
    """Run fn with stdout/stderr file descriptors pointed at /dev/null (JSBSim's C++ banner)."""
    import sys

    import ctypes

    libc = ctypes.CDLL(None)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        return fn()
    finally:
        libc.fflush(None)  # C++ iostreams are synced with stdio: push JSBSim's text to /dev/null
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)
