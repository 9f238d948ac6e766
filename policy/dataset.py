"""Imitation dataset: one shard per expert flight, NumPy ``.npy`` files, a JSON manifest.

Layout (``schema_version`` 1)::

    DATASET/manifest.json          {"schema_version": 1, "image_size_px": S, "k_obstacles": K,
                                    "state_dim": 10, "camera": {"width_px", "height_px", "vfov_deg",
                                    "hfov_deg"}, "shards": [{"name", "n", "scene", "split",
                                    "speed_m_s", "policy", "outcome", "files": {name: sha256}}]}
    DATASET/<name>/depth.npy       (N, S, S) float16   network depth, normalised to [0, 1]
    DATASET/<name>/bem.npy         (N, S, S) uint8     network BEM in {0, 1}
    DATASET/<name>/state.npy       (N, 10)   float32   policy.features.state_features (shards from
                                                       before session 6 have 9 columns; load_shards
                                                       appends column 9, course y / 10 m, from meta)
    DATASET/<name>/label.npy       (N, 2)    float32   expert unit xy velocity (NED)
    DATASET/<name>/obstacles.npy   (N, K, 5) float32   K nearest obstacles relative to the vehicle:
                                                       dx, dy, dz (NED m), radius m, kind (0 sphere,
                                                       1 vertical cylinder: dz unused); padded with
                                                       radius 0 at 1 km
    DATASET/<name>/meta.npy        (N, 4)    float32   t_s, x_m, y_m, v_set_m_s
    DATASET/<name>/cand.npy        (N, C, J) float32   optional (session 26): the labeller's clearance (m,
                                                       after the vehicle radius) of each of its C candidate
                                                       paths over each of their J pieces
                                                       (policy.experts.common.Evaluation.piece_clearance_m),
                                                       the target of the student's ``head="clearance"``;
                                                       listed in the shard's "files" only where recorded

The images are stored single-channel at the training resolution; ``network_input`` repeats
them to three channels (``expand``). A shard is written into a temporary folder and renamed,
then the manifest is rewritten atomically: an interrupted collection leaves either a complete
shard or none, and resumes from the manifest. On load every file is checked against its
SHA-256; a corrupt or missing shard is reported and skipped, never used.

``camera`` (session 31, ``policy.camera_contract``) is the native camera the frames were rendered
by, before the resize to S x S, which keeps no trace of its field of view. One dataset holds one
camera: appending with another is refused. Training carries it into the checkpoints, and export
into the model's contract, where the runtime checks frames by it. A manifest from before session
31 names none; its frames came from ``LEGACY_CAMERA`` (the only camera ``tools/collect`` used),
which is what such a manifest reads as and writes on its next save. The field is optional to a
reader, so ``schema_version`` stays 1 (the rule below).

Why ``schema_version`` stayed 1 when the state grew from 9 to 10 columns (session 6; decided
in session 8): the version describes the manifest, and one dataset holds shards of both widths
(``tools/collect`` appends to it). Each ``state.npy`` states its own width, which
``load_shards`` reads, so a shard-level difference needs no manifest-level version. A change
that a shard's own arrays cannot tell apart (a new meaning for an existing column) would bump it.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from policy.camera_contract import LEGACY_CAMERA, camera_record, camera_text
from policy.features import COURSE_HALF_WIDTH_M, STATE_DIM

__all__ = ["SCHEMA_VERSION", "ShardWriter", "Manifest", "load_manifest", "load_shards", "DatasetError", "FILES", "OPTIONAL_FILES"]

SCHEMA_VERSION = 1
FILES = ("depth", "bem", "state", "label", "obstacles", "meta")
OPTIONAL_FILES = ("cand",)  # written when every sample of the flight has one; loaded where the shard lists it
log = logging.getLogger("policy.dataset")


class DatasetError(ValueError):
    pass


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


@dataclass
class Manifest:
    root: Path
    image_size_px: int
    k_obstacles: int
    shards: list[dict]
    camera: dict = field(default_factory=lambda: camera_record(LEGACY_CAMERA))

    def names(self) -> set[str]:
        return {s["name"] for s in self.shards}

    def commit(self, name: str, folder: Path, n: int, files: dict[str, str], info: dict) -> None:
        """Move a written shard folder into the dataset, then record it (atomic manifest write)."""
        if name in self.names():
            raise DatasetError(f"shard {name} already in the manifest")
        final = self.root / name
        shutil.rmtree(final, ignore_errors=True)
        os.replace(folder, final)
        self.shards.append({"name": name, "n": n, **info, "files": files})
        self.save()

    def save(self) -> None:
        doc = {"schema_version": SCHEMA_VERSION, "image_size_px": self.image_size_px, "k_obstacles": self.k_obstacles,
               "state_dim": STATE_DIM, "camera": self.camera, "shards": self.shards}
        tmp = self.root / "manifest.json.tmp"
        tmp.write_text(json.dumps(doc, indent=1))
        os.replace(tmp, self.root / "manifest.json")


def load_manifest(root: Path, image_size_px: int | None = None, k_obstacles: int | None = None, create: bool = False,
                  camera: object | None = None) -> Manifest:
    """The dataset at ``root`` (a new, empty one with ``create``). ``image_size_px`` and
    ``camera`` (a ``policy.camera_contract`` record or a ``perception.camera.CameraConfig``), when
    given, must be the dataset's: a :class:`DatasetError` says which differs."""
    root = Path(root)
    path = root / "manifest.json"
    asked = None
    if camera is not None:
        try:
            asked = camera_record(camera)
        except ValueError as e:
            raise DatasetError(f"bad camera: {e}") from None
    if not path.exists():
        if not create:
            raise DatasetError(f"{root}: no manifest.json (not a dataset folder)")
        root.mkdir(parents=True, exist_ok=True)
        m = Manifest(root, int(image_size_px), int(k_obstacles), [], asked or camera_record(LEGACY_CAMERA))
        m.save()
        return m
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from None
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise DatasetError(f"{path}: schema_version {doc.get('schema_version')!r}, expected {SCHEMA_VERSION}")
    try:
        cam = camera_record(doc.get("camera", LEGACY_CAMERA))
    except ValueError as e:
        raise DatasetError(f"{path}: bad camera: {e}") from None
    m = Manifest(root, int(doc["image_size_px"]), int(doc["k_obstacles"]), list(doc["shards"]), cam)
    if image_size_px is not None and m.image_size_px != image_size_px:
        raise DatasetError(f"{root}: dataset is at {m.image_size_px} px, asked for {image_size_px} px")
    if asked is not None and asked != cam:
        raise DatasetError(f"{root}: the dataset's frames come from a {camera_text(cam)} camera, asked for "
                           f"{camera_text(asked)}; one dataset holds one camera (collect into a new folder)")
    return m


