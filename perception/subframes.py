"""How many frames to render between two control instants, and the poses in between.

Adaptive rule (ESIM's optic-flow sampling, vid2e's "≤ 1 px between frames"): bound the image
motion of every pixel during the window and render enough sub-frames that no pixel moves more
than ``max_px_per_subframe`` between consecutive rendered frames.

Flow bound, pinhole model with normalised image coordinates (x, y), depth Z, camera-frame
velocity v and angular rate ω (optical frame):
``u̇ = f·[(−v_x + x v_z)/Z + x y ω_x − (1 + x²) ω_y + y ω_z]``,
``v̇ = f·[(−v_y + y v_z)/Z + (1 + y²) ω_x − x y ω_y − x ω_z]``.
With a depth image the translational part is evaluated per pixel (exact for a static scene);
otherwise ``min_depth_m`` and the image corner give a bound. The rotational part is bounded by
``f·((1 + ρ²)·|ω_xy| + ρ·|ω_z|)``, ρ the corner radius. ``extra_speed_m_s`` adds the fastest
obstacle's speed to the translational part (dynamic scenes).

Poses in between: position by cubic Hermite (positions and velocities at both ends), attitude
by slerp; both exact for constant-velocity, constant-rate motion.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numba import njit

from perception.camera import CameraConfig

__all__ = ["SubframeConfig", "flow_bound_px_s", "subframe_count", "interpolate_pose", "slerp"]


@dataclass(frozen=True)
class SubframeConfig:
    mode: str = "adaptive"  # "adaptive" or "fixed"
    max_px_per_subframe: float = 3.0  # BEM IoU vs 1-px spacing: see perception.sensor_head
    fixed_count: int = 8
    min_count: int = 1
    max_count: int = 48  # per cap_window_s of simulated time: a span of dt gets ceil(max_count·dt/cap_window_s)
    cap_window_s: float = 1.0 / 30.0  # the control window (a span shorter than it gets a proportional cap)

    def __post_init__(self) -> None:
        if self.mode not in ("adaptive", "fixed"):
            raise ValueError(f"subframe mode must be 'adaptive' or 'fixed', got {self.mode!r}")
        if not self.max_px_per_subframe > 0:
            raise ValueError("max_px_per_subframe must be > 0")
        if not self.cap_window_s > 0:
            raise ValueError(f"cap_window_s must be > 0, got {self.cap_window_s}")
        if not 1 <= self.min_count <= self.max_count or self.fixed_count < 1:
            raise ValueError("need 1 <= min_count <= max_count and fixed_count >= 1")


def flow_bound_px_s(camera: CameraConfig, vel_cam_m_s: Sequence[float], rates_cam_rad_s: Sequence[float],
                    depth_m: np.ndarray | None = None, min_depth_m: float | None = None,
                    extra_speed_m_s: float = 0.0, rays_cam: np.ndarray | None = None) -> float:
    """Upper bound of the image speed (px/s) of any pixel. ``rays_cam``: the camera's
    :meth:`~perception.camera.CameraConfig.rays_cam`, when the caller has it cached."""
    f = camera.fx_px
    rho2 = (camera.cx_px ** 2 + camera.cy_px ** 2) / f ** 2
    vx, vy, vz = (float(v) for v in vel_cam_m_s)
    wx, wy, wz = (float(w) for w in rates_cam_rad_s)
    rot = f * ((1 + rho2) * math.hypot(wx, wy) + math.sqrt(rho2) * abs(wz))
    if depth_m is not None:
        rays = camera.rays_cam() if rays_cam is None else rays_cam
        z = np.ascontiguousarray(depth_m, dtype=np.float32).reshape(-1)
        trans = f * _max_translational_flow(np.ascontiguousarray(rays[0]), np.ascontiguousarray(rays[1]), z,
                                            camera.depth_min_m, vx, vy, vz, extra_speed_m_s * (1 + math.sqrt(rho2)))
    else:
        if min_depth_m is None or not min_depth_m > 0:
            raise ValueError("flow_bound_px_s needs a depth image or min_depth_m > 0")
        trans = f * (math.hypot(vx, vy) + math.sqrt(rho2) * abs(vz) + extra_speed_m_s * (1 + math.sqrt(rho2))) / min_depth_m
    return trans + rot


@njit(cache=True, nogil=True, error_model="numpy")
def _max_translational_flow(xs, ys, z, z_min, vx, vy, vz, extra):
    """max over pixels of (|(−v_x + x v_z, −v_y + y v_z)| + extra) / max(Z, z_min), one pass."""
    best = 0.0
    for i in range(len(z)):
        tu = -vx + xs[i] * vz
        tv = -vy + ys[i] * vz
        val = (math.sqrt(tu * tu + tv * tv) + extra) / max(float(z[i]), z_min)
        if val > best:
            best = val
    return best


def subframe_count(cfg: SubframeConfig, flow_px_s: float, window_s: float) -> int:
    """Frames to render in a span of ``window_s`` (the last one at its end): enough that no
    pixel moves more than ``max_px_per_subframe``, at least ``min_count``, at most ``max_count``
    per ``cap_window_s`` (so a process that renders every state's span does no more work per
    simulated second than one that renders whole control windows)."""
    if cfg.mode == "fixed":
        return cfg.fixed_count
    n = math.ceil(flow_px_s * window_s / cfg.max_px_per_subframe)
    cap = max(math.ceil(cfg.max_count * window_s / cfg.cap_window_s - 1e-9), cfg.min_count)
    return int(min(max(n, cfg.min_count), cap))


def slerp(q0: Sequence[float], q1: Sequence[float], tau: float) -> tuple[float, float, float, float]:
    """Unit-quaternion spherical interpolation (shortest arc), plain floats (called per sub-frame)."""
    a = [float(v) for v in q0]
    b = [float(v) for v in q1]
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    if dot < 0:
        b, dot = [-v for v in b], -dot
    if dot > 0.9995:
        q = [x + tau * (y - x) for x, y in zip(a, b)]
    else:
        th = math.acos(dot)
        sa, sb, st = math.sin((1 - tau) * th), math.sin(tau * th), math.sin(th)
        q = [(sa * x + sb * y) / st for x, y in zip(a, b)]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def interpolate_pose(p0, v0, q0, p1, v1, q1, dt_s: float, tau: float) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """Position (Hermite) and attitude (slerp) at fraction ``tau`` of a ``dt_s`` interval."""
    t2, t3 = tau * tau, tau * tau * tau
    h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + tau, -2 * t3 + 3 * t2, t3 - t2
    p = np.array([h00 * float(p0[i]) + h10 * dt_s * float(v0[i]) + h01 * float(p1[i]) + h11 * dt_s * float(v1[i])
                  for i in range(3)])
    return p, slerp(q0, q1, tau)
