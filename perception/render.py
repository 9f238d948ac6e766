"""Depth and grayscale of the same instant from the scene's analytic primitives.

Output (:class:`RenderedFrame`), for a camera :class:`~perception.camera.CameraConfig`:
- ``depth_m`` (H, W) float32: **z-depth** in metres (along the optical axis), clipped to
  ``[depth_min_m, depth_max_m]``; no hit (sky) or a hit beyond range reads ``depth_max_m``;
- ``gray`` (H, W) float32: intensity in DN, 0–255 scale, *not* quantised (a real sensor's
  8-bit quantisation would add spurious flicker to the event model; call
  :func:`to_uint8` for PNGs);
- ``object_id`` (H, W) int32: -1 ground or sky, ``0..N-1`` the sphere index in the
  :class:`~sitl.world.scene.ObstacleSnapshot` order, ``N..N+M-1`` the cylinders.

Geometry is exact (see :mod:`perception.raycast` and :mod:`perception.raycast_cyl`): one ray through every pixel centre, the
nearest of ground plane (z = 0), spheres and vertical cylinders. Shading is
:mod:`perception.texture`. Rendering is a pure function of (snapshot, pose): the same inputs give
bit-identical frames.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from perception.camera import DEFAULT_CAMERA, CameraConfig, CameraPose, camera_pose
from perception.raycast import sphere_hits
from perception.raycast_cyl import cylinder_hits
from perception.texture import TextureConfig, object_base, object_table, shade
from sitl.world.scene import ObstacleSnapshot, Scene

__all__ = ["RenderedFrame", "Renderer", "to_uint8"]

F = np.float32


def _keep_heap_pages() -> None:
    """Stop glibc returning every freed numpy temporary to the OS.

    A frame allocates dozens of 0.1–3 MB temporaries. With glibc's defaults each is a fresh
    mmap (or the heap top is trimmed after it), so every frame page-faults all of its memory
    back in, which measured 2–2.5× slower (320×240: ~120 fps vs ~300 fps). Raising
    M_MMAP_THRESHOLD / M_TRIM_THRESHOLD keeps those pages in the process heap. Process-wide,
    Linux/glibc only, silently skipped elsewhere; the environment variables
    MALLOC_MMAP_THRESHOLD_ / MALLOC_TRIM_THRESHOLD_ take precedence when set.
    """
    import ctypes
    import os
    import sys

    if not sys.platform.startswith("linux") or "MALLOC_MMAP_THRESHOLD_" in os.environ:
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        libc.mallopt(m_mmap_threshold, 32 * 1024 * 1024)
        libc.mallopt(m_trim_threshold, 128 * 1024 * 1024)
    except (OSError, AttributeError):
        pass


_keep_heap_pages()


@dataclass(frozen=True)
class RenderedFrame:
    depth_m: np.ndarray  # (H, W) float32 z-depth, clipped
    gray: np.ndarray  # (H, W) float32 DN
    object_id: np.ndarray  # (H, W) int32


def to_uint8(gray: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(gray), 0, 255).astype(np.uint8)


class Renderer:
    """Renders one camera. Precomputes the pixel rays once; ``render*`` is re-entrant."""

    def __init__(self, camera: CameraConfig = DEFAULT_CAMERA, texture: TextureConfig = TextureConfig()) -> None:
        self.camera = camera
        self.texture = texture
        rays = camera.rays_cam()
        self._rays32 = rays.astype(F)
        self._inv_norm = (1.0 / np.sqrt((rays * rays).sum(axis=0))).astype(F)
        self._base_cache: dict[int, np.ndarray] = {}

    def render(self, scene: Scene, pos_ned_m: Sequence[float], q_frd_to_ned: Sequence[float],
               t_s: float) -> RenderedFrame:
        """Frame seen from the vehicle CG pose at simulated time ``t_s`` (dynamic obstacles)."""
        return self.render_snapshot(scene.obstacles_at(t_s), camera_pose(self.camera, pos_ned_m, q_frd_to_ned))

    def _bases(self, n: int) -> np.ndarray:
        b = self._base_cache.get(n)
        if b is None:
            b = self._base_cache[n] = object_base(n)
        return b

    def render_snapshot(self, snap: ObstacleSnapshot, pose: CameraPose) -> RenderedFrame:
        cam, tex = self.camera, self.texture
        w, h = cam.width_px, cam.height_px
        fx, cx, cy = cam.fx_px, cam.cx_px, cam.cy_px
        r_nc = np.asarray(pose.r_ned_from_cam, dtype=np.float64)
        o = np.asarray(pose.pos_ned_m, dtype=np.float64)
        rays_w = r_nc.astype(F) @ self._rays32  # (3, P) NED directions, camera-z component 1
        dz = rays_w[2]
        alt = max(-o[2], 0.0)
        with np.errstate(divide="ignore"):
            zbuf = np.where(dz > 0, F(alt) / dz, F(np.inf)).astype(F)

        n_sph, n_cyl = len(snap.sphere_radii_m), len(snap.cylinder_radii_m)
        sph_off = snap.sphere_centers_ned_m - o  # centres relative to the camera, NED
        cands = sphere_hits(sph_off @ r_nc, snap.sphere_radii_m, np.arange(n_sph), fx, cx, cy,
                            w, h, cam.depth_max_m)
        cands.extend(cylinder_hits(snap.cylinder_centers_xy_m, snap.cylinder_radii_m,
                                   snap.cylinder_heights_m, n_sph + np.arange(n_cyl),
                                   o, r_nc, rays_w, fx, cx, cy, w, h, cam.depth_max_m))
        # z-buffer and object id in one pass: key = (float32 bits of t) << 32 | id. For t >= 0
        # the bit patterns sort like the values, so np.minimum.at keeps the nearest hit and,
        # on an exact tie, the lower id (deterministic).
        key = (zbuf.view(np.uint32).astype(np.uint64) << np.uint64(32)) | np.uint64(0xFFFFFFFF)
        for pix, t, oid in cands:
            if len(pix):
                k = (t.view(np.uint32).astype(np.uint64) << np.uint64(32)) | oid.astype(np.uint32).astype(np.uint64)
                np.minimum.at(key, pix, k)
        zbuf = (key >> np.uint64(32)).astype(np.uint32).view(F)
        ids = (key & np.uint64(0xFFFFFFFF)).astype(np.uint32).view(np.int32)

        base = self._bases(n_sph + n_cyl)
        table = object_table(sph_off, snap.sphere_radii_m, snap.cylinder_centers_xy_m - o[:2],
                             snap.cylinder_radii_m, o, base, tex)
        idx = (ids + 1).astype(np.intp)  # the ground (id -1) is column 0 of the rolled table
        table = np.roll(table, 1, axis=1)
        rows = np.empty((table.shape[0], len(idx)), F)
        for i in range(table.shape[0]):  # one contiguous gather per parameter (fastest layout)
            np.take(table[i], idx, out=rows[i], mode="clip")
        ground = (ids < 0).astype(F)
        gray = shade(zbuf, rays_w, self._inv_norm, rows, ground, fx, cam.depth_max_m, tex)
        depth = np.clip(zbuf, F(cam.depth_min_m), F(cam.depth_max_m))
        return RenderedFrame(depth.reshape(h, w), gray.reshape(h, w), ids.reshape(h, w))