class ShardWriter:
    """Accumulate one flight's samples and write them to a folder (a worker process may do this);
    :meth:`Manifest.commit` then moves the folder into the dataset and records it."""

    def __init__(self, image_size_px: int, k_obstacles: int) -> None:
        self.size, self.k = image_size_px, k_obstacles
        self.rows: dict[str, list[np.ndarray]] = {k: [] for k in FILES + OPTIONAL_FILES}

    def add(self, depth: np.ndarray, bem: np.ndarray, state: np.ndarray, label: np.ndarray,
            obstacles: np.ndarray, meta: np.ndarray, cand: np.ndarray | None = None) -> None:
        s, k = self.size, self.k
        if depth.shape != (s, s) or bem.shape != (s, s):
            raise DatasetError(f"images must be ({s}, {s}), got depth {depth.shape}, bem {bem.shape}")
        if obstacles.shape != (k, 5):
            raise DatasetError(f"obstacles must be ({k}, 5), got {obstacles.shape}")
        if state.shape != (STATE_DIM,):
            raise DatasetError(f"state must be ({STATE_DIM},) (policy.features.state_features), got {state.shape}")
        if len(self) and (cand is not None) != bool(self.rows["cand"]):
            raise DatasetError("cand (candidate clearances) must be given for every sample of a flight or for none")
        if cand is not None:
            if cand.ndim != 2 or (self.rows["cand"] and cand.shape != self.rows["cand"][0].shape):
                raise DatasetError(f"cand must be (C, J), the same for every sample, got {cand.shape}")
            self.rows["cand"].append(cand.astype(np.float32))
        self.rows["depth"].append(depth.astype(np.float16))
        self.rows["bem"].append((bem != 0).astype(np.uint8))
        self.rows["state"].append(state.astype(np.float32))
        self.rows["label"].append(label.astype(np.float32))
        self.rows["obstacles"].append(obstacles.astype(np.float32))
        self.rows["meta"].append(meta.astype(np.float32))

    def __len__(self) -> int:
        return len(self.rows["label"])

    def write(self, folder: Path) -> dict[str, str]:
        """Write every array to ``folder`` (replaced if it exists); returns {file: sha256}."""
        folder = Path(folder)
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir(parents=True)
        shapes = {"depth": (0, self.size, self.size), "bem": (0, self.size, self.size), "state": (0, STATE_DIM),
                  "label": (0, 2), "obstacles": (0, self.k, 5), "meta": (0, 4)}
        files = {}
        for key in FILES + tuple(k for k in OPTIONAL_FILES if self.rows[k]):
            arr = np.stack(self.rows[key]) if self.rows[key] else np.zeros(shapes[key], np.float32)
            np.save(folder / f"{key}.npy", arr)
            files[key] = _sha256(folder / f"{key}.npy")
        return files


def load_shards(manifest: Manifest, names: list[str] | None = None, verify: bool = True) -> dict[str, dict[str, np.ndarray]]:
    """Memory-map the shards; corrupt or missing ones are logged and skipped."""
    out = {}
    for shard in manifest.shards:
        if names is not None and shard["name"] not in names:
            continue
        folder = manifest.root / shard["name"]
        try:
            arrays = {}
            for key in FILES + tuple(k for k in OPTIONAL_FILES if k in shard["files"]):
                path = folder / f"{key}.npy"
                if not path.exists():
                    raise DatasetError(f"missing {path.name}")
                if verify and _sha256(path) != shard["files"][key]:
                    raise DatasetError(f"{path.name} does not match its SHA-256 in the manifest")
                arrays[key] = np.load(path, mmap_mode="r")
                if len(arrays[key]) != shard["n"]:
                    raise DatasetError(f"{path.name} has {len(arrays[key])} rows, manifest says {shard['n']}")
        except (DatasetError, ValueError, OSError) as e:
            log.error("skipping corrupt shard %s: %s", shard["name"], e)
            continue
        if arrays["state"].ndim == 2 and arrays["state"].shape[1] == 9 and STATE_DIM == 10:
            y = arrays["meta"][:, 2:3] / COURSE_HALF_WIDTH_M  # feature 9 from the recorded y
            arrays["state"] = np.concatenate([arrays["state"], y.astype(np.float32)], axis=1)
        out[shard["name"]] = arrays
    return out
