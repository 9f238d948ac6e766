"""Spherical Principal Search (SPS), the paper's expert ("Efficient Expert Policy").

Waypoints lie on the sphere of radius ``r = v_set`` in the paper (metres: the distance flown in
one second). Ours is ``r = max(v_set · radius_time_s, radius_min_m)`` with 2.5 s and an 8 m floor
(the distance flown in 2.5 s; README.md, "Look-ahead and sampling"; the paper preset: 1 s, no floor),
centred on the vehicle, in spherical coordinates about the sampling axis (the course direction
+x by default):

    x = r cos φ,   y = r sin φ cos θ,   z = r sin φ sin θ           (paper, eq. coord_transform)

with φ ∈ [0, φ_max] in ``n_per_direction`` evenly spaced steps along each principal direction θ.
The paper: n/2 = 8 steps along θ ∈ {-π/2, 0, π/2, π} for sphere scenes and θ ∈ {0, π} for the
forest (32 and 16 waypoints), φ_max = π/15 (12°): ``preset="paper"``. Our default (session 21,
measured in README.md, "Eight principal directions"): in sphere scenes the same 32 waypoints along
the diagonals too (``n_directions`` = 8, θ = -π/2 + k π/4), 4 steps each to φ_max = 0.4 rad (23°);
in the forest (and with ``directions="xy"``) θ ∈ {0, π} with 8 steps to π/6 (30°,
``level_n_per_direction``, ``level_phi_max_rad``), the default of sessions 3-20. The paper's 12°
cone caps the lateral dodge at v·sin 12° (1 m/s at 5 m/s), far too little for the dense DodgeDrone
"medium" scenes checked against every obstacle, and four directions miss the gaps that lie between
them. φ = 0 (straight ahead) is the first sample of every direction, so those waypoints are one
(the default's 32 hold 25 distinct directions in sphere scenes, the paper's 29); φ ∈ [-φ_max,
φ_max] of the paper is covered because θ and θ + π are mirror images. Feasibility, scoring and
margin relaxation are shared with the grid baseline
(:mod:`policy.experts.common`). The command is ``v_set`` times the unit vector to the chosen
waypoint; with ``directions="xy"`` (the student's xy-only output) the up/down directions are
dropped and the course altitude is held instead.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from policy.experts.common import CandidateExpert, FeasibilityConfig, ScoreConfig, frame_axes

__all__ = ["SPS_PRESETS", "PHI_MAX_PAPER", "PHI_MAX_DEFAULT", "PHI_MAX_LEVEL_DEFAULT", "SpsConfig", "SpsExpert", "sps_angles", "sps_waypoints"]

THETAS_SPHERES = (-math.pi / 2, 0.0, math.pi / 2, math.pi)
THETAS_FOREST = (0.0, math.pi)
PHI_MAX_PAPER = math.pi / 15  # the paper's cone half-angle (12°)
PHI_MAX_DEFAULT = 0.4  # ours in sphere scenes (23°, with eight directions; π/6 with four in sessions 3-20), README.md
PHI_MAX_LEVEL_DEFAULT = math.pi / 6  # ours when only left/right is searched (the forest; 30°), README.md

# every preset samples left/right with its own n_per_direction and phi_max_rad, as the paper does
_OWN_LEVEL = dict(level_n_per_direction=None, level_phi_max_rad=None)

# make_policy("sps", preset=...): every deviation flag at its paper-literal value
SPS_PRESETS: dict[str, dict] = {
    "paper": dict(phi_max_rad=PHI_MAX_PAPER, n_per_direction=8, n_directions=4, directions="paper", axis="course",
                  radius_m=None, radius_time_s=1.0, radius_min_m=0.0, launch_accel_m_s2=math.inf, lookahead_min_m=0.0, lookahead_time_s=0.0,
                  lookahead_max_m=math.inf, trapped_speed_factor=1.0, relax_horizon=False, **_OWN_LEVEL),
    # the labeller of the xy-only student (policy.collect): left/right only at the course altitude,
    # with a wider cone, since a held altitude leaves only the sides to dodge to. On 20 validation
    # seeds at 5 m/s it reached the goal in 18 (static) and 16 (mixed) flights (policy/experts/README.md);
    # the default 30° cone in xy did worse in a session-5 development sweep
    # its sphere stays r = max(v_set, 8 m) (1 s of flight), the labeller of every dataset so far
    "student_xy": dict(directions="xy", phi_max_rad=1.3, n_per_direction=12, radius_time_s=1.0, **_OWN_LEVEL),
    # not in the paper (session 15): eight principal directions (the diagonals too) of 12 samples
    # to 0.3 rad, 96 waypoints; more successes at speed than the four-direction default of
    # sessions 15-20, at a higher planning time per decision (README.md, "Look-ahead and
    # sampling"); since session 21 the default has eight directions too, of 4 samples
    "dense": dict(n_directions=8, phi_max_rad=0.3, n_per_direction=12, **_OWN_LEVEL),
}


@dataclass(frozen=True)
class SpsConfig:
    phi_max_rad: float = PHI_MAX_DEFAULT  # paper: π/15
    n_per_direction: int = 4  # n/2 in the paper: 8 (ours, along eight directions: 4, the same 32 waypoints; README.md)
    n_directions: int = 8  # principal directions θ in sphere scenes (a multiple of 4), evenly spaced from -π/2; the paper: 4 (the forest: left/right)
    # the sampling when only left/right is searched (the forest, and directions="xy"): level flight;
    # None: n_per_direction and phi_max_rad (the paper, and every preset)
    level_n_per_direction: int | None = 8
    level_phi_max_rad: float | None = PHI_MAX_LEVEL_DEFAULT
    directions: str = "paper"  # "paper": up/down/left/right for spheres, left/right in forest; "xy": left/right always
    axis: str = "course"  # sampling axis: "course" (+x) or "velocity" (current velocity)
    radius_m: float | None = None  # None: v_set · radius_time_s (the paper: v_set, the distance of one second)
    radius_time_s: float = 2.5  # r = v_set · T when radius_m is None; the paper: 1 s (README.md)
    radius_min_m: float = 8.0  # r = max(radius, radius_min_m): the grid's 8 m plane at low speed (README.md); paper: 0
    launch_accel_m_s2: float = math.inf  # commanded-speed ramp from hover (inf: step to v_set)
    feasibility: FeasibilityConfig = field(default_factory=FeasibilityConfig)
    score: ScoreConfig = field(default_factory=ScoreConfig)

    def __post_init__(self) -> None:
        if self.directions not in ("paper", "xy"):
            raise ValueError(f"directions must be 'paper' or 'xy', got {self.directions!r}")
        if not isinstance(self.n_directions, int) or self.n_directions < 4 or self.n_directions % 4:
            raise ValueError(f"n_directions must be a multiple of 4 (up, down, left and right included), got {self.n_directions!r}")
        for level, what in ((False, ""), (True, "level_")):  # the level pair after its None fallback
            n, phi = self.sampling(level)
            if not (isinstance(n, int) and n >= 1 and isinstance(phi, (int, float)) and 0 < phi < math.pi / 2):
                raise ValueError(f"{what}n_per_direction must be an int >= 1 and {what}phi_max_rad in (0, π/2)"
                                 f"{' (or None)' if level else ''}, got {n!r}, {phi!r}")
        if self.radius_m is not None and not self.radius_m > 0:
            raise ValueError(f"radius_m must be > 0, got {self.radius_m}")
        if not 0 < self.radius_time_s < math.inf:
            raise ValueError(f"radius_time_s must be finite and > 0, got {self.radius_time_s}")

    def sampling(self, level: bool) -> tuple[int, float]:
        """(samples per direction, φ_max) of the sphere-scene search, or with ``level`` of the
        left/right one (the forest, ``directions="xy"``): the level pair where it is set."""
        if not level:
            return self.n_per_direction, self.phi_max_rad
        return (self.n_per_direction if self.level_n_per_direction is None else self.level_n_per_direction,
                self.phi_max_rad if self.level_phi_max_rad is None else self.level_phi_max_rad)


def sps_angles(cfg: SpsConfig, forest: bool) -> tuple[np.ndarray, np.ndarray]:
    """(φ, θ) of every waypoint, direction-major: θ outer, φ = 0 .. φ_max inner."""
    level = forest or cfg.directions == "xy"  # left/right only: level flight
    n, phi_max = cfg.sampling(level)
    if level:
        thetas = THETAS_FOREST
    else:  # n_directions = 4 gives THETAS_SPHERES, the paper's, bit for bit (tested)
        thetas = tuple(-math.pi / 2 + 2 * math.pi * k / cfg.n_directions for k in range(cfg.n_directions))
    phis = np.linspace(0.0, phi_max, n)
    return np.tile(phis, len(thetas)), np.repeat(np.asarray(thetas), len(phis))


def sps_waypoints(pos_ned_m: np.ndarray, radius_m: float, phi: np.ndarray, theta: np.ndarray,
                  axis_ned: np.ndarray = np.array([1.0, 0.0, 0.0])) -> np.ndarray:
    """Waypoints (C, 3): the paper's transform in the (forward, lateral, vertical) frame of ``axis_ned``."""
    fwd, lat, vert = frame_axes(axis_ned)
    local = np.stack([np.cos(phi), np.sin(phi) * np.cos(theta), np.sin(phi) * np.sin(theta)], axis=1)
    return np.asarray(pos_ned_m, dtype=np.float64) + radius_m * (local @ np.stack([fwd, lat, vert]))


