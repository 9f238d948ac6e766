"""A view-limited expert: SPS or the grid knowing only the obstacles the camera sees right now.

``make_policy("sps", preset="student_xy", view="camera")`` (tools/evaluate: ``--policy
sps:student_xy,view=camera``). At every decision the expert's obstacle model is cut down to
the obstacles that are, at that instant, at least partly inside the camera's frustum
(:class:`perception.camera.CameraConfig`: 70° vertical field of view, 86° horizontal at 320 × 240,
depth up to 20 m, the mount offset, the vehicle's attitude), and the decision is made as usual.
It is the expert that a memoryless student, which sees one frame, could at best imitate: the
information gap between the privileged expert and its student, measured
(policy/experts/README.md, "View-limited expert").

Decisions (not in the paper, which has no such expert):
- A sphere counts as seen when its angular disc overlaps the frustum (centre direction within
  the half-angle plus the sphere's angular radius, on both image axes) and its surface is nearer
  than ``depth_max_m``; a camera inside a sphere sees it. A trunk is tested the same way at the
  point of its axis at the camera's height (trunks are taller than the course altitude).
- Moving spheres are tested where they are at the decision time; a seen one is predicted along
  the path as the full expert predicts it (its motion is known once it is seen).
- The course's walls, ground and ceiling stay known: they are the arena's map, and the student
  gets its lateral position across the course as a state feature (policy.features).
- No memory by default: an obstacle that has left the view is forgotten (a student with one
  frame has none). ``view_memory_s`` = T keeps every obstacle seen in the last T seconds of
  simulated time (where it is now, for a moving one): the expert that a student with T seconds
  of memory could at best imitate.

``view="depth"`` (session 18) goes one step further: the expert's obstacles are the points of
the depth frame itself, not the scene's obstacles. Each decision back-projects the frame (every
``stride_px``-th pixel; policy.frames renders it, as for the student), drops the ground (the
arena's floor, altitude < 0.05 m, known like the walls), thins the points to one per
``cell_m`` cube and checks the candidates against spheres of radius cell_m·√3/2 at the cubes'
centres, which cover every point of a cube. ``view_memory_s`` = T keeps the cubes of the last T
seconds of frames where they were seen, placed with the state at each frame (a companion
computer would use its autopilot's local position; here the SITL's true state). So it sees what
the student sees, and with memory what a student with a map of T seconds would. A moving sphere
is a trail of old points; nothing is predicted.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from perception.camera import DEFAULT_CAMERA, CameraConfig, depth_points_ned
from perception.cubes import CubeMemory, cube_centres, cube_keys
from policy.experts.common import CandidateExpert, ObstacleModel
from policy.interface import Command, Observation
from sitl.frames import quat_to_rotmat

__all__ = ["VIEWS", "ViewLimited", "DepthView", "visible_masks"]

VIEWS = ("camera", "depth")
GROUND_ALT_M = 0.05  # depth points below this altitude are the floor


def _in_view(rel_frd: np.ndarray, radius_m: np.ndarray, camera: CameraConfig, horizontal_only: bool = False) -> np.ndarray:
    """(N,) bool: discs of ``radius_m`` about points ``rel_frd`` (N, 3, camera frame FRD) that overlap the frustum."""
    half_v, half_h = math.radians(camera.vfov_deg) / 2.0, math.radians(camera.hfov_deg) / 2.0
    dist = np.linalg.norm(rel_frd[:, :2] if horizontal_only else rel_frd, axis=1)
    ang = np.arcsin(np.clip(radius_m / np.maximum(dist, 1e-9), 0.0, 1.0))  # angular radius
    ok = (np.abs(np.arctan2(rel_frd[:, 1], rel_frd[:, 0])) - ang < half_h) & (dist - radius_m < camera.depth_max_m)
    if not horizontal_only:
        ok &= np.abs(np.arctan2(rel_frd[:, 2], rel_frd[:, 0])) - ang < half_v
    return ok | (dist <= radius_m)


def visible_masks(model: ObstacleModel, pos_ned_m, q_frd_to_ned, t_s: float,
                  camera: CameraConfig = DEFAULT_CAMERA) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Boolean masks (static spheres, trunks, moving spheres), in ``model``'s order, of the
    obstacles the camera sees from this pose at ``t_s`` (module docstring)."""
    rot = quat_to_rotmat(q_frd_to_ned)  # v_ned = rot @ v_frd
    cam = np.asarray(pos_ned_m, dtype=np.float64) + rot @ np.asarray(camera.mount_offset_frd_m, dtype=np.float64)
    static = _in_view((model.sc - cam) @ rot, model.sr, camera)
    axis_pts = np.column_stack([model.cxy, np.full(len(model.cxy), cam[2])])
    trunks = _in_view((axis_pts - cam) @ rot, model.cr, camera, horizontal_only=True)
    moving = np.zeros(0, bool)
    if len(model.dr):
        moving = _in_view((model.dynamic_centers(np.array([t_s]))[0] - cam) @ rot, model.dr, camera)
    return static, trunks, moving


