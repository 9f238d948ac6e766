"""Scene files: plain UTF-8 JSON, ``schema_version`` 1 (documented in sitl/world/README.md).

Round trip is exact: floats are written with Python's shortest round-tripping ``repr`` and read
back to the same float64 bits. Saving is atomic: the document goes to a temporary file in the
target directory, is fsync'ed, then ``os.replace``d over the target, so an existing file is
either the old or the new scene, never a torn mix. Loading validates every field and raises
:class:`SceneFileError` naming the file and the field path, e.g.
``scene file x.json: static.spheres[3].radius_m must be > 0``.
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from sitl.world.scene import (
    ConstantVelocitySpheres,
    CourseBox,
    Cylinders,
    RandomAccelerationSpheres,
    Scene,
    StaticSpheres,
)

__all__ = ["SCHEMA_VERSION", "SceneFileError", "save_scene", "load_scene", "scene_to_json",
           "scene_from_json"]

SCHEMA_VERSION = 1


class SceneFileError(ValueError):
    """A scene file that cannot be read or does not follow the schema."""


def _v(a: np.ndarray) -> list[float]:
    return [float(x) for x in a]


def scene_to_dict(scene: Scene) -> dict[str, Any]:
    c = scene.course
    cv, ra = scene.constant_velocity, scene.random_acceleration
    return {
        "schema_version": SCHEMA_VERSION,
        "kind": scene.kind,
        "seed": scene.seed,
        "course": {k: float(getattr(c, k)) for k in CourseBox.__dataclass_fields__},
        "static": {"spheres": [
            {"center_ned_m": _v(p), "radius_m": float(r)}
            for p, r in zip(scene.static.centers_ned_m, scene.static.radii_m)
        ]},
        "constant_velocity": {
            "box_min_ned_m": _v(cv.box_min_ned_m), "box_max_ned_m": _v(cv.box_max_ned_m),
            "spheres": [
                {"center_ned_m": _v(p), "vel_ned_m_s": _v(v), "radius_m": float(r)}
                for p, v, r in zip(cv.centers0_ned_m, cv.vel_ned_m_s, cv.radii_m)
            ],
        },
        "random_acceleration": {
            "knot_dt_s": float(ra.knot_dt_s), "knot_count": int(ra.acc_ned_m_s2.shape[1]),
            "box_min_ned_m": _v(ra.box_min_ned_m), "box_max_ned_m": _v(ra.box_max_ned_m),
            "spheres": [
                {"center_ned_m": _v(p), "vel_ned_m_s": _v(v), "radius_m": float(r),
                 "acc_ned_m_s2": [_v(a) for a in acc]}
                for p, v, r, acc in zip(ra.centers0_ned_m, ra.vel0_ned_m_s, ra.radii_m, ra.acc_ned_m_s2)
            ],
        },
        "cylinders": [
            {"center_xy_m": _v(p), "radius_m": float(r), "height_m": float(h)}
            for p, r, h in zip(scene.cylinders.centers_xy_m, scene.cylinders.radii_m,
                               scene.cylinders.heights_m)
        ],
    }


def scene_to_json(scene: Scene) -> str:
    return json.dumps(scene_to_dict(scene), allow_nan=False, separators=(",", ":"))


def save_scene(scene: Scene, path: str | os.PathLike[str]) -> None:
    path = Path(path)
    text = scene_to_json(scene)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: str, what: str) -> SceneFileError:
        return SceneFileError(f"scene file {self.source}: {where} {what}")

    def get(self, obj: Any, key: str, where: str) -> Any:
        if not isinstance(obj, dict):
            raise self.fail(where or "document", "must be a JSON object")
        if key not in obj:
            raise self.fail(f"{where}.{key}" if where else key, "is missing")
        return obj[key]

    def num(self, x: Any, where: str, *, positive: bool = False, nonneg: bool = False) -> float:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise self.fail(where, "must be a finite number")
        if positive and not x > 0:
            raise self.fail(where, "must be > 0")
        if nonneg and not x >= 0:
            raise self.fail(where, "must be >= 0")
        return float(x)

    def vec(self, x: Any, n: int, where: str) -> list[float]:
        if not isinstance(x, list) or len(x) != n:
            raise self.fail(where, f"must be a list of {n} numbers")
        return [self.num(e, f"{where}[{i}]") for i, e in enumerate(x)]

    def items(self, x: Any, where: str) -> list[Any]:
        if not isinstance(x, list):
            raise self.fail(where, "must be a list")
        return x


def scene_from_dict(doc: Any, source: str = "<scene>") -> Scene:
    rd = _Reader(source)
    version = rd.get(doc, "schema_version", "")
    if version != SCHEMA_VERSION:
        raise rd.fail("schema_version", f"is {version!r}; this reader understands {SCHEMA_VERSION}")
    kind = rd.get(doc, "kind", "")
    if not isinstance(kind, str) or not kind:
        raise rd.fail("kind", "must be a non-empty string")
    seed = rd.get(doc, "seed", "")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise rd.fail("seed", "must be null or an integer >= 0")
    cdoc = rd.get(doc, "course", "")
    course_kw = {k: rd.num(rd.get(cdoc, k, "course"), f"course.{k}") for k in CourseBox.__dataclass_fields__}
    try:
        course = CourseBox(**course_kw)
    except ValueError as e:
        raise rd.fail("course", str(e)) from None

    def spheres(group: str, extra: tuple[str, ...]) -> dict[str, list[Any]]:
        cols: dict[str, list[Any]] = {"center_ned_m": [], "radius_m": [], **{k: [] for k in extra}}
        g = rd.get(doc, group, "")
        for i, s in enumerate(rd.items(rd.get(g, "spheres", group), f"{group}.spheres")):
            w = f"{group}.spheres[{i}]"
            cols["center_ned_m"].append(rd.vec(rd.get(s, "center_ned_m", w), 3, f"{w}.center_ned_m"))
            cols["radius_m"].append(rd.num(rd.get(s, "radius_m", w), f"{w}.radius_m", positive=True))
            for k in extra:
                if k == "acc_ned_m_s2":
                    rows = rd.items(rd.get(s, k, w), f"{w}.{k}")
                    if len(rows) != knot_count:
                        raise rd.fail(f"{w}.{k}", f"must have knot_count = {knot_count} rows, has {len(rows)}")
                    cols[k].append([rd.vec(r, 3, f"{w}.{k}[{j}]") for j, r in enumerate(rows)])
                else:
                    cols[k].append(rd.vec(rd.get(s, k, w), 3, f"{w}.{k}"))
        return cols

    def box(group: str) -> dict[str, list[float]]:
        g = rd.get(doc, group, "")
        lo = rd.vec(rd.get(g, "box_min_ned_m", group), 3, f"{group}.box_min_ned_m")
        hi = rd.vec(rd.get(g, "box_max_ned_m", group), 3, f"{group}.box_max_ned_m")
        if any(h <= l for l, h in zip(lo, hi)):
            raise rd.fail(f"{group}.box_max_ned_m", "must exceed box_min_ned_m on every axis")
        return {"box_min_ned_m": lo, "box_max_ned_m": hi}

    st = spheres("static", ())
    cv = spheres("constant_velocity", ("vel_ned_m_s",))
    ra_doc = rd.get(doc, "random_acceleration", "")
    knot_dt_s = rd.num(rd.get(ra_doc, "knot_dt_s", "random_acceleration"),
                       "random_acceleration.knot_dt_s", positive=True)
    knot_count = rd.get(ra_doc, "knot_count", "random_acceleration")
    if isinstance(knot_count, bool) or not isinstance(knot_count, int) or knot_count < 1:
        raise rd.fail("random_acceleration.knot_count", "must be an integer >= 1")
    ra = spheres("random_acceleration", ("vel_ned_m_s", "acc_ned_m_s2"))
    cy: dict[str, list[Any]] = {"c": [], "r": [], "h": []}
    for i, c in enumerate(rd.items(rd.get(doc, "cylinders", ""), "cylinders")):
        w = f"cylinders[{i}]"
        cy["c"].append(rd.vec(rd.get(c, "center_xy_m", w), 2, f"{w}.center_xy_m"))
        cy["r"].append(rd.num(rd.get(c, "radius_m", w), f"{w}.radius_m", positive=True))
        cy["h"].append(rd.num(rd.get(c, "height_m", w), f"{w}.height_m", positive=True))
    n_ra = len(ra["radius_m"])
    try:
        return Scene(
            kind=kind, seed=seed, course=course,
            static=StaticSpheres(np.array(st["center_ned_m"]), np.array(st["radius_m"])),
            constant_velocity=ConstantVelocitySpheres(
                np.array(cv["center_ned_m"]), np.array(cv["vel_ned_m_s"]), np.array(cv["radius_m"]),
                **box("constant_velocity")),
            random_acceleration=RandomAccelerationSpheres(
                np.array(ra["center_ned_m"]), np.array(ra["vel_ned_m_s"]), np.array(ra["radius_m"]),
                np.array(ra["acc_ned_m_s2"]).reshape(n_ra, knot_count, 3), knot_dt_s,
                **box("random_acceleration")),
            cylinders=Cylinders(np.array(cy["c"]), np.array(cy["r"]), np.array(cy["h"])),
        )
    except ValueError as e:  # anything the per-field checks above did not already name
        raise SceneFileError(f"scene file {source}: {e}") from None


def scene_from_json(text: str | bytes, source: str = "<scene>") -> Scene:
    try:
        doc = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SceneFileError(f"scene file {source}: not valid JSON ({e})") from None
    return scene_from_dict(doc, source)


def load_scene(path: str | os.PathLike[str]) -> Scene:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise SceneFileError(f"scene file {path}: cannot be read ({e.strerror})") from None
    return scene_from_json(data, str(path))