class SpsExpert(CandidateExpert):
    name = "sps"

    def __init__(self, cfg: SpsConfig = SpsConfig()) -> None:
        super().__init__(cfg.feasibility, cfg.score, cfg.axis, cfg.launch_accel_m_s2)
        self.cfg = cfg
        self._phi = self._theta = np.zeros(0)

    def reset(self, scene, v_set_m_s: float) -> None:
        super().reset(scene, v_set_m_s)
        self._phi, self._theta = sps_angles(self.cfg, self.model.forest)
        self._local = np.stack([np.cos(self._phi), np.sin(self._phi) * np.cos(self._theta),
                                np.sin(self._phi) * np.sin(self._theta)], axis=1)
        self._first = self.coinciding()

    @property
    def radius_m(self) -> float:
        r = self.cfg.radius_m if self.cfg.radius_m is not None else self.v_set_m_s * self.cfg.radius_time_s
        return max(r, self.cfg.radius_min_m)

    def vertical_allowed(self) -> bool:
        return self.cfg.directions == "paper" and not self.model.forest

    def coinciding(self) -> np.ndarray:
        """φ = 0 is the first sample of every direction: those waypoints are checked once."""
        loc = self._local
        return np.array([next(j for j in range(c + 1) if np.array_equal(loc[j], loc[c])) for c in range(len(loc))])

    def waypoint_offsets(self, axes: tuple[np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
        return self.radius_m * (self._local @ np.stack(axes))
