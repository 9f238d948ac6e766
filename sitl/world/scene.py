"""The scene: obstacles of the DodgeDrone-style course, as vectorised numpy groups.

Frame (DESIGN.md): world local NED, origin on the ground under home, x north = course
direction, altitude = -z. The ground is the plane z = 0. The course box is
x ∈ [-5, 65] m, y ∈ [-10, 10] m, altitude ∈ [0, 10] m, with the goal at x = 60 m.

Each obstacle group is one frozen dataclass of numpy arrays (never one Python object per
obstacle: a planner and the renderer query hundreds of obstacles at 30+ Hz). Arrays are
float64, C-contiguous and read-only. Obstacle order is fixed: static spheres, then the
constant-velocity group, then the random-acceleration group; the renderer uses that index for
its per-object texture. Motion is documented in :mod:`sitl.world.dynamics`; the file format in
:mod:`sitl.world.scene_file` and README.md.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sitl.world.dynamics import fold_into_box, knot_states, random_acceleration_centers
from sitl.world.queries import clearance_to_obstacles

__all__ = [
    "CourseBox",
    "StaticSpheres",
    "ConstantVelocitySpheres",
    "RandomAccelerationSpheres",
    "Cylinders",
    "ObstacleSnapshot",
    "Scene",
    "save_scene",
    "load_scene",
    "scene_to_json",
    "scene_from_json",
]


def _arr(value: Any, shape_tail: tuple[int, ...], name: str) -> np.ndarray:
    a = np.ascontiguousarray(np.asarray(value, dtype=np.float64))
    if a.size == 0:
        a = a.reshape((0,) + shape_tail)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        raise ValueError(f"{name} must have shape (N, {', '.join(map(str, shape_tail))}), got {a.shape}"
                         if shape_tail else f"{name} must have shape (N,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    a.setflags(write=False)
    return a


def _vec3(value: Any, name: str) -> np.ndarray:
    a = np.array(value, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers")
    a.setflags(write=False)
    return a


def _check_radii(r: np.ndarray, n: int, name: str) -> None:
    if r.shape[0] != n:
        raise ValueError(f"{name}.radii_m has {r.shape[0]} entries, expected {n}")
    if np.any(r <= 0):
        raise ValueError(f"{name}.radii_m must be > 0 (index {int(np.argmax(r <= 0))})")


class _ArrayEq:
    """Bit-exact equality over dataclass fields that may be arrays."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            if not f.compare:
                continue
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray):
                if a.shape != b.shape or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class CourseBox:
    """The flight box and goal (DodgeDrone ``evaluation_config.yaml``), metres."""

    x_min_m: float = -5.0
    x_max_m: float = 65.0
    y_min_m: float = -10.0
    y_max_m: float = 10.0
    alt_min_m: float = 0.0
    alt_max_m: float = 10.0
    goal_x_m: float = 60.0

    def __post_init__(self) -> None:
        for lo, hi in (("x_min_m", "x_max_m"), ("y_min_m", "y_max_m"), ("alt_min_m", "alt_max_m")):
            if not getattr(self, lo) < getattr(self, hi):
                raise ValueError(f"course box: {lo} must be < {hi}")

    def contains(self, pos_ned_m) -> bool:
        """Whether a NED position lies in the box (the out-of-bounds rule of a flight)."""
        x, y, alt = pos_ned_m[0], pos_ned_m[1], -pos_ned_m[2]
        return (self.x_min_m <= x <= self.x_max_m and self.y_min_m <= y <= self.y_max_m
                and self.alt_min_m <= alt <= self.alt_max_m)

    @property
    def min_ned_m(self) -> np.ndarray:
        return np.array([self.x_min_m, self.y_min_m, -self.alt_max_m])

    @property
    def max_ned_m(self) -> np.ndarray:
        return np.array([self.x_max_m, self.y_max_m, -self.alt_min_m])


@dataclass(frozen=True, eq=False)
class StaticSpheres(_ArrayEq):
    centers_ned_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3)
    radii_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,)

    def __post_init__(self) -> None:
        object.__setattr__(self, "centers_ned_m", _arr(self.centers_ned_m, (3,), "static.centers_ned_m"))
        object.__setattr__(self, "radii_m", _arr(self.radii_m, (), "static.radii_m"))
        _check_radii(self.radii_m, len(self.centers_ned_m), "static")


