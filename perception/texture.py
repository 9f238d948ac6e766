"""Deterministic procedural shading of ground, sky and obstacles (grayscale, DN on a 0–255 scale).

Every intensity is a pure function of the hit point, so the same pose gives bit-identical
images and ego-motion moves texture across pixels, which is what makes an event camera fire.
One formula shades every surface, driven by a per-object parameter table (the ground is the
last row, addressed by object id -1):

- object-local coordinates ``l = hit − centre`` (spheres: the centre; trunks: the axis foot on
  the ground; ground: the world origin, so ``l`` is the world hit point);
- pattern ``P = w(lx·k)·w(ly·k)·w(lz·k) + ½·w((0.6·lx + 0.8·ly + 0.3·lz)·2.7·k)`` with the
  triangle wave ``w(s) = 4·|s − ⌊s⌋ − ½| − 1`` (continuous, piecewise linear, no
  transcendental calls) and ``k`` = 1 / period (ground 2 m, obstacles 0.5 m);
- anti-aliasing: the pattern amplitude fades to 0 as the pixel footprint
  (range / focal length, divided by the sine of the ray's depression for the ground) reaches
  half a period, so distant texture does not alias into flicker (spurious events);
- ``I = base · (1 + A · fade · P) · (0.45 + 0.55 · max(0, n·sun))``, with a per-object base gray
  from an integer hash of the obstacle index (45–195 DN; ground 105 DN) and the outward normal
  ``n`` (spheres radial, trunks horizontal-radial, ground up);
- fog: from ``fog_start_fraction`` of the clip range to the clip range every surface fades
  linearly into the horizon sky colour, so obstacles culled beyond the clip range never pop
  into view;
- sky (no hit): a gradient by ray elevation, 170 DN at the horizon to 230 DN at the zenith.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TextureConfig", "tri", "object_base", "object_table", "shade"]

F = np.float32
# Rows of the per-object table (the parameters that differ between objects).
OFF_X, OFF_Y, OFF_Z, INV_R, INV_RZ, BASE = range(6)


@dataclass(frozen=True)
class TextureConfig:
    ground_base_dn: float = 105.0
    ground_amp: float = 0.4
    ground_period_m: float = 2.0
    obstacle_amp: float = 0.25
    obstacle_period_m: float = 0.5
    sky_horizon_dn: float = 170.0
    sky_zenith_dn: float = 230.0
    fog_start_fraction: float = 0.6
    sun_dir_ned: tuple[float, float, float] = (-0.35, 0.3, -0.89)  # towards the sun

    def __post_init__(self) -> None:
        if not 0.0 <= self.fog_start_fraction < 1.0:
            raise ValueError(f"fog_start_fraction must be in [0, 1), got {self.fog_start_fraction}")
        if self.ground_period_m <= 0 or self.obstacle_period_m <= 0:
            raise ValueError("texture periods must be > 0")


def tri(s: np.ndarray) -> np.ndarray:
    """Triangle wave in [-1, 1] with period 1."""
    return F(4.0) * np.abs(s - np.floor(s) - F(0.5)) - F(1.0)


def object_base(n: int) -> np.ndarray:
    """Base gray (n,) for obstacle indices 0..n-1 (Knuth multiplicative hash), float32 DN."""
    h = (np.arange(n, dtype=np.uint64) * np.uint64(2654435761)) % np.uint64(1 << 32)
    return (45.0 + 150.0 * (h.astype(np.float64) / float(1 << 32))).astype(F)


def object_table(sphere_off_m: np.ndarray, sphere_r_m: np.ndarray, cyl_off_xy_m: np.ndarray,
                 cyl_r_m: np.ndarray, cam_pos_ned_m: np.ndarray, base: np.ndarray,
                 cfg: TextureConfig) -> np.ndarray:
    """(6, N + M + 1) float32 per-object parameters (the ground is the last column); offsets
    are centres relative to the camera. Channel-first so each gathered row is contiguous."""
    n, m = len(sphere_r_m), len(cyl_r_m)
    tab = np.zeros((6, n + m + 1), dtype=np.float64)
    tab[OFF_X:OFF_Z + 1, :n] = np.asarray(sphere_off_m).T
    tab[INV_R, :n] = tab[INV_RZ, :n] = 1.0 / sphere_r_m
    tab[OFF_X:OFF_Y + 1, n:n + m] = np.asarray(cyl_off_xy_m).T
    tab[OFF_Z, n:n + m] = -cam_pos_ned_m[2]
    tab[INV_R, n:n + m] = 1.0 / cyl_r_m
    tab[BASE, :n + m] = base[:n + m]
    tab[OFF_X:OFF_Z + 1, -1] = -np.asarray(cam_pos_ned_m)
    tab[BASE, -1] = cfg.ground_base_dn
    return tab.astype(F)


def shade(t: np.ndarray, d: np.ndarray, inv_norm: np.ndarray, rows: np.ndarray, ground: np.ndarray,
          f_px: float, depth_max_m: float, cfg: TextureConfig) -> np.ndarray:
    """Intensity (P,) for z-depths ``t`` (P,; inf = sky), NED rays ``d`` (3, P) with camera-z 1,
    ``1/|d|``, the gathered table ``rows`` (6, P) and ``ground`` (P,) float32 1/0 (ground or
    sky / obstacle): the parameters shared by all obstacles are blended with it."""
    ko, kg = 1.0 / cfg.obstacle_period_m, 1.0 / cfg.ground_period_m
    with np.errstate(invalid="ignore"):
        lx = t * d[0] - rows[OFF_X]
        ly = t * d[1] - rows[OFF_Y]
        lz = t * d[2] - rows[OFF_Z]
        k = F(ko) + ground * F(kg - ko)
        pat = tri(lx * k) * tri(ly * k) * tri(lz * k)
        pat += F(0.5) * tri((lx * F(0.6) + ly * F(0.8) + lz * F(0.3)) * (k * F(2.7)))
        sin_down = d[2] * inv_norm
        # Footprint: range / f, and for the ground divided by the sine of the depression.
        grazing = np.maximum(sin_down, F(1e-3)) * ground + (F(1.0) - ground)
        foot = t / (inv_norm * F(f_px) * grazing)
        amp = F(cfg.obstacle_amp) + ground * F(cfg.ground_amp - cfg.obstacle_amp)
        fade = np.clip(F(1.0) - foot * (k + k), F(0.0), F(1.0)) * amp
        s = np.asarray(cfg.sun_dir_ned, dtype=np.float64)
        s = (s / np.linalg.norm(s)).astype(F)
        inv_r = rows[INV_R]
        ndots = (lx * inv_r) * s[0] + (ly * inv_r) * s[1] + (lz * rows[INV_RZ] - ground) * s[2]
        light = F(0.45) + F(0.55) * np.maximum(ndots, F(0.0))
        val = rows[BASE] * (F(1.0) + fade * pat) * light
        fs = cfg.fog_start_fraction * depth_max_m
        fogf = np.clip((t - F(fs)) * F(1.0 / (depth_max_m - fs)), F(0.0), F(1.0))
        val += fogf * (F(cfg.sky_horizon_dn) - val)
        sky = F(cfg.sky_horizon_dn) - F(cfg.sky_zenith_dn - cfg.sky_horizon_dn) * sin_down
    return np.where(t == F(np.inf), sky, val)
