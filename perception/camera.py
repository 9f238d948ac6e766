"""Pinhole camera on the nose: configuration, intrinsics, rays and pose.

Conventions
- Default: DodgeDrone's 320×240 with a 70° *vertical* field of view (Unity ``fov``), square
  pixels, principal point at the image centre. Horizontal FOV follows: 2·atan(W/H·tan(35°))
  ≈ 86.1°.
- Pixel ``(u, v)`` (column, row) covers ``[u, u+1) × [v, v+1)`` in continuous image coordinates;
  its ray passes through the pixel *centre* ``(u + ½, v + ½)``. The principal point is
  ``(W/2, H/2)``, so with an even size no pixel centre lies exactly on the optical axis.
- Depth is **z-depth** (distance along the optical axis, what Unity/Flightmare and stereo depth
  cameras report), not range along the ray. Rays are returned with camera-z = 1, so a ray
  parameter *is* the z-depth.
- Clip range 0.1–20 m: a pixel with no hit, or a hit beyond ``depth_max_m``, reads
  ``depth_max_m`` ("free as far as the sensor sees"); a hit nearer than ``depth_min_m`` reads
  ``depth_min_m`` (kept as "very close" rather than invalid, so a policy never mistakes an
  obstacle at the lens for free space).
- Mount: the optical centre sits ``mount_offset_frd_m`` from the vehicle CG in the body frame
  (default 0.1 m forward, on the nose), looking along body x with
  :data:`sitl.frames.R_CAM_FROM_BODY` (cam x = body y, cam y = body z, cam z = body x).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from sitl.frames import R_CAM_FROM_BODY, quat_to_rotmat

__all__ = ["CameraConfig", "CameraPose", "camera_pose", "depth_points_ned", "DEFAULT_CAMERA"]


@dataclass(frozen=True)
class CameraConfig:
    width_px: int = 320
    height_px: int = 240
    vfov_deg: float = 70.0
    mount_offset_frd_m: tuple[float, float, float] = (0.1, 0.0, 0.0)
    depth_min_m: float = 0.1
    depth_max_m: float = 20.0

    def __post_init__(self) -> None:
        if not (isinstance(self.width_px, int) and isinstance(self.height_px, int)
                and self.width_px > 0 and self.height_px > 0):
            raise ValueError(f"camera size must be positive integers, got {self.width_px}x{self.height_px}")
        if not 0.0 < self.vfov_deg < 179.0:
            raise ValueError(f"camera vfov_deg must be in (0, 179), got {self.vfov_deg}")
        if not 0.0 < self.depth_min_m < self.depth_max_m:
            raise ValueError(f"camera depth range must satisfy 0 < depth_min_m < depth_max_m, "
                             f"got {self.depth_min_m}..{self.depth_max_m}")
        if len(self.mount_offset_frd_m) != 3:
            raise ValueError("camera mount_offset_frd_m must be 3 numbers (FRD, metres)")

    @property
    def fy_px(self) -> float:
        return (self.height_px / 2.0) / math.tan(math.radians(self.vfov_deg) / 2.0)

    @property
    def fx_px(self) -> float:
        return self.fy_px  # square pixels

    @property
    def cx_px(self) -> float:
        return self.width_px / 2.0

    @property
    def cy_px(self) -> float:
        return self.height_px / 2.0

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.cx_px / self.fx_px))

    @property
    def intrinsics(self) -> np.ndarray:
        """K (3, 3): ``[u, v, 1]ᵀ ∝ K [x, y, z]ᵀ`` in continuous pixel coordinates."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    def with_size(self, width_px: int, height_px: int) -> "CameraConfig":
        """Same vertical FOV, mount and clip range at another resolution."""
        return CameraConfig(width_px, height_px, self.vfov_deg, self.mount_offset_frd_m,
                            self.depth_min_m, self.depth_max_m)

    def rays_cam(self, stride_px: int = 1) -> np.ndarray:
        """Pixel-centre rays in the optical frame, (3, H·W) row-major, camera-z component 1; with
        ``stride_px`` those of every stride_px-th pixel on both axes (as ``image[::s, ::s]``)."""
        u = (np.arange(0, self.width_px, stride_px) + 0.5 - self.cx_px) / self.fx_px
        v = (np.arange(0, self.height_px, stride_px) + 0.5 - self.cy_px) / self.fy_px
        x, y = np.meshgrid(u, v)
        return np.stack([x.ravel(), y.ravel(), np.ones(x.size)])

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Continuous pixel coordinates (N, 2) of optical-frame points (N, 3) with z > 0."""
        p = np.asarray(p_cam, dtype=np.float64).reshape(-1, 3)
        return np.column_stack([self.fx_px * p[:, 0] / p[:, 2] + self.cx_px,
                                self.fy_px * p[:, 1] / p[:, 2] + self.cy_px])


DEFAULT_CAMERA = CameraConfig()


@dataclass(frozen=True)
class CameraPose:
    """Optical centre in NED and the rotation taking optical-frame vectors into NED."""

    pos_ned_m: np.ndarray  # (3,)
    r_ned_from_cam: np.ndarray  # (3, 3)


def camera_pose(camera: CameraConfig, pos_ned_m: Sequence[float], q_frd_to_ned: Sequence[float]) -> CameraPose:
    """Camera pose from the vehicle CG position (NED) and attitude quaternion (w, x, y, z)."""
    r_ned_frd = quat_to_rotmat(q_frd_to_ned)
    pos = np.asarray(pos_ned_m, dtype=np.float64).reshape(3) + r_ned_frd @ np.asarray(camera.mount_offset_frd_m)
    return CameraPose(pos, r_ned_frd @ R_CAM_FROM_BODY.T)


def depth_points_ned(camera: CameraConfig, depth_m: np.ndarray, pos_ned_m: Sequence[float],
                     q_frd_to_ned: Sequence[float], stride_px: int = 1, rays: np.ndarray | None = None) -> np.ndarray:
    """NED points (3, K) of a z-depth image (H, W) rendered from this pose: every ``stride_px``-th
    pixel on both axes, those at the clip distance (free space) left out. ``rays``: this
    camera's ``rays_cam(stride_px)``, to save recomputing them at every frame."""
    if depth_m.shape != (camera.height_px, camera.width_px):
        raise ValueError(f"depth image must be {camera.height_px}×{camera.width_px} (the camera's), got {depth_m.shape}")
    if rays is None:
        rays = camera.rays_cam(stride_px)
    d = np.asarray(depth_m, dtype=np.float64)[::stride_px, ::stride_px].reshape(-1)
    hit = d < camera.depth_max_m - 1e-3
    pose = camera_pose(camera, pos_ned_m, q_frd_to_ned)
    return pose.r_ned_from_cam @ (rays[:, hit] * d[hit]) + pose.pos_ned_m[:, None]

