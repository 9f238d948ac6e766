"""PX4-like multicopter cascade: position -> velocity -> acceleration/tilt -> attitude -> rates -> mixer.

Structure after PX4's ``mc_pos_control`` (PositionControl: P on position, PID on velocity with
anti-reset-windup, acceleration to a thrust vector with tilt and thrust limits), ``mc_att_control``
(quaternion attitude error to body-rate setpoint) and ``mc_rate_control`` followed by control
allocation. Everything runs at the physics rate with plain floats: a numpy call costs about a
microsecond, which would dominate a 3-vector loop at 300 Hz.

Decision (not PX4): the rate loop outputs angular acceleration, multiplied by the inertia into
torque in N m, and the mixer allocates thrusts in newtons through the exact inverse of the
quad-X effectiveness matrix; PX4 normalises torques per airframe instead. Saturation: roll/pitch
first, then collective (shifted to fit, like PX4's airmode), then yaw with what headroom is left.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.params import Params
from sitl.vehicle import (
    ARM_X_M,
    ARM_Y_M,
    INERTIA_KG_M2,
    MOTOR_THRUST_MAX_N,
    YAW_TORQUE_PER_N_M,
    RigidBodyState,
)

__all__ = ["TrajectorySetpoint", "MulticopterController", "GRAVITY_M_S2"]

GRAVITY_M_S2 = 9.80665
NAN = math.nan
_THRUST_TOTAL_MAX_N = 4.0 * MOTOR_THRUST_MAX_N
_IDLE = 0.05  # normalised motor command when armed on the ground


@dataclass
class TrajectorySetpoint:
    """Like PX4's ``trajectory_setpoint``: NaN = that component is not controlled.

    For each axis a finite position is tracked (with the velocity as feed-forward when finite);
    otherwise a finite velocity is tracked; an axis with neither holds zero velocity.
    ``idle`` spins the motors at idle with no control (armed, on the ground)."""

    pos_ned_m: tuple[float, float, float] = (NAN, NAN, NAN)
    vel_ned_m_s: tuple[float, float, float] = (NAN, NAN, NAN)
    yaw_rad: float = NAN
    yaw_rate_rad_s: float = NAN
    idle: bool = False


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class MulticopterController:
    def __init__(self, params: Params, dt_s: float) -> None:
        self.p = params
        self.dt_s = dt_s
        self.reset()

    def reset(self) -> None:
        self._vel_int = [0.0, 0.0, 0.0]
        self._rate_int = [0.0, 0.0, 0.0]
        self._last_rates = (0.0, 0.0, 0.0)
        self._yaw_hold = NAN
        self.collective_thrust_norm = 0.0  # last commanded |thrust| / max thrust
        self.vel_sp_ned_m_s = (0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ outer loops
    def _velocity_setpoint(self, st: RigidBodyState, sp: TrajectorySetpoint) -> list[float]:
        p = self.p
        vel_sp = [0.0, 0.0, 0.0]
        gains = (p.MPC_XY_P, p.MPC_XY_P, p.MPC_Z_P)
        for i in range(3):
            pos_i = sp.pos_ned_m[i]
            ff = sp.vel_ned_m_s[i]
            ff = ff if ff == ff else 0.0
            if pos_i == pos_i:
                vel_sp[i] = gains[i] * (pos_i - st.pos_ned_m[i]) + ff
            else:
                vel_sp[i] = ff
        vxy = math.hypot(vel_sp[0], vel_sp[1])
        if vxy > p.MPC_XY_VEL_MAX:
            k = p.MPC_XY_VEL_MAX / vxy
            vel_sp[0] *= k
            vel_sp[1] *= k
        vel_sp[2] = _clamp(vel_sp[2], -p.MPC_Z_VEL_MAX_UP, p.MPC_Z_VEL_MAX_DN)
        return vel_sp

    def _thrust_vector(self, st: RigidBodyState, vel_sp: list[float]) -> tuple[float, float, float]:
        """Velocity PID -> acceleration -> desired body z (NED) and collective (PX4 PositionControl)."""
        p = self.p
        g = GRAVITY_M_S2
        v = st.vel_ned_m_s
        a = st.acc_ned_m_s2
        kp = (p.MPC_XY_VEL_P_ACC, p.MPC_XY_VEL_P_ACC, p.MPC_Z_VEL_P_ACC)
        ki = (p.MPC_XY_VEL_I_ACC, p.MPC_XY_VEL_I_ACC, p.MPC_Z_VEL_I_ACC)
        kd = (p.MPC_XY_VEL_D_ACC, p.MPC_XY_VEL_D_ACC, p.MPC_Z_VEL_D_ACC)
        err = [vel_sp[i] - v[i] for i in range(3)]
        err_z = err[2]
        acc = [kp[i] * err[i] + self._vel_int[i] - kd[i] * a[i] for i in range(3)]

        # Thrust direction, tilt-limited (PX4 ControlMath::limitTilt).
        hover = p.MPC_THR_HOVER
        bx, by, bz = -acc[0], -acc[1], g
        n = math.sqrt(bx * bx + by * by + bz * bz)
        bx, by, bz = bx / n, by / n, bz / n
        tilt_max = math.radians(p.MPC_TILTMAX_AIR)
        tilt = math.acos(_clamp(bz, -1.0, 1.0))
        if tilt > tilt_max:
            sxy = math.hypot(bx, by)
            bx, by, bz = bx / sxy * math.sin(tilt_max), by / sxy * math.sin(tilt_max), math.cos(tilt_max)
        # Collective from the vertical demand, projected on the tilted body z.
        # Decision (not PX4, which divides by the *desired* tilt): project on the larger of the
        # desired and the actual tilt's vertical component, so the collective keeps the vehicle
        # level in height while the attitude loop is still rotating into a steep tilt.
        w, x, y, z = st.q_frd_to_ned
        bz_actual = 1.0 - 2.0 * (x * x + y * y)
        thrust = (acc[2] * (hover / g) - hover) / max(min(bz, bz_actual), math.cos(tilt_max))  # < 0 = up
        thrust = _clamp(thrust, -p.MPC_THR_MAX, -p.MPC_THR_MIN)
        self._body_z = (bx, by, bz)  # desired body z axis (down) in NED
        self.collective_thrust_norm = -thrust

        # Tracking anti-reset-windup (PX4 PositionControl): only while the produced horizontal
        # acceleration is smaller than the demand, bleed the excess out of the error.
        prod_x, prod_y = bx * thrust * g / hover, by * thrust * g / hover
        if acc[0] * acc[0] + acc[1] * acc[1] > prod_x * prod_x + prod_y * prod_y:
            arw = 2.0 / kp[0]
            err[0] -= arw * (acc[0] - prod_x)
            err[1] -= arw * (acc[1] - prod_y)
        dt = self.dt_s
        for i in range(2):
            self._vel_int[i] += ki[i] * err[i] * dt
        # Vertical: stop integrating while the collective saturates in the error's direction.
        sat_up = thrust <= -p.MPC_THR_MAX + 1e-6 and err_z < 0
        sat_dn = thrust >= -p.MPC_THR_MIN - 1e-6 and err_z > 0
        if not (sat_up or sat_dn):
            self._vel_int[2] += ki[2] * err_z * dt
        lim = g  # integrators never need more than 1 g
        for i in range(3):
            self._vel_int[i] = _clamp(self._vel_int[i], -lim, lim)
        return self._body_z

    # ------------------------------------------------------------------ inner loops
    def _rate_setpoint(self, st: RigidBodyState, yaw_sp: float, yaw_rate_ff: float) -> tuple[float, float, float]:
        """Attitude setpoint from body-z and yaw, quaternion error -> rates (PX4 AttitudeControl)."""
        p = self.p
        zx, zy, zz = self._body_z
        # body_x = y_C x body_z with y_C = (-sin yaw, cos yaw, 0)
        cy, sy = math.cos(yaw_sp), math.sin(yaw_sp)
        yx, yy = -sy, cy
        xx, xy_, xz = yy * zz, -yx * zz, yx * zy - yy * zx
        n = math.sqrt(xx * xx + xy_ * xy_ + xz * xz)
        xx, xy_, xz = xx / n, xy_ / n, xz / n
        # body_y = body_z x body_x
        yx2, yy2, yz2 = zy * xz - zz * xy_, zz * xx - zx * xz, zx * xy_ - zy * xx
        qd = _rot_to_quat(xx, yx2, zx, xy_, yy2, zy, xz, yz2, zz)
        w, x, y, z = st.q_frd_to_ned
        # qe = conj(q) * qd
        dw, dx, dy, dz = qd
        ew = w * dw + x * dx + y * dy + z * dz
        ex = w * dx - x * dw - y * dz + z * dy
        ey = w * dy + x * dz - y * dw - z * dx
        ez = w * dz - x * dy + y * dx - z * dw
        s = 2.0 if ew >= 0 else -2.0
        rates = [s * ex * p.MC_ROLL_P, s * ey * p.MC_PITCH_P, s * ez * p.MC_YAW_P]
        if yaw_rate_ff == yaw_rate_ff:
            rates[2] += yaw_rate_ff
        lims = (math.radians(p.MC_ROLLRATE_MAX), math.radians(p.MC_PITCHRATE_MAX), math.radians(p.MC_YAWRATE_MAX))
        return tuple(_clamp(rates[i], -lims[i], lims[i]) for i in range(3))

    def _torques(self, st: RigidBodyState, rate_sp: tuple[float, float, float]) -> tuple[float, float, float]:
        p = self.p
        kp = (p.MC_ROLLRATE_P, p.MC_PITCHRATE_P, p.MC_YAWRATE_P)
        ki = (p.MC_ROLLRATE_I, p.MC_PITCHRATE_I, p.MC_YAWRATE_I)
        kd = (p.MC_ROLLRATE_D, p.MC_PITCHRATE_D, 0.0)
        w = st.rates_frd_rad_s
        dt = self.dt_s
        out = []
        for i in range(3):
            e = rate_sp[i] - w[i]
            wdot = (w[i] - self._last_rates[i]) / dt
            alpha = kp[i] * e + self._rate_int[i] - kd[i] * wdot
            self._rate_int[i] = _clamp(self._rate_int[i] + ki[i] * e * dt, -50.0, 50.0)
            out.append(alpha * INERTIA_KG_M2[i])
        self._last_rates = w
        return out[0], out[1], out[2]

    # ------------------------------------------------------------------ public
    def update(self, st: RigidBodyState, sp: TrajectorySetpoint) -> tuple[float, float, float, float]:
        """One control step; returns normalised motor commands in PX4 quad-X order."""
        if sp.idle:
            self.reset()
            return (_IDLE, _IDLE, _IDLE, _IDLE)
        vel_sp = self._velocity_setpoint(st, sp)
        self.vel_sp_ned_m_s = tuple(vel_sp)
        self._thrust_vector(st, vel_sp)
        yaw_sp = sp.yaw_rad
        if yaw_sp != yaw_sp:
            if sp.yaw_rate_rad_s == sp.yaw_rate_rad_s:
                yaw_sp = st.euler_rad[2]  # rate control only: no yaw attitude error
            else:
                if self._yaw_hold != self._yaw_hold:
                    self._yaw_hold = st.euler_rad[2]
                yaw_sp = self._yaw_hold
        else:
            self._yaw_hold = NAN
        rate_sp = self._rate_setpoint(st, yaw_sp, sp.yaw_rate_rad_s)
        torque = self._torques(st, rate_sp)
        return mix(self.collective_thrust_norm * _THRUST_TOTAL_MAX_N, torque)


def mix(thrust_n: float, torque_nm: tuple[float, float, float]) -> tuple[float, float, float, float]:
    """Quad-X allocation (PX4 order FR, RL, FL, RR) with roll/pitch > collective > yaw priority."""
    a, b, k = ARM_X_M, ARM_Y_M, YAW_TORQUE_PER_N_M
    tmax = MOTOR_THRUST_MAX_N
    L, M, N = torque_nm
    # per-motor contributions: T_i = T/4 - y_i L/(4 b^2) + x_i M/(4 a^2) + s_i N/(4 k)
    rl, pm, yw = L / (4 * b), M / (4 * a), N / (4 * k)
    rp = (-rl + pm, rl - pm, rl + pm, -rl - pm)
    spread = max(rp) - min(rp)
    if spread > tmax:  # even with perfect collective shift roll/pitch cannot fit: scale them
        s = tmax / spread
        rp = tuple(v * s for v in rp)
    base = thrust_n / 4.0
    hi, lo = base + max(rp), base + min(rp)
    if hi > tmax:
        base -= hi - tmax
    elif lo < 0.0:
        base -= lo
    t = [base + v for v in rp]
    ys = (yw, yw, -yw, -yw)
    # yaw headroom: scale yaw so no motor leaves [0, tmax]
    scale = 1.0
    for ti, yi in zip(t, ys):
        if yi > 0 and ti + yi > tmax:
            scale = min(scale, max(0.0, (tmax - ti) / yi))
        elif yi < 0 and ti + yi < 0.0:
            scale = min(scale, max(0.0, ti / -yi))
    return tuple(_clamp((ti + yi * scale) / tmax, 0.0, 1.0) for ti, yi in zip(t, ys))


def _rot_to_quat(r00, r01, r02, r10, r11, r12, r20, r21, r22) -> tuple[float, float, float, float]:
    tr = r00 + r11 + r22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    if r00 > r11 and r00 > r22:
        s = math.sqrt(1.0 + r00 - r11 - r22) * 2
        return ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    if r11 > r22:
        s = math.sqrt(1.0 + r11 - r00 - r22) * 2
        return ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    s = math.sqrt(1.0 + r22 - r00 - r11) * 2
    return ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
