"""Depth and grayscale of the same instant from the scene's analytic primitives.

Output (:class:`RenderedFrame`), for a camera :class:`~perception.camera.CameraConfig`:
- ``depth_m`` (H, W) float32: **z-depth** in metres (along the optical axis), clipped to
  ``[depth_min_m, depth_max_m]``; no hit (sky) or a hit beyond range reads ``depth_max_m``;
- ``gray`` (H, W) float32: intensity in DN, 0–255 scale, *not* quantised (a real sensor's
  8-bit quantisation would add spurious flicker to the event model; call
  :func:`to_uint8` for PNGs);
- ``object_id`` (H, W) int32: -1 ground or sky, ``0..N-1`` the sphere index in the
  :class:`~sitl.world.scene.ObstacleSnapshot` order, ``N..N+M-1`` the cylinders.

Geometry is exact (see :mod:`perception.raycast` and :mod:`perception.raycast_cyl`): one ray
through every pixel centre, the nearest of ground plane (z = 0), spheres and vertical
cylinders. Shading is :mod:`perception.texture`. Rendering is a pure function of (snapshot,
pose): the same inputs give bit-identical frames.

Two backends compute the same image:
- ``"numba"`` (default): :mod:`perception.render_kernels`, one compiled pass per frame into
  preallocated buffers (about 7× the numpy path on one core, tools/bench perception, session 13;
  5–7× before its span loops vectorised);
- ``"numpy"``: the vectorised reference (candidate pixels + ``np.minimum.at`` z-buffer), kept
  for the tests and as the benchmark's baseline.
They agree to float32 rounding: depth within 1e-4 m and gray within 0.05 DN, except silhouette
pixels whose centre ray grazes an obstacle (tests/unit/test_render_kernels.py).

Buffers: ``render*(…, out=frame)`` renders into an existing :class:`RenderedFrame` of the right
shape (the sensor head's hot path: no allocation per frame); without ``out`` each call returns
fresh arrays the caller may keep.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from perception.camera import DEFAULT_CAMERA, CameraConfig, CameraPose, camera_pose
from perception.raycast import sphere_hits
from perception.raycast_cyl import cylinder_hits
from perception.texture import TextureConfig, object_base, object_table, shade
from sitl.world.scene import ObstacleSnapshot, Scene

__all__ = ["RenderedFrame", "Renderer", "to_uint8", "BACKENDS"]

BACKENDS = ("numba", "numpy")

F = np.float32


@dataclass(frozen=True)
class RenderedFrame:
    depth_m: np.ndarray  # (H, W) float32 z-depth, clipped
    gray: np.ndarray  # (H, W) float32 DN
    object_id: np.ndarray  # (H, W) int32


def to_uint8(gray: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(gray), 0, 255).astype(np.uint8)


def texture_params(tex: TextureConfig, depth_max_m: float) -> np.ndarray:
    """The kernel's texture vector (order: :data:`perception.render_kernels.TEX_PARAMS`)."""
    sun = np.asarray(tex.sun_dir_ned, dtype=np.float64)
    sun = sun / np.linalg.norm(sun)
    fog_start = tex.fog_start_fraction * depth_max_m
    return np.array([tex.ground_base_dn, tex.ground_amp, 1.0 / tex.ground_period_m, tex.obstacle_amp,
                     1.0 / tex.obstacle_period_m, tex.sky_horizon_dn, tex.sky_zenith_dn, fog_start,
                     1.0 / (depth_max_m - fog_start), sun[0], sun[1], sun[2]])