@dataclass(frozen=True, eq=False)
class ConstantVelocitySpheres(_ArrayEq):
    """``center(t) = fold(centers0 + vel t)`` inside ``[box_min, box_max]`` (NED, per axis)."""

    centers0_ned_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3) at t=0
    vel_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3)
    radii_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,)
    box_min_ned_m: np.ndarray = field(default_factory=lambda: CourseBox().min_ned_m)
    box_max_ned_m: np.ndarray = field(default_factory=lambda: CourseBox().max_ned_m)

    def __post_init__(self) -> None:
        name = "constant_velocity"
        object.__setattr__(self, "centers0_ned_m", _arr(self.centers0_ned_m, (3,), f"{name}.centers0_ned_m"))
        object.__setattr__(self, "vel_ned_m_s", _arr(self.vel_ned_m_s, (3,), f"{name}.vel_ned_m_s"))
        object.__setattr__(self, "radii_m", _arr(self.radii_m, (), f"{name}.radii_m"))
        object.__setattr__(self, "box_min_ned_m", _vec3(self.box_min_ned_m, f"{name}.box_min_ned_m"))
        object.__setattr__(self, "box_max_ned_m", _vec3(self.box_max_ned_m, f"{name}.box_max_ned_m"))
        n = len(self.centers0_ned_m)
        _check_radii(self.radii_m, n, name)
        if len(self.vel_ned_m_s) != n:
            raise ValueError(f"{name}.vel_ned_m_s has {len(self.vel_ned_m_s)} rows, expected {n}")
        if np.any(self.box_max_ned_m <= self.box_min_ned_m):
            raise ValueError(f"{name}: box_max_ned_m must exceed box_min_ned_m on every axis")

    def centers_at(self, t_s: float | np.ndarray) -> np.ndarray:
        """(N, 3) at ``t_s``; (T, N, 3) for an array of times (T,)."""
        t = t_s if np.ndim(t_s) == 0 else np.asarray(t_s, dtype=np.float64).reshape(-1, 1, 1)
        return fold_into_box(self.centers0_ned_m + self.vel_ned_m_s * t, self.box_min_ned_m, self.box_max_ned_m)


