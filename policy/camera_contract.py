"""The native camera that a dataset's and a model's frames come from, as plain JSON.

One dict, ``{"width_px", "height_px", "vfov_deg", "hfov_deg"}``, in three places: a dataset's
``manifest.json`` (``policy.dataset``, written by ``tools/collect``), a training checkpoint
(``policy.train``), and an ONNX model's ``fusionfly.preprocessing["camera"]`` (``policy.export``,
read by ``policy.runtime``). The network input is a square resize of the native frame, so it
keeps no trace of the camera's field of view; these records are the only place it is kept.

Pure Python: the companion's runtime and the dataset layer import it without the renderer
(``perception.camera``), torch or onnxruntime.
"""
from __future__ import annotations

import math

__all__ = ["LEGACY_CAMERA", "HFOV_TOLERANCE_DEG", "hfov_deg", "camera_record", "camera_text"]

# frames whose horizontal field of view is within this of a model's camera's pass its check
# (320 x 240 against 321 x 240 differs by 0.2 deg; the integer sizes of one aspect ratio agree exactly)
HFOV_TOLERANCE_DEG = 0.1
# The camera of a record that names none: a model exported before session 30, a dataset or a
# checkpoint from before session 31. Every dataset until then came from
# perception.camera.DEFAULT_CAMERA, 320 x 240 px with a 70 deg vertical field of view since that
# module was written. Written out here, not imported, for the reason in the module docstring.
LEGACY_CAMERA = {"width_px": 320, "height_px": 240, "vfov_deg": 70.0}


def hfov_deg(width_px: float, height_px: float, vfov_deg: float) -> float:
    """Horizontal field of view of square pixels: 2 atan(W/H · tan(vfov/2)) (perception.camera)."""
    return math.degrees(2 * math.atan(width_px / height_px * math.tan(math.radians(vfov_deg) / 2)))


def camera_record(cam: object) -> dict:
    """``cam`` checked and completed: positive integer sizes, 0 < vfov < 180 deg, and, where it
    states one, an hfov that the three give. ``cam`` is a dict with those keys, or an object with
    those attributes (``perception.camera.CameraConfig``). A ``ValueError`` names what is wrong."""
    keys = ("width_px", "height_px", "vfov_deg")
    if not isinstance(cam, dict):  # a CameraConfig: its three fields (its hfov_deg is derived, not stated)
        cam = {k: getattr(cam, k) for k in keys if hasattr(cam, k)}
    missing = [k for k in keys if k not in cam]
    if missing:
        raise ValueError(f"{cam!r}: no {', '.join(missing)}")
    w, h, v = (cam[k] for k in keys)
    try:
        if any(isinstance(x, (bool, str)) for x in (w, h, v)) or int(w) != w or int(h) != h:
            raise ValueError("sizes must be integers and vfov_deg a number")
        w, h, v = int(w), int(h), float(v)
    except (TypeError, ValueError, OverflowError) as e:
        raise ValueError(f"{cam!r} ({e!r})") from None
    if w <= 0 or h <= 0 or not 0.0 < v < 180.0:
        raise ValueError(f"{cam!r}: sizes must be positive and vfov_deg in (0, 180)")
    hf = hfov_deg(w, h, v)
    stated = cam.get("hfov_deg", hf)
    if isinstance(stated, bool) or not isinstance(stated, (int, float)) or abs(stated - hf) >= 1e-6:
        raise ValueError(f"{cam!r}: hfov_deg is not the {hf:.6f} deg that its size and vfov_deg give")
    return {"width_px": w, "height_px": h, "vfov_deg": v, "hfov_deg": hf}


def camera_text(cam: dict) -> str:
    """``320x240, 70 deg vertical``: how messages name a record."""
    return f"{cam['width_px']}x{cam['height_px']}, {cam['vfov_deg']:g} deg vertical"