class Renderer:
    """Renders one camera. Precomputes the pixel rays once; ``render*`` may be called from
    several threads at once (each thread keeps its own scratch z-buffer; without ``out`` each
    call has its own output arrays)."""

    def __init__(self, camera: CameraConfig = DEFAULT_CAMERA, texture: TextureConfig = TextureConfig(),
                 backend: str = "numba") -> None:
        if backend not in BACKENDS:
            raise ValueError(f"renderer backend must be one of {BACKENDS}, got {backend!r}")
        self.camera = camera
        self.texture = texture
        self.backend = backend
        rays = camera.rays_cam()
        self._rays32 = rays.astype(F)
        self._inv_norm = (1.0 / np.sqrt((rays * rays).sum(axis=0))).astype(F)
        self._base_cache: dict[int, np.ndarray] = {}
        # numba inputs: per-column / per-row normalised coordinates and 1/|ray| (float64).
        self._xr = (np.arange(camera.width_px) + 0.5 - camera.cx_px) / camera.fx_px
        self._yr = (np.arange(camera.height_px) + 0.5 - camera.cy_px) / camera.fy_px
        self._xr32 = self._xr.astype(F)
        self._tex = texture_params(texture, camera.depth_max_m)
        # scratch z-buffer, one per thread that renders (a sensor head's render threads each keep
        # theirs: session 13, a fresh 300 kB buffer per frame was new pages every time)
        self._per_thread = threading.local()

    def new_frame(self) -> RenderedFrame:
        """Empty output buffers for ``render*(…, out=)``."""
        shape = (self.camera.height_px, self.camera.width_px)
        return RenderedFrame(np.empty(shape, F), np.empty(shape, F), np.empty(shape, np.int32))

    def render(self, scene: Scene, pos_ned_m: Sequence[float], q_frd_to_ned: Sequence[float],
               t_s: float, out: RenderedFrame | None = None) -> RenderedFrame:
        """Frame seen from the vehicle CG pose at simulated time ``t_s`` (dynamic obstacles)."""
        return self.render_snapshot(scene.obstacles_at(t_s), camera_pose(self.camera, pos_ned_m, q_frd_to_ned), out)

    def _bases(self, n: int) -> np.ndarray:
        b = self._base_cache.get(n)
        if b is None:
            b = self._base_cache[n] = object_base(n).astype(np.float64)
        return b

    def render_snapshot(self, snap: ObstacleSnapshot, pose: CameraPose,
                        out: RenderedFrame | None = None) -> RenderedFrame:
        if self.backend == "numpy":
            frame = self._render_numpy(snap, pose)
            if out is None:
                return frame
            for a, b in ((out.depth_m, frame.depth_m), (out.gray, frame.gray), (out.object_id, frame.object_id)):
                a[...] = b
            return out
        from perception.render_kernels import render_frame

        cam = self.camera
        if out is None:
            out = self.new_frame()
        elif out.depth_m.shape != (cam.height_px, cam.width_px):
            raise ValueError(f"out frame shape {out.depth_m.shape} != camera ({cam.height_px}, {cam.width_px})")
        r_nc = np.ascontiguousarray(pose.r_ned_from_cam, dtype=np.float64)
        o = np.ascontiguousarray(pose.pos_ned_m, dtype=np.float64)
        centers = np.ascontiguousarray(snap.sphere_centers_ned_m, dtype=np.float64).reshape(-1, 3)
        c_cam = (centers - o) @ r_nc
        n_obj = len(snap.sphere_radii_m) + len(snap.cylinder_radii_m)
        zbuf = getattr(self._per_thread, "zbuf", None)
        if zbuf is None:
            zbuf = self._per_thread.zbuf = np.empty(cam.width_px * cam.height_px, F)
        render_frame(r_nc, o, c_cam, centers, _f64(snap.sphere_radii_m),
                     np.ascontiguousarray(snap.cylinder_centers_xy_m, dtype=np.float64).reshape(-1, 2),
                     _f64(snap.cylinder_radii_m), _f64(snap.cylinder_heights_m), self._bases(n_obj), self._tex,
                     cam.fx_px, cam.cx_px, cam.cy_px, cam.depth_min_m, cam.depth_max_m, self._xr, self._yr,
                     self._xr32, self._inv_norm, zbuf, out.depth_m, out.gray, out.object_id)
        return out

    def _render_numpy(self, snap: ObstacleSnapshot, pose: CameraPose) -> RenderedFrame:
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

        base = self._bases(n_sph + n_cyl).astype(F)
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


def _f64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
