"""The vitfly expert (Bhattacharya et al.), as shared/reference/experiment.md §2 describes it.

A reactive waypoint search, world-aligned: a 33 × 33 grid of waypoints on the plane 8 m ahead of
the vehicle, lateral and vertical offsets in [-8, 8] m at 0.5 m pitch. Obstacles: the 10 nearest
(centre distance) within 10 m whose relative x is in (0, 8) m. A cell is free when the infinite
line from the vehicle through it misses every such obstacle inflated by 0.6 m (spheres) or 1.0 m
(trunks, tested in xy, i.e. as cylinders). The free cell with the smallest L1 grid distance to the
centre wins, ties broken at random (seeded Generator). Command: ``v_set`` along it; with no free
cell, (0.5, 0, 0.25 up) m/s. Below 2 m altitude vz = 2 (2 - alt) upward; for x < 2 m the forward
component is ramped, ``vx = max(1, x / 2 · v)``. Dynamic obstacles are taken where they are now
(vitfly does not predict). It is not the paper's 16 × 16 baseline (that is ``policy.experts.grid``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from policy.interface import Command, Observation

__all__ = ["VitflyConfig", "VitflyExpert"]


@dataclass(frozen=True)
class VitflyConfig:
    plane_dist_m: float = 8.0
    half_extent_m: float = 8.0
    pitch_m: float = 0.5
    n_obstacles: int = 10
    range_m: float = 10.0
    sphere_inflation_m: float = 0.6
    tree_inflation_m: float = 1.0
    recover_alt_m: float = 2.0
    ramp_x_m: float = 2.0

    def __post_init__(self) -> None:
        if min(self.plane_dist_m, self.half_extent_m, self.pitch_m, self.range_m) <= 0 or self.n_obstacles < 1:
            raise ValueError("vitfly distances must be > 0 and n_obstacles >= 1")


class VitflyExpert:
    name = "vitfly"

    def __init__(self, cfg: VitflyConfig = VitflyConfig(), seed: int = 0) -> None:
        self.cfg = cfg
        self.seed = int(seed)
        n = int(round(2 * cfg.half_extent_m / cfg.pitch_m)) + 1  # 33
        off = np.linspace(-cfg.half_extent_m, cfg.half_extent_m, n)
        vv, uu = np.meshgrid(off, off, indexing="ij")
        self._yz = np.stack([uu.ravel(), vv.ravel()], axis=1)  # (n², 2): east, down offsets
        idx = np.arange(n) - (n - 1) / 2
        ii, jj = np.meshgrid(idx, idx, indexing="ij")
        self._l1 = (np.abs(ii) + np.abs(jj)).ravel()
        self.scene: Any = None
        self.v_set_m_s = 0.0
        self.rng = np.random.default_rng(self.seed)

    def reset(self, scene: Any, v_set_m_s: float) -> None:
        if not v_set_m_s > 0:
            raise ValueError(f"v_set_m_s must be > 0, got {v_set_m_s}")
        self.scene, self.v_set_m_s = scene, float(v_set_m_s)
        self.rng = np.random.default_rng(self.seed)

    def _obstacles(self, p: np.ndarray, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Relative centres (K, 3), inflated radii (K,), is-tree (K,) of the obstacles considered."""
        cfg = self.cfg
        snap = self.scene.obstacles_at(t_s)
        rel_s = snap.sphere_centers_ned_m - p
        rel_c = np.column_stack([snap.cylinder_centers_xy_m - p[:2], np.zeros(len(snap.cylinder_radii_m))])
        rel = np.concatenate([rel_s, rel_c])
        rad = np.concatenate([snap.sphere_radii_m + cfg.sphere_inflation_m, snap.cylinder_radii_m + cfg.tree_inflation_m])
        tree = np.concatenate([np.zeros(len(rel_s), bool), np.ones(len(rel_c), bool)])
        dist = np.linalg.norm(rel, axis=1)
        keep = np.flatnonzero(dist < cfg.range_m)
        keep = keep[np.argsort(dist[keep], kind="stable")][: cfg.n_obstacles]
        keep = keep[(rel[keep, 0] > 0) & (rel[keep, 0] < cfg.plane_dist_m)]
        return rel[keep], rad[keep], tree[keep]

    def act(self, obs: Observation) -> Command:
        t0 = time.perf_counter()
        if self.scene is None:
            raise RuntimeError("vitfly: reset(scene, v_set) must be called before act")
        cfg = self.cfg
        p = np.asarray(obs.state.pos_ned_m, dtype=np.float64)
        rel, rad, tree = self._obstacles(p, obs.t_s)
        w = np.column_stack([np.full(len(self._yz), cfg.plane_dist_m), self._yz])  # (G, 3) NED offsets
        u = w / np.linalg.norm(w, axis=1)[:, None]
        free = np.ones(len(w), bool)
        if len(rel):
            u3 = np.where(tree[None, :, None], u[:, None, :] * np.array([1.0, 1.0, 0.0]), u[:, None, :])  # (G, K, 3)
            uu = np.einsum("gkx,gkx->gk", u3, u3)
            b = np.einsum("gkx,kx->gk", u3, rel)
            cc = np.einsum("kx,kx->k", rel, rel) - rad ** 2
            free = ~np.any(b * b - uu * cc[None, :] >= 0.0, axis=1)  # line/sphere discriminant
        if free.any():
            l1 = np.where(free, self._l1, np.inf)
            ties = np.flatnonzero(l1 == l1.min())
            d = u[ties[int(self.rng.integers(len(ties)))]]
            v = self.v_set_m_s * d
        else:
            v = np.array([0.5, 0.0, -0.25])
        alt = -p[2]
        if alt < cfg.recover_alt_m:
            v[2] = -2.0 * (cfg.recover_alt_m - alt)
        if p[0] < cfg.ramp_x_m:
            v[0] = max(1.0, p[0] / cfg.ramp_x_m * self.v_set_m_s)
        return Command((float(v[0]), float(v[1]), float(v[2])), plan_time_s=time.perf_counter() - t0)