@dataclass(frozen=True, eq=False)
class RandomAccelerationSpheres(_ArrayEq):
    """Stored piecewise-constant accelerations, integrated exactly (see sitl.world.dynamics)."""

    centers0_ned_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3)
    vel0_ned_m_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3)
    radii_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (N,)
    acc_ned_m_s2: np.ndarray = field(default_factory=lambda: np.zeros((0, 1, 3)))  # (N, K, 3)
    knot_dt_s: float = 0.05
    box_min_ned_m: np.ndarray = field(default_factory=lambda: CourseBox().min_ned_m)
    box_max_ned_m: np.ndarray = field(default_factory=lambda: CourseBox().max_ned_m)
    _knot_p: np.ndarray = field(init=False, repr=False, compare=False)
    _knot_v: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        name = "random_acceleration"
        object.__setattr__(self, "centers0_ned_m", _arr(self.centers0_ned_m, (3,), f"{name}.centers0_ned_m"))
        object.__setattr__(self, "vel0_ned_m_s", _arr(self.vel0_ned_m_s, (3,), f"{name}.vel0_ned_m_s"))
        object.__setattr__(self, "radii_m", _arr(self.radii_m, (), f"{name}.radii_m"))
        object.__setattr__(self, "box_min_ned_m", _vec3(self.box_min_ned_m, f"{name}.box_min_ned_m"))
        object.__setattr__(self, "box_max_ned_m", _vec3(self.box_max_ned_m, f"{name}.box_max_ned_m"))
        n = len(self.centers0_ned_m)
        acc = np.ascontiguousarray(np.asarray(self.acc_ned_m_s2, dtype=np.float64))
        if n == 0 and acc.size == 0:
            acc = acc.reshape(0, max(acc.shape[1] if acc.ndim == 3 else 1, 1), 3)
        if acc.ndim != 3 or acc.shape[0] != n or acc.shape[1] < 1 or acc.shape[2] != 3:
            raise ValueError(f"{name}.acc_ned_m_s2 must have shape ({n}, K >= 1, 3), got {acc.shape}")
        if not np.all(np.isfinite(acc)):
            raise ValueError(f"{name}.acc_ned_m_s2 must be finite")
        acc.setflags(write=False)
        object.__setattr__(self, "acc_ned_m_s2", acc)
        _check_radii(self.radii_m, n, name)
        if len(self.vel0_ned_m_s) != n:
            raise ValueError(f"{name}.vel0_ned_m_s has {len(self.vel0_ned_m_s)} rows, expected {n}")
        if not (np.isfinite(self.knot_dt_s) and self.knot_dt_s > 0):
            raise ValueError(f"{name}.knot_dt_s must be > 0, got {self.knot_dt_s}")
        if np.any(self.box_max_ned_m <= self.box_min_ned_m):
            raise ValueError(f"{name}: box_max_ned_m must exceed box_min_ned_m on every axis")
        p, v = knot_states(self.centers0_ned_m, self.vel0_ned_m_s, acc, self.knot_dt_s)
        object.__setattr__(self, "_knot_p", p)
        object.__setattr__(self, "_knot_v", v)

    @property
    def horizon_s(self) -> float:
        """After this, time ping-pongs back along the stored trajectory."""
        return self.acc_ned_m_s2.shape[1] * self.knot_dt_s

    def centers_at(self, t_s: float | np.ndarray) -> np.ndarray:
        """(N, 3) at ``t_s``; (T, N, 3) for an array of times (T,)."""
        return random_acceleration_centers(
            self._knot_p, self._knot_v, self.acc_ned_m_s2, self.knot_dt_s, t_s,
            self.box_min_ned_m, self.box_max_ned_m,
        )


@dataclass(frozen=True, eq=False)
class Cylinders(_ArrayEq):
    """Vertical trunks: solid cylinders from the ground (altitude 0) up to ``heights_m``."""

    centers_xy_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (M, 2) north, east
    radii_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (M,)
    heights_m: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (M,) top altitude

    def __post_init__(self) -> None:
        object.__setattr__(self, "centers_xy_m", _arr(self.centers_xy_m, (2,), "cylinders.centers_xy_m"))
        object.__setattr__(self, "radii_m", _arr(self.radii_m, (), "cylinders.radii_m"))
        object.__setattr__(self, "heights_m", _arr(self.heights_m, (), "cylinders.heights_m"))
        m = len(self.centers_xy_m)
        _check_radii(self.radii_m, m, "cylinders")
        if len(self.heights_m) != m or np.any(self.heights_m <= 0):
            raise ValueError(f"cylinders.heights_m must have {m} entries, all > 0")


@dataclass(frozen=True)
class ObstacleSnapshot:
    """Every obstacle at one instant. Spheres: static, constant-velocity, random-acceleration."""

    sphere_centers_ned_m: np.ndarray  # (N, 3)
    sphere_radii_m: np.ndarray  # (N,)
    cylinder_centers_xy_m: np.ndarray  # (M, 2)
    cylinder_radii_m: np.ndarray  # (M,)
    cylinder_heights_m: np.ndarray  # (M,)


