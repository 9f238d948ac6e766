"""Deterministic scene generation from ``(kind, seed)``, seed splits and scene specs.

Spheres follow the DodgeDrone "medium" obstacle config (shared/reference/experiment.md §1):
count per group = ``ceil(density × xy-area)``, centres uniform over the group's x range ×
y ∈ [-10, 10] × altitude ∈ [0, 10], diameters uniform in the group's range.

====================  =======  ========  ==========  =====================================
group                 density  x range   diameter    motion
====================  =======  ========  ==========  =====================================
static 1              0.11     0–60      0.1–3       —
static 2              0.21     0–60      0.1–3       —
static 3              0.21     40–60     0.1–3       —
constant velocity     0.11     20–60     0.5–2       v ~ U[-1, 1] m/s per axis
random acceleration   0.11     40–60     0.5–1.5     v0 ~ U[-1, 1]; a ~ U[-5, 5] m/s² per
                                                     knot (0.05 s, 400 knots = 20 s)
====================  =======  ========  ==========  =====================================

Clear boxes: an obstacle whose *surface* intersects the start box x ∈ [-3, 3], y ∈ [-3, 3],
altitude ∈ [0, 5] or the goal box x ∈ [57, 61], y ∈ [-3, 3], altitude ∈ [0, 5] (at t = 0 for
dynamic ones) is removed. (DodgeDrone moves such obstacles to (1000, 1000, 1000); removing them
is the same for the flight and keeps the arrays small.) Dynamic obstacles stay folded inside
their group's generation box (sitl.world.dynamics) and may later cross the goal box.

Forest (our own, no DodgeDrone equivalent): trunk centres uniform over x ∈ [0, 60] ×
y ∈ [-10, 10] at a density of 0.1 trunks/m² (one per 10 m², 120 drawn), radius U[0.15, 0.4] m,
height U[12, 16] m (above the 10 m box ceiling, so trunks cannot be overflown). Candidates closer
than ``r_i + r_j + 1.2 m`` (surface gap) to an accepted trunk are redrawn, up to 50 times, so no
pair of trunks forms a gap narrower than 1.2 m; trunks touching the start/goal boxes are removed.
Mean free path for a 0.2 m vehicle, 1 / (density × (mean diameter + 0.2)) ≈ 13 m: dense but
flyable at speed.

Randomness: ``numpy.random.default_rng(SeedSequence([seed, stream]))`` with one stream per
group family: ``mixed:s`` contains exactly the spheres of ``static:s`` plus its dynamic groups,
which makes static/mixed comparisons paired. Accelerations are rounded to 0.01 m/s² to keep
the files small (the rounded values are what is stored and flown).

Seed splits are disjoint by construction: train ``[0, 1e6)``, val ``[1e6, 2e6)``, test
``[2e6, 3e6)``.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np

from sitl.world.scene import (
    ConstantVelocitySpheres,
    CourseBox,
    Cylinders,
    RandomAccelerationSpheres,
    Scene,
    StaticSpheres,
)
from sitl.world.scene_file import load_scene

__all__ = ["KINDS", "TRAIN_SEEDS", "VAL_SEEDS", "TEST_SEEDS", "SPLITS", "generate_scene",
           "scene_from_spec", "seeds_for_split", "split_of_seed", "START_BOX", "GOAL_BOX"]

KINDS = ("static", "mixed", "forest")
TRAIN_SEEDS = range(0, 1_000_000)
VAL_SEEDS = range(1_000_000, 2_000_000)
TEST_SEEDS = range(2_000_000, 3_000_000)
SPLITS = {"train": TRAIN_SEEDS, "val": VAL_SEEDS, "test": TEST_SEEDS}

# (x_min, x_max, y_min, y_max, alt_min, alt_max), metres
START_BOX = (-3.0, 3.0, -3.0, 3.0, 0.0, 5.0)
GOAL_BOX = (57.0, 61.0, -3.0, 3.0, 0.0, 5.0)

_STREAM_SPHERES, _STREAM_DYNAMIC, _STREAM_FOREST = 1, 2, 3
_STATIC_GROUPS = ((0.11, 0.0, 60.0), (0.21, 0.0, 60.0), (0.21, 40.0, 60.0))  # density, x range
_STATIC_DIAMETER_M = (0.1, 3.0)
_Y_RANGE_M, _ALT_RANGE_M = (-10.0, 10.0), (0.0, 10.0)
_CV = dict(density=0.11, x=(20.0, 60.0), diameter=(0.5, 2.0), speed=1.0)
_RA = dict(density=0.11, x=(40.0, 60.0), diameter=(0.5, 1.5), speed=1.0, acc=5.0,
           knot_dt_s=0.05, knots=400)
_FOREST = dict(density=0.1, x=(0.0, 60.0), radius=(0.15, 0.4), height=(12.0, 16.0),
               gap_m=1.2, tries=50)


def _rng(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, stream]))


def _count(density: float, x_range: tuple[float, float]) -> int:
    area = (x_range[1] - x_range[0]) * (_Y_RANGE_M[1] - _Y_RANGE_M[0])
    return math.ceil(round(density * area, 9))


def _box_distance(p_ned: np.ndarray, box: tuple[float, ...]) -> np.ndarray:
    """Distance (N,) from NED points to an (x, y, altitude) box; 0 inside."""
    lo = np.array([box[0], box[2], -box[5]])
    hi = np.array([box[1], box[3], -box[4]])
    d = np.maximum(np.maximum(lo - p_ned, p_ned - hi), 0.0)
    return np.sqrt((d * d).sum(axis=1))


def _clear_mask(p_ned: np.ndarray, r: np.ndarray) -> np.ndarray:
    return (_box_distance(p_ned, START_BOX) > r) & (_box_distance(p_ned, GOAL_BOX) > r)


def _uniform_centers(rng: np.random.Generator, n: int, x: tuple[float, float]) -> np.ndarray:
    xs = rng.uniform(x[0], x[1], n)
    ys = rng.uniform(*_Y_RANGE_M, n)
    alts = rng.uniform(*_ALT_RANGE_M, n)
    return np.column_stack([xs, ys, -alts])


def _group_box(x: tuple[float, float]) -> dict[str, np.ndarray]:
    return {"box_min_ned_m": np.array([x[0], _Y_RANGE_M[0], -_ALT_RANGE_M[1]]),
            "box_max_ned_m": np.array([x[1], _Y_RANGE_M[1], -_ALT_RANGE_M[0]])}


def _static_spheres(seed: int) -> StaticSpheres:
    rng = _rng(seed, _STREAM_SPHERES)
    centers, radii = [], []
    for density, x0, x1 in _STATIC_GROUPS:
        n = _count(density, (x0, x1))
        centers.append(_uniform_centers(rng, n, (x0, x1)))
        radii.append(rng.uniform(*_STATIC_DIAMETER_M, n) / 2.0)
    c, r = np.concatenate(centers), np.concatenate(radii)
    keep = _clear_mask(c, r)
    return StaticSpheres(c[keep], r[keep])


def _dynamic(seed: int) -> tuple[ConstantVelocitySpheres, RandomAccelerationSpheres]:
    rng = _rng(seed, _STREAM_DYNAMIC)
    n = _count(_CV["density"], _CV["x"])
    c = _uniform_centers(rng, n, _CV["x"])
    r = rng.uniform(*_CV["diameter"], n) / 2.0
    v = rng.uniform(-_CV["speed"], _CV["speed"], (n, 3))
    keep = _clear_mask(c, r)
    cv = ConstantVelocitySpheres(c[keep], v[keep], r[keep], **_group_box(_CV["x"]))
    n = _count(_RA["density"], _RA["x"])
    c = _uniform_centers(rng, n, _RA["x"])
    r = rng.uniform(*_RA["diameter"], n) / 2.0
    v = rng.uniform(-_RA["speed"], _RA["speed"], (n, 3))
    a = np.round(rng.uniform(-_RA["acc"], _RA["acc"], (n, _RA["knots"], 3)), 2)
    keep = _clear_mask(c, r)
    ra = RandomAccelerationSpheres(c[keep], v[keep], r[keep], a[keep], _RA["knot_dt_s"],
                                   **_group_box(_RA["x"]))
    return cv, ra


def _forest(seed: int) -> Cylinders:
    rng = _rng(seed, _STREAM_FOREST)
    n = _count(_FOREST["density"], _FOREST["x"])
    xy: list[tuple[float, float]] = []
    rr: list[float] = []
    for _ in range(n):
        for _try in range(_FOREST["tries"]):
            p = (rng.uniform(*_FOREST["x"]), rng.uniform(*_Y_RANGE_M))
            r = rng.uniform(*_FOREST["radius"])
            if not xy:
                break
            d = np.hypot(np.array(xy)[:, 0] - p[0], np.array(xy)[:, 1] - p[1]) - np.array(rr) - r
            if d.min() >= _FOREST["gap_m"]:
                break
        else:
            continue  # no room found for this trunk: the forest is simply one trunk sparser
        xy.append(p)
        rr.append(r)
    c = np.array(xy).reshape(-1, 2)
    r = np.array(rr)
    h = rng.uniform(*_FOREST["height"], len(r))
    # A trunk spans altitude 0..h ⊇ both boxes' altitude range, so the test is in xy only.
    probe = np.column_stack([c, np.full(len(r), -2.5)])
    keep = _clear_mask(probe, r)
    return Cylinders(c[keep], r[keep], h[keep])


def generate_scene(kind: str, seed: int) -> Scene:
    """The scene for ``(kind, seed)``; identical on every machine for the same numpy major."""
    if kind not in KINDS:
        raise ValueError(f"unknown scene kind {kind!r}; expected one of {', '.join(KINDS)}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"scene seed must be an integer >= 0, got {seed!r}")
    seed = int(seed)
    if kind == "forest":
        return Scene(kind=kind, seed=seed, course=CourseBox(), cylinders=_forest(seed))
    static = _static_spheres(seed)
    if kind == "static":
        return Scene(kind=kind, seed=seed, course=CourseBox(), static=static)
    cv, ra = _dynamic(seed)
    return Scene(kind=kind, seed=seed, course=CourseBox(), static=static,
                 constant_velocity=cv, random_acceleration=ra)


def seeds_for_split(split: str, count: int, first: int = 0) -> range:
    """``count`` consecutive seeds of ``split`` starting at its ``first``-th seed."""
    if split not in SPLITS:
        raise ValueError(f"unknown seed split {split!r}; expected one of {', '.join(SPLITS)}")
    full = SPLITS[split]
    if count < 0 or first < 0 or first + count > len(full):
        raise ValueError(f"split {split!r} has {len(full)} seeds; cannot take {count} from index {first}")
    return full[first:first + count]


def split_of_seed(seed: int) -> str:
    for name, r in SPLITS.items():
        if seed in r:
            return name
    raise ValueError(f"seed {seed} is outside every split ({', '.join(f'{k} {v.start}..{v.stop - 1}' for k, v in SPLITS.items())})")


_SPEC = re.compile(r"^(?P<kind>[a-z]+):(?P<seed>[0-9]+)$")


def scene_from_spec(spec: str) -> Scene:
    """``"static:17"``, ``"forest:3"``, ``"mixed:2000001"`` or a path to a scene JSON file."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError("scene spec is empty; expected KIND:SEED (e.g. static:17) or a .json path")
    spec = spec.strip()
    m = _SPEC.match(spec)
    if m:
        return generate_scene(m["kind"], int(m["seed"]))
    if spec.endswith(".json") or os.sep in spec or Path(spec).exists():
        return load_scene(spec)
    raise ValueError(f"bad scene spec {spec!r}: expected KIND:SEED with KIND in "
                     f"{', '.join(KINDS)} and SEED an integer >= 0, or a path to a .json scene file")
