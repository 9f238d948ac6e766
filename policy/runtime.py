"""Run an exported student with onnxruntime: (depth, BEM, state) -> velocity command. No torch.

The model file carries its contract in ONNX metadata (written by ``policy.export``):
``fusionfly.variant``, ``fusionfly.image_size_px``, ``fusionfly.state_dim``,
``fusionfly.preprocessing`` (JSON: depth clip range and normalisation, BEM encoding, channel
repeat, the frame history: ``history_frames``, ``history_step_s``, absent in models
from before session 10, which have none, and the native ``camera``: width_px, height_px, vfov_deg,
hfov_deg, ``policy.camera_contract``; models from before session 30 name none and had its
``LEGACY_CAMERA``), and the inputs ``depth`` (B,3,S,S) float32, ``bem`` (B,3,S,S) float32,
``state`` (B, state_dim) float32, output ``velocity_xy`` (B,2), a unit vector scaled by v_set here.
This module imports numpy, onnxruntime and two pure-Python project modules only: the companion
computer loads it.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort

from policy.camera_contract import HFOV_TOLERANCE_DEG, LEGACY_CAMERA, camera_record, hfov_deg
from policy.history import FrameHistory, check_history

__all__ = ["OnnxPolicyRuntime", "ModelFileError", "InputError", "LEGACY_CAMERA", "hfov_deg"]

INPUTS = ("depth", "bem", "state")
class ModelFileError(ValueError):
    """Missing, unreadable, or not a fusionfly student (or the wrong variant)."""


class InputError(ValueError):
    """Wrong shape or dtype for a model input."""


class OnnxPolicyRuntime:
    def __init__(self, path: str | Path, expected_variant: str | None = None, threads: int = 1) -> None:
        path = Path(path)
        if not path.is_file():
            raise ModelFileError(f"model file not found: {path}")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types
            raise ModelFileError(f"{path}: not a loadable ONNX model ({e})") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        try:
            self.variant = meta["fusionfly.variant"]
            self.image_size_px = int(meta["fusionfly.image_size_px"])
            self.state_dim = int(meta["fusionfly.state_dim"])
            self.preprocessing = json.loads(meta["fusionfly.preprocessing"])
        except (KeyError, ValueError) as e:
            raise ModelFileError(f"{path}: not a fusionfly student model (metadata {e} missing)") from None
        try:
            self.history_frames = self.preprocessing.get("history_frames", 1)
            self.history_step_s = float(self.preprocessing.get("history_step_s", 0.0))
            check_history(self.history_frames, self.history_step_s)
        except (TypeError, ValueError) as e:
            raise ModelFileError(f"{path}: bad frame history in its metadata ({e})") from None
        try:
            self.camera = camera_record(self.preprocessing.get("camera", LEGACY_CAMERA))
            self._camera_accepted: tuple[int, int] | None = None  # the last size check_camera let pass
        except ValueError as e:
            raise ModelFileError(f"{path}: bad camera in its preprocessing metadata: {e}") from None
        if expected_variant is not None and expected_variant != self.variant:
            raise ModelFileError(f"{path}: model is variant {self.variant!r}, expected {expected_variant!r}")
        # The exporter drops an input the variant never reads (depth_only has no "bem"); the
        # runtime still takes all three so every variant is called the same way.
        self._inputs = [i.name for i in self.session.get_inputs()]
        if not set(self._inputs) <= set(INPUTS) or "state" not in self._inputs:
            raise ModelFileError(f"{path}: inputs {self._inputs}, expected a subset of {list(INPUTS)} with 'state'")
        self.path = path

    def new_history(self) -> FrameHistory:
        """An empty frame history for this model (policy.history): feed every frame of a flight
        through its ``stack`` and give the result to :meth:`predict`. A model without a history
        gets the frame back unchanged."""
        return FrameHistory(self.history_frames, self.history_step_s)

    def check_camera(self, width_px: int, height_px: int) -> None:
        """Frames rendered by a ``width_px`` x ``height_px`` native camera: an :class:`InputError`
        unless its horizontal field of view is that of the camera the model was trained on
        (``self.camera``). The frames carry the native size, not the field of view, and
        perception's cameras share one vertical field of view (perception.camera: only the size is
        an option), so the native aspect ratio sets the horizontal one: 160 x 120 frames pass for
        a 320 x 240 model, 224 x 224 do not (the resize to the network's square input keeps no
        trace of it)."""
        if (width_px, height_px) == self._camera_accepted:  # once per size: callers check every frame
            return
        cam = self.camera
        if not (width_px > 0 and height_px > 0):
            raise InputError(f"bad native camera size {width_px}x{height_px}")
        got_deg = hfov_deg(width_px, height_px, cam["vfov_deg"])
        if abs(got_deg - cam["hfov_deg"]) > HFOV_TOLERANCE_DEG:
            raise InputError(f"frames come from a {width_px}x{height_px} camera ({got_deg:.1f} deg across), but "
                             f"{self.path.name} was trained on {cam['width_px']}x{cam['height_px']} frames "
                             f"({cam['hfov_deg']:.1f} deg across); render them at that aspect ratio "
                             f"(perception: --width {cam['width_px']} --height {cam['height_px']})")
        self._camera_accepted = (width_px, height_px)

    def _check(self, name: str, x: np.ndarray, tail: tuple[int, ...]) -> np.ndarray:
        if not isinstance(x, np.ndarray):
            raise InputError(f"{name} must be a numpy array, got {type(x).__name__}")
        if x.dtype != np.float32:
            raise InputError(f"{name} must be float32, got {x.dtype}")
        if x.ndim == len(tail):
            x = x[None]
        if x.ndim != len(tail) + 1 or tuple(x.shape[1:]) != tail:
            raise InputError(f"{name} must have shape (B, {', '.join(map(str, tail))}) or ({', '.join(map(str, tail))}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise InputError(f"{name} contains NaN or inf")
        return x

    def model_state(self, features: np.ndarray) -> np.ndarray:
        """The model's state input from ``policy.features.state_features``: its first
        ``state_dim`` features (features are only ever appended, so a model trained on fewer
        still flies); fewer than the model needs is an :class:`InputError`."""
        f = np.asarray(features)
        if f.ndim != 1 or len(f) < self.state_dim:
            raise InputError(f"state features must be a vector of at least {self.state_dim} (this model's "
                             f"fusionfly.state_dim), got shape {f.shape}")
        return f[:self.state_dim]

    def predict(self, depth: np.ndarray, bem: np.ndarray, state: np.ndarray) -> np.ndarray:
        """Unit xy velocity, (B, 2) (or (2,) for unbatched inputs)."""
        s = self.image_size_px
        single = np.asarray(state).ndim == 1
        d = self._check("depth", depth, (3, s, s))
        b = self._check("bem", bem, (3, s, s))
        st = self._check("state", state, (self.state_dim,))
        if not len(d) == len(b) == len(st):
            raise InputError(f"batch sizes differ: depth {len(d)}, bem {len(b)}, state {len(st)}")
        feed = {"depth": d, "bem": b, "state": st}
        out = self.session.run(["velocity_xy"], {k: feed[k] for k in self._inputs})[0]
        return out[0] if single else out

    def velocity_command(self, depth: np.ndarray, bem: np.ndarray, state: np.ndarray, v_set_m_s: float) -> tuple[float, float]:
        u = self.predict(depth, bem, state)
        return float(u[0] * v_set_m_s), float(u[1] * v_set_m_s)