@dataclass(frozen=True, eq=False)
class Scene(_ArrayEq):
    """A whole course. ``seed`` is None for a hand-made scene."""

    kind: str
    seed: int | None = None
    course: CourseBox = field(default_factory=CourseBox)
    static: StaticSpheres = field(default_factory=StaticSpheres)
    constant_velocity: ConstantVelocitySpheres = field(default_factory=ConstantVelocitySpheres)
    random_acceleration: RandomAccelerationSpheres = field(default_factory=RandomAccelerationSpheres)
    cylinders: Cylinders = field(default_factory=Cylinders)
    _static_snapshot: ObstacleSnapshot = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or not self.kind:
            raise ValueError("scene kind must be a non-empty string")
        radii = np.concatenate(
            [self.static.radii_m, self.constant_velocity.radii_m, self.random_acceleration.radii_m]
        )
        snap = ObstacleSnapshot(
            np.concatenate([self.static.centers_ned_m, self.constant_velocity.centers0_ned_m,
                            self.random_acceleration.centers0_ned_m]),
            radii, self.cylinders.centers_xy_m, self.cylinders.radii_m, self.cylinders.heights_m,
        )
        object.__setattr__(self, "_static_snapshot", snap)

    @property
    def has_dynamic(self) -> bool:
        return len(self.constant_velocity.radii_m) + len(self.random_acceleration.radii_m) > 0

    @property
    def n_spheres(self) -> int:
        return len(self._static_snapshot.sphere_radii_m)

    def obstacles_at(self, t_s: float) -> ObstacleSnapshot:
        """All obstacles at simulated time ``t_s`` (a pure function of ``t_s``)."""
        snap = self._static_snapshot
        if not self.has_dynamic:
            return snap
        centers = np.concatenate([
            self.static.centers_ned_m,
            self.constant_velocity.centers_at(t_s),
            self.random_acceleration.centers_at(t_s),
        ])
        return dataclasses.replace(snap, sphere_centers_ned_m=centers)

    def dynamic_centers_at(self, t_s: np.ndarray) -> np.ndarray:
        """Centres (T, N_dyn, 3) of the moving spheres (constant-velocity, then random-acceleration:
        the order of ``obstacles_at``) at each of the times ``t_s`` (T,), in one call; each row is
        bit-identical to ``obstacles_at(t).sphere_centers_ned_m[n_static:]``."""
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        return np.concatenate([self.constant_velocity.centers_at(t), self.random_acceleration.centers_at(t)], axis=1)

    def clearance_many(
        self, pos_ned_m: np.ndarray, t_s: float, vehicle_radius_m: float,
        *, include_bounds: bool = True, include_ground: bool = True,
    ) -> np.ndarray:
        """Signed clearance (P,) of vehicle spheres at ``pos_ned_m`` (P, 3): min over obstacles,
        ground (z = 0) and, if ``include_bounds``, the course-box faces, minus the vehicle radius.
        Negative = penetration. +inf when nothing is included and there are no obstacles."""
        return clearance_to_obstacles(
            self.obstacles_at(t_s), self.course, pos_ned_m, vehicle_radius_m,
            include_bounds=include_bounds, include_ground=include_ground,
        )

    def clearance(self, pos_ned_m: Any, t_s: float, vehicle_radius_m: float, **kw: bool) -> float:
        """Scalar version of :meth:`clearance_many` for one position (3,)."""
        p = np.asarray(pos_ned_m, dtype=np.float64).reshape(1, 3)
        return float(self.clearance_many(p, t_s, vehicle_radius_m, **kw)[0])

    def collides(self, pos_ned_m: Any, t_s: float, vehicle_radius_m: float, **kw: bool) -> bool:
        """True when the vehicle sphere touches or penetrates anything (clearance < 0)."""
        return self.clearance(pos_ned_m, t_s, vehicle_radius_m, **kw) < 0.0

    def collides_many(self, pos_ned_m: np.ndarray, t_s: float, vehicle_radius_m: float,
                      **kw: bool) -> np.ndarray:
        return self.clearance_many(pos_ned_m, t_s, vehicle_radius_m, **kw) < 0.0


# The file format lives in sitl.world.scene_file; these thin wrappers keep the documented entry
# points ("the document sitl.world.scene saves and loads", sitl/msgs.py) without an import cycle.
def save_scene(scene: Scene, path: Any) -> None:
    """Write ``scene`` to ``path`` as JSON, atomically (temp file + os.replace)."""
    from sitl.world import scene_file

    scene_file.save_scene(scene, path)


def load_scene(path: Any) -> Scene:
    """Read a scene file; a bad file raises ``SceneFileError`` naming the field."""
    from sitl.world import scene_file

    return scene_file.load_scene(path)


def scene_to_json(scene: Scene) -> str:
    from sitl.world import scene_file

    return scene_file.scene_to_json(scene)


def scene_from_json(text: str | bytes, source: str = "<scene>") -> Scene:
    from sitl.world import scene_file

    return scene_file.scene_from_json(text, source)
