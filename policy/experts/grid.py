"""The planar grid baseline the paper compares SPS against.

``n × n`` = 16 × 16 = 256 waypoints on a plane perpendicular to the sampling axis (+x), at
``plane_dist_m`` ahead, spanning ±``half_extent_m`` laterally and vertically. The geometry is the
vitfly expert's (8 m plane, ±8 m; shared/reference/experiment.md §2) at the paper's 16 × 16
resolution (pitch 16/15 ≈ 1.07 m; an even n has no centre cell). Feasibility (swept segment,
safety margin, relaxation) and the score are SPS's own (:mod:`policy.experts.common`), so the
only difference is the sampling. The command is ``v_set`` times the unit vector to the chosen
waypoint, as for SPS. The grid is planar in every scene (it has no forest variant in the paper).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from policy.experts.common import CandidateExpert, FeasibilityConfig, ScoreConfig

__all__ = ["GridConfig", "GridExpert", "grid_offsets"]


@dataclass(frozen=True)
class GridConfig:
    n: int = 16
    plane_dist_m: float | None = 8.0  # None: v_set, the paper's SPS radius
    # not None: the plane at v_set · plane_time_s instead (2.5: our SPS radius, README.md
    # "Look-ahead and sampling"); None: plane_dist_m
    plane_time_s: float | None = None
    half_extent_m: float = 8.0
    axis: str = "course"
    launch_accel_m_s2: float = math.inf
    feasibility: FeasibilityConfig = field(default_factory=FeasibilityConfig)
    score: ScoreConfig = field(default_factory=ScoreConfig)

    def __post_init__(self) -> None:
        if self.n < 1 or not self.half_extent_m > 0:
            raise ValueError("n must be >= 1 and half_extent_m > 0")
        if self.plane_dist_m is not None and not self.plane_dist_m > 0:
            raise ValueError(f"plane_dist_m must be > 0, got {self.plane_dist_m}")
        if self.plane_time_s is not None and not 0 < self.plane_time_s < math.inf:
            raise ValueError(f"plane_time_s must be finite and > 0, got {self.plane_time_s}")


def grid_offsets(cfg: GridConfig) -> np.ndarray:
    """(n², 2) lateral and vertical offsets on the plane, row-major (vertical outer)."""
    u = np.linspace(-cfg.half_extent_m, cfg.half_extent_m, cfg.n)
    vv, uu = np.meshgrid(u, u, indexing="ij")
    return np.stack([uu.ravel(), vv.ravel()], axis=1)


class GridExpert(CandidateExpert):
    name = "grid"

    def __init__(self, cfg: GridConfig = GridConfig()) -> None:
        super().__init__(cfg.feasibility, cfg.score, cfg.axis, cfg.launch_accel_m_s2)
        self.cfg = cfg
        self._off = grid_offsets(cfg)

    @property
    def plane_m(self) -> float:
        """Distance of the plane ahead: v_set · plane_time_s, else plane_dist_m, else v_set."""
        c = self.cfg
        if c.plane_time_s is not None:
            return self.v_set_m_s * c.plane_time_s
        return c.plane_dist_m if c.plane_dist_m is not None else self.v_set_m_s

    def waypoint_offsets(self, axes: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
        fwd, lat, vert = axes
        return self.plane_m * fwd + self._off[:, :1] * lat + self._off[:, 1:] * vert