class _View:
    """A candidate expert (SPS, grid) whose obstacle model is rebuilt at every decision
    (:meth:`_model`) from its scene's full model; the subclasses say from what."""

    view = ""
    needs_frames = False

    def __init__(self, inner: CandidateExpert, memory_s: float) -> None:
        if not isinstance(inner, CandidateExpert):
            raise ValueError(f"view={self.view!r} needs a candidate expert (sps, grid), got {type(inner).__name__}")
        if not memory_s >= 0.0:
            raise ValueError(f"view_memory_s must be >= 0, got {memory_s}")
        self.inner, self.memory_s = inner, memory_s
        self._full: ObstacleModel | None = None

    def reset(self, scene: Any, v_set_m_s: float) -> None:
        self.inner.reset(scene, v_set_m_s)
        self._full = self.inner.model

    def _model(self, obs: Observation) -> ObstacleModel:
        raise NotImplementedError

    def act(self, obs: Observation) -> Command:
        if self._full is None:
            raise RuntimeError("reset() the policy with a scene before act()")
        self.inner.model = self._model(obs)
        return self.inner.act(obs)

    @property
    def last(self):
        return self.inner.last


class ViewLimited(_View):
    """Wraps a candidate expert (SPS, grid) so that each decision knows only what the camera sees."""

    view = "camera"

    def __init__(self, inner: CandidateExpert, camera: CameraConfig = DEFAULT_CAMERA, memory_s: float = 0.0) -> None:
        super().__init__(inner, memory_s)
        self.camera = camera
        self.name = f"{inner.name}_view"
        self._seen_s: tuple[np.ndarray, ...] = ()  # per obstacle group: the last time seen (-inf: never)

    def reset(self, scene: Any, v_set_m_s: float) -> None:
        super().reset(scene, v_set_m_s)
        m = self._full
        self._seen_s = tuple(np.full(n, -np.inf) for n in (len(m.sr), len(m.cr), len(m.dr)))

    def _model(self, obs: Observation) -> ObstacleModel:
        st = obs.state
        masks = visible_masks(self._full, st.pos_ned_m, st.q_frd_to_ned, obs.t_s, self.camera)
        if self.memory_s > 0.0:
            for seen, now in zip(self._seen_s, masks):
                seen[now] = obs.t_s
            masks = tuple(seen >= obs.t_s - self.memory_s for seen in self._seen_s)
        return self._full.subset(*masks)


class DepthView(_View):
    """Wraps a candidate expert (SPS, grid) so that its obstacles are the points of the depth
    frame, with ``memory_s`` of memory (module docstring, ``view="depth"``)."""

    view = "depth"
    needs_frames = True  # policy.sweep.run_flight renders perception frames for it
    frames_depth_only = True  # ... of which it reads the depth image only (policy.frames)

    def __init__(self, inner: CandidateExpert, camera: CameraConfig = DEFAULT_CAMERA, memory_s: float = 0.0,
                 cell_m: float = 0.1, stride_px: int = 2) -> None:
        super().__init__(inner, memory_s)
        if not (cell_m > 0.0 and stride_px >= 1):
            raise ValueError(f"cell_m must be > 0 and stride_px >= 1, got {cell_m}, {stride_px}")
        self.camera, self.cell_m, self.stride_px = camera, cell_m, stride_px
        self.name = f"{inner.name}_depth"
        self._rays = camera.rays_cam(stride_px)
        self._memory = CubeMemory(memory_s)

    def reset(self, scene: Any, v_set_m_s: float) -> None:
        super().reset(scene, v_set_m_s)
        self._memory.clear()

    def cubes(self, t_s: float, depth_m: np.ndarray, pos_ned_m, q_frd_to_ned) -> np.ndarray:
        """Centres (K, 3) of the occupied cubes of this frame and of those remembered (module docstring)."""
        pts = depth_points_ned(self.camera, depth_m, pos_ned_m, q_frd_to_ned, self.stride_px, self._rays)
        keys = self._memory.add(t_s, cube_keys(pts[:, -pts[2] >= GROUND_ALT_M], self.cell_m))
        return cube_centres(keys, self.cell_m, 3).T

    def _model(self, obs: Observation) -> ObstacleModel:
        if obs.frame is None:
            raise ValueError("view='depth' needs perception frames (run the runner with a frame source)")
        st = obs.state
        centres = self.cubes(obs.t_s, obs.frame.depth_m, st.pos_ned_m, st.q_frd_to_ned)
        return self._full.with_points(centres, self.cell_m * math.sqrt(3.0) / 2.0)
