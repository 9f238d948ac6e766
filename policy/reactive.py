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

**Memory** (``memory_s`` > 0, session 18; off by default, so ``reactive`` is the one-frame
planner). The flight-level points of every frame of the last ``memory_s`` seconds are kept in
the local NED frame, thinned to one per ``memory_cell_m`` square, and step 2 runs on all of
them from where the vehicle is now. The points are placed with the vehicle's position and
attitude at the frame's instant, as a companion computer would with the autopilot's
LOCAL_POSITION_NED and ATTITUDE_QUATERNION (here the SITL's true state: no odometry drift).
It measures what ego-motion-compensated memory adds to one depth frame; the view-limited
expert with ``view_memory_s`` (policy/experts/visible.py) asks the same with exact obstacles.
A moving sphere leaves a trail of old points behind it for ``memory_s``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from perception.camera import DEFAULT_CAMERA, CameraConfig, depth_points_ned
from perception.cubes import CubeMemory, cube_centres, cube_keys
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
    memory_s: float = 0.0  # keep the points of the last memory_s seconds of frames (module docstring)
    memory_cell_m: float = 0.1  # one remembered point per square of this side

    def __post_init__(self) -> None:
        if not (self.corridor_m > 0 and self.band_m > 0 and 0 < self.half_angle_rad < math.pi / 2):
            raise ValueError("corridor_m and band_m must be > 0 and half_angle_rad in (0, π/2)")
        if self.n_headings < 2 or self.stride_px < 1:
            raise ValueError("n_headings must be >= 2 and stride_px >= 1")
        if min(self.lookahead_s, self.min_free_m, self.hard_time_s, self.hard_min_m, self.wall_margin_m) < 0:
            raise ValueError("lookahead_s, min_free_m, hard_time_s, hard_min_m and wall_margin_m must be >= 0")
        if not (self.memory_s >= 0 and self.memory_cell_m > 0):
            raise ValueError(f"memory_s must be >= 0 and memory_cell_m > 0, got {self.memory_s}, {self.memory_cell_m}")


class DepthReactive:
    """The planner of the module docstring; ``camera`` must be the one that rendered the frames."""

    name = "reactive"
    needs_frames = True  # the runner must render perception frames for it (policy.sweep.run_flight)
    frames_depth_only = True  # ... of which it reads the depth image only (policy.frames)

    def __init__(self, cfg: ReactiveConfig = ReactiveConfig(), camera: CameraConfig = DEFAULT_CAMERA) -> None:
        self.cfg, self.camera = cfg, camera
        self._rays = camera.rays_cam(cfg.stride_px)
        self._psi = np.linspace(-cfg.half_angle_rad, cfg.half_angle_rad, cfg.n_headings)
        self.prev_psi = 0.0  # the last heading (rad from +x), for the continuity cost
        self._memory = CubeMemory(cfg.memory_s)  # the flight-level squares seen in the last memory_s

    def reset(self, scene: Any, v_set_m_s: float) -> None:
        """A new flight: forget the last heading and the remembered points. The scene is never read
        (its obstacles least of all)."""
        self.prev_psi = 0.0
        self._memory.clear()

    def level_points(self, depth_m: np.ndarray, pos_ned_m: np.ndarray, q_frd_to_ned: np.ndarray) -> np.ndarray:
        """NED xy (2, K) of the depth image's points within ``band_m`` of the vehicle's altitude."""
        pts = depth_points_ned(self.camera, depth_m, pos_ned_m, q_frd_to_ned, self.cfg.stride_px, self._rays)
        p = np.asarray(pos_ned_m, dtype=np.float64)
        return pts[:2, np.abs(pts[2] - p[2]) < self.cfg.band_m]

    def free_distance(self, depth_m: np.ndarray, pos_ned_m: np.ndarray, q_frd_to_ned: np.ndarray) -> np.ndarray:
        """Free distance (m) along each heading (n_headings,) from one depth image (H, W)."""
        return self.free_from_points(self.level_points(depth_m, pos_ned_m, q_frd_to_ned), pos_ned_m)

    def remember(self, t_s: float, xy: np.ndarray) -> np.ndarray:
        """Add one frame's level points (thinned to ``memory_cell_m`` squares), forget the squares
        not seen for ``memory_s``, and return the centres of every remembered square (2, K)."""
        cell = self.cfg.memory_cell_m
        return cube_centres(self._memory.add(t_s, cube_keys(xy, cell)), cell, 2)

    def free_from_points(self, xy: np.ndarray, pos_ned_m: np.ndarray) -> np.ndarray:
        """Free distance (m) along each heading from NED xy points (2, K) at flight level."""
        c, cam = self.cfg, self.camera
        p = np.asarray(pos_ned_m, dtype=np.float64)
        q = xy - p[:2, None]  # (2, K) horizontal offsets from the vehicle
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
        pos = np.asarray(st.pos_ned_m)
        xy = self.level_points(obs.frame.depth_m, pos, np.asarray(st.q_frd_to_ned))
        free = self.free_from_points(self.remember(obs.t_s, xy) if c.memory_s > 0 else xy, pos)
        v = obs.v_set_m_s
        need = max(c.min_free_m, v * c.lookahead_s)
        cost = (c.w_goal * (1.0 - np.cos(self._psi)) + c.w_continuity * np.abs(self._psi - self.prev_psi)
                + c.w_free * (1.0 - np.minimum(free / need, 1.0)))
        ok = free >= max(c.hard_time_s * v, c.hard_min_m)
        i = int(np.argmin(np.where(ok, cost, np.inf))) if ok.any() else int(np.argmax(free))
        self.prev_psi = float(self._psi[i])
        return Command((v * math.cos(self.prev_psi), v * math.sin(self.prev_psi), math.nan), hold_alt_m=obs.hold_alt_m,
                       plan_time_s=time.perf_counter() - t0)
