"""Brute-force float64 depth reference for tests: every pixel against every primitive."""
from __future__ import annotations

import numpy as np

from perception.camera import CameraConfig, CameraPose
from sitl.world.scene import ObstacleSnapshot


def brute_depth(cam: CameraConfig, snap: ObstacleSnapshot, pose: CameraPose) -> np.ndarray:
    """Unclipped z-depth (H, W), inf where nothing is hit (sky)."""
    d = pose.r_ned_from_cam @ cam.rays_cam()  # (3, P), camera-z = 1
    o = pose.pos_ned_m
    best = np.full(d.shape[1], np.inf)
    alt = -o[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        best = np.where(d[2] > 0, alt / d[2], np.inf)
    for c, r in zip(snap.sphere_centers_ned_m, snap.sphere_radii_m):
        oc = o - c
        a = (d * d).sum(axis=0)
        b = oc @ d
        cc = oc @ oc - r * r
        disc = b * b - a * cc
        with np.errstate(invalid="ignore"):
            t0 = (-b - np.sqrt(disc)) / a
            t1 = (-b + np.sqrt(disc)) / a
        t = np.where(t0 > 0, t0, np.where(t1 > 0, 0.0, np.inf))
        best = np.where((disc >= 0) & (t < best), t, best)
    for cxy, r, h in zip(snap.cylinder_centers_xy_m, snap.cylinder_radii_m, snap.cylinder_heights_m):
        ox, oy = o[0] - cxy[0], o[1] - cxy[1]
        a = d[0] ** 2 + d[1] ** 2
        b = ox * d[0] + oy * d[1]
        cc = ox * ox + oy * oy - r * r
        disc = b * b - a * cc
        with np.errstate(invalid="ignore", divide="ignore"):
            t0 = (-b - np.sqrt(disc)) / a
            alt0 = alt - t0 * d[2]
            side = (disc >= 0) & (t0 > 0) & (alt0 >= 0) & (alt0 <= h) & (cc > 0)
            tc = (alt - h) / d[2]
            cap = (tc > 0) & ((ox + tc * d[0]) ** 2 + (oy + tc * d[1]) ** 2 <= r * r)
        t = np.where(side, t0, np.inf)
        t = np.where(cap & (tc < t), tc, t)
        if cc <= 0 and 0 <= alt <= h:
            t = np.zeros_like(t)
        best = np.minimum(best, t)
    return best.reshape(cam.height_px, cam.width_px)
