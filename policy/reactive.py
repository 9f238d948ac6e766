"""A hand-written reactive planner that sees what the student sees: one depth frame and its state.

Not in the paper: a non-learned baseline on the student's observation (models/README.md, session
17). It never looks at the scene's obstacles. Each decision:

1. back-projects the camera's depth image (native resolution, every ``stride_px``-th pixel; a
   pixel at the clip distance is free space) into NED points, and keeps those within
   ``band_m`` of the vehicle's altitude (the student flies level at the course altitude);
2. for ``n_headings`` headings within ±``half_angle_rad`` of the course axis (+x), finds the
   free distance: how far a corridor of half-width ``corridor_m`` along the heading runs before
   it meets a point, or the course's side wall less ``wall_margin_m`` (the walls are at
   ±``COURSE_HALF_WIDTH_M``, which the student knows through its course-y feature);
3. keeps the headings free for at least max(``hard_time_s`` · v_set, ``hard_min_m``) (if none
   is, flies the freest one) and among them takes the lowest cost:
   ``w_goal`` (1 − cos ψ) + ``w_continuity`` |ψ − ψ_prev| + ``w_free`` (1 − min(free / need, 1)),
   with need = max(``min_free_m``, v_set · ``lookahead_s``).

The command is v_set along the chosen heading, altitude held, as the student's.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from perception.camera import DEFAULT_CAMERA, CameraConfig, camera_pose
from policy.features import COURSE_HALF_WIDTH_M
from policy.interface import Command, Observation

__all__ = ["ReactiveConfig", "DepthReactive"]


@dataclass(frozen=True)
class ReactiveConfig:
    corridor_m: float = 0.5
    band_m: float = 0.6
    half_angle_rad: float = 0.65
    n_headings: int = 27
    lookahead_s: float = 2.0
    min_free_m: float = 4.0
    hard_time_s: float = 0.6
    hard_min_m: float = 2.0
    wall_margin_m: float = 1.0
    w_goal: float = 1.0
    w_continuity: float = 0.5
    w_free: float = 3.0
    stride_px: int = 2

    def __post_init__(self) -> None:
        if not (self.corridor_m > 0 and self.band_m > 0 and 0 < self.half_angle_rad < math.pi / 2):
            raise ValueError("corridor_m and band_m must be > 0 and half_angle_rad in (0, π/2)")
        if self.n_headings < 2 or self.stride_px < 1:
            raise ValueError("n_headings must be >= 2 and stride_px >= 1")
        if min(self.lookahead_s, self.min_free_m, self.hard_time_s, self.hard_min_m, self.wall_margin_m) < 0:
            raise ValueError("lookahead_s, min_free_m, hard_time_s, hard_min_m and wall_margin_m must be >= 0")


class DepthReactive:
    """The planner of the module docstring; ``camera`` must be the one that rendered the frames."""

    name = "reactive"
    needs_frames = True  # the runner must render perception frames for it (policy.sweep.run_flight)

    def __init__(self, cfg: ReactiveConfig = ReactiveConfig(), camera: CameraConfig = DEFAULT_CAMERA) -> None:
        self.cfg, self.camera = cfg, camera
        s = cfg.stride_px
        rays = camera.rays_cam().reshape(3, camera.height_px, camera.width_px)
        self._rays = np.ascontiguousarray(rays[:, ::s, ::s].reshape(3, -1))
        self._psi = np.linspace(-cfg.half_angle_rad, cfg.half_angle_rad, cfg.n_headings)
        self.prev_psi = 0.0  # the last heading (rad from +x), for the continuity cost

    def reset(self, scene: Any, v_set_m_s: float) -> None:
        """A new flight: forget the last heading. The scene is never read (its obstacles least of all)."""
        self.prev_psi = 0.0

    def free_distance(self, depth_m: np.ndarray, pos_ned_m: np.ndarray, q_frd_to_ned: np.ndarray) -> np.ndarray:
        """Free distance (m) along each heading (n_headings,) from one depth image (H, W)."""
        c, cam = self.cfg, self.camera
        if depth_m.shape != (cam.height_px, cam.width_px):
            raise ValueError(f"depth image must be {cam.height_px}×{cam.width_px} (the camera's), got {depth_m.shape}")
        d = np.asarray(depth_m, dtype=np.float64)[::c.stride_px, ::c.stride_px].reshape(-1)
        hit = d < cam.depth_max_m - 1e-3
        pose = camera_pose(cam, pos_ned_m, q_frd_to_ned)
        p = np.asarray(pos_ned_m, dtype=np.float64)
        rel = pose.r_ned_from_cam @ (self._rays[:, hit] * d[hit]) + (pose.pos_ned_m - p)[:, None]
        q = rel[:2, np.abs(rel[2]) < c.band_m]  # (2, K) horizontal offsets of the points at flight level
        cs, sn = np.cos(self._psi)[:, None], np.sin(self._psi)[:, None]
        free = np.full(len(self._psi), cam.depth_max_m)
        if q.shape[1]:
            along = cs * q[0] + sn * q[1]
            lat = np.abs(-sn * q[0] + cs * q[1])
            inside = (along > 0) & (lat < c.corridor_m)
            gap = along - np.sqrt(np.maximum(c.corridor_m ** 2 - lat ** 2, 0.0))
            free = np.minimum(free, np.where(inside, gap, np.inf).min(axis=1))
        s = np.sin(self._psi)
        y = float(p[1])
        with np.errstate(divide="ignore", invalid="ignore"):
            wall = np.where(s > 1e-6, (COURSE_HALF_WIDTH_M - c.wall_margin_m - y) / s,
                            np.where(s < -1e-6, (y + COURSE_HALF_WIDTH_M - c.wall_margin_m) / -s, np.inf))
        return np.minimum(free, np.maximum(wall, 0.0))

    def act(self, obs: Observation) -> Command:
        """The cheapest free heading of this frame (module docstring), flown at v_set."""
        t0 = time.perf_counter()
        if obs.frame is None:
            raise ValueError("the reactive planner needs perception frames (run the runner with a frame source)")
        c, st = self.cfg, obs.state
        free = self.free_distance(obs.frame.depth_m, np.asarray(st.pos_ned_m), np.asarray(st.q_frd_to_ned))
        v = obs.v_set_m_s
        need = max(c.min_free_m, v * c.lookahead_s)
        cost = (c.w_goal * (1.0 - np.cos(self._psi)) + c.w_continuity * np.abs(self._psi - self.prev_psi)
                + c.w_free * (1.0 - np.minimum(free / need, 1.0)))
        ok = free >= max(c.hard_time_s * v, c.hard_min_m)
        i = int(np.argmin(np.where(ok, cost, np.inf))) if ok.any() else int(np.argmax(free))
        self.prev_psi = float(self._psi[i])
        return Command((v * math.cos(self.prev_psi), v * math.sin(self.prev_psi), math.nan), hold_alt_m=obs.hold_alt_m,
                       plan_time_s=time.perf_counter() - t0)
