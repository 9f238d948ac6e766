"""Export a trained student to ONNX (opset 17) with its preprocessing contract, and check parity.

Inputs ``depth``, ``bem`` (B,3,S,S) and ``state`` (B, the model's state_dim), output ``velocity_xy`` (B,2), a
dynamic batch axis, and metadata read by ``policy.runtime``. :func:`check_parity` runs torch and
onnxruntime on the same inputs and returns the max absolute difference (the tools require
<= 1e-4 on random and on recorded inputs). A test-time ensemble (``policy.ensemble``: several
checkpoints, their mirror images) exports the same way, with the same inputs and output.
"""
from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch

from perception.camera import DEFAULT_CAMERA
from policy.camera_contract import LEGACY_CAMERA, camera_record, camera_text
from policy.ensemble import StudentEnsemble
from policy.model import StudentConfig, StudentNet
from policy.runtime import OnnxPolicyRuntime

__all__ = ["export_onnx", "load_student", "load_ensemble", "checkpoints_camera", "check_parity", "OPSET"]

OPSET = 17


def load_student(checkpoint: str | Path) -> StudentNet:
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise FileNotFoundError(f"checkpoint not found: {checkpoint}")
    ck = torch.load(checkpoint, map_location="cpu", weights_only=False)
    try:
        # checkpoints from before the pooling/positional fields (sessions 1-4) averaged the tokens
        model = StudentNet(StudentConfig(**{"pooling": "mean", "positional": False, **ck["model_config"]}))
        model.load_state_dict(ck["model"])
    except (KeyError, TypeError, RuntimeError) as e:
        raise ValueError(f"{checkpoint}: not a fusionfly student checkpoint ({e})") from None
    return model.eval()


def checkpoints_camera(checkpoints: list[str | Path]) -> dict:
    """The native camera the checkpoints were trained on (``policy.train`` keeps the dataset's
    record in each; one from before session 31 has none and was trained on ``LEGACY_CAMERA``).
    Students of an ensemble see the same frames, so a ``ValueError`` if they differ."""
    cams = []
    for c in checkpoints:
        ck = torch.load(Path(c), map_location="cpu", weights_only=False)
        try:
            cams.append(camera_record(ck.get("camera", LEGACY_CAMERA)))
        except ValueError as e:
            raise ValueError(f"{c}: bad camera record: {e}") from None
    if any(cam != cams[0] for cam in cams[1:]):
        raise ValueError("the checkpoints were trained on different cameras: "
                         + "; ".join(f"{c}: {camera_text(cam)}" for c, cam in zip(checkpoints, cams)))
    return cams[0]


def load_ensemble(checkpoints: list[str | Path], mirror: bool = False) -> StudentNet | StudentEnsemble:
    """One checkpoint without ``mirror``: that student. Otherwise the test-time average of the
    checkpoints (and of their mirror images), ``policy.ensemble``."""
    models = [load_student(c) for c in checkpoints]
    if len(models) == 1 and not mirror:
        return models[0]
    return StudentEnsemble(models, mirror=mirror).eval()


def _preprocessing(size: int, state_dim: int, camera: dict, history_frames: int = 1, history_step_s: float = 0.0) -> dict:
    cam = DEFAULT_CAMERA  # the depth clip range: perception.bem.network_input's defaults
    channels = ("single channel repeated to 3, channel-first float32" if history_frames == 1 else
                f"channel c = the frame c x {history_step_s:g} s ago (policy.history), channel-first float32")
    return {
        "function": "perception.bem.network_input",
        "size_px": size,
        "depth": f"metres clipped to [{cam.depth_min_m}, {cam.depth_max_m}], INTER_AREA resize, (d - min)/(max - min)",
        "bem": "1 where (#positive - #negative) != 0 over the control window, INTER_NEAREST resize",
        "channels": channels,
        "history_frames": history_frames,
        "history_step_s": history_step_s,
        "state": f"policy.features.state_features, the first {state_dim} floats",
        # the native camera the frames come from (session 30; the training data's since session 31):
        # policy.runtime refuses frames of another field of view, and a column clearance head is
        # built for this one
        "camera": camera,
        "output": "unit xy velocity in local NED; multiply by v_set",
    }


def _export(model: StudentNet, args: tuple, tmp: Path) -> None:
    torch.onnx.export(
        model, args, str(tmp), opset_version=OPSET, dynamo=False,
        input_names=["depth", "bem", "state"], output_names=["velocity_xy"],
        dynamic_axes={"depth": {0: "batch"}, "bem": {0: "batch"}, "state": {0: "batch"}, "velocity_xy": {0: "batch"}},
    )


def _model_metadata(model: StudentNet | StudentEnsemble) -> dict[str, str]:
    """``fusionfly.model_config``: the student's config, or an ensemble's members' configs; an
    ensemble also says whether it averages the mirror images (``fusionfly.mirror``)."""
    if isinstance(model, StudentEnsemble):
        return {"fusionfly.model_config": json.dumps({"ensemble_members": [m.cfg.to_dict() for m in model.members]}),
                "fusionfly.mirror": json.dumps(model.mirror)}
    return {"fusionfly.model_config": json.dumps(model.cfg.to_dict())}


def _check_column_head_camera(model: StudentNet | StudentEnsemble, camera: dict) -> None:
    """A column clearance head reads the image column of each heading through its config's
    field of view (StudentConfig.camera_hfov_deg); the contract's camera must have it."""
    members = list(model.members) if isinstance(model, StudentEnsemble) else [model]
    for i, m in enumerate(members):
        if m.cfg.clearance_head == "columns" and abs(m.cfg.camera_hfov_deg - camera["hfov_deg"]) > 1e-6:
            who = f"ensemble member {i}" if isinstance(model, StudentEnsemble) else "this student"
            raise ValueError(f"{who}: its column clearance head was built for a {m.cfg.camera_hfov_deg:.3f} deg "
                             f"camera, but the preprocessing contract's camera ({camera['width_px']}x"
                             f"{camera['height_px']}) is {camera['hfov_deg']:.3f} deg across; export it with the "
                             f"camera of its checkpoints (policy.export.checkpoints_camera)")


def export_onnx(model: StudentNet | StudentEnsemble, path: str | Path, metadata: dict | None = None,
                camera: object | None = None) -> Path:
    """Write ``model`` (a student, or a :class:`policy.ensemble.StudentEnsemble`, which has the
    same signature) to ``path`` atomically, with the metadata ``policy.runtime`` reads.
    ``camera``: the native camera of the training frames (a ``policy.camera_contract`` record,
    e.g. :func:`checkpoints_camera` of the model's checkpoints, or a
    ``perception.camera.CameraConfig``); ``None``: ``LEGACY_CAMERA``, the camera of every dataset
    before manifests recorded one, and of a model made in code (tests, benchmarks). Give the
    checkpoints' camera for a trained model: ``tools/export`` does."""
    path = Path(path)
    camera = camera_record(LEGACY_CAMERA if camera is None else camera)
    _check_column_head_camera(model, camera)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = model.eval()
    s = model.cfg.image_size_px
    args = (torch.rand(1, 3, s, s), torch.rand(1, 3, s, s), torch.rand(1, model.cfg.state_dim))
    tmp = path.with_name(path.name + ".tmp")
    try:
        _write(model, args, tmp, metadata, camera)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)  # a failed export leaves no partial file behind
    return path


def _write(model: StudentNet | StudentEnsemble, args: tuple, tmp: Path, metadata: dict | None, camera: dict) -> None:
    s = model.cfg.image_size_px
    # The TorchScript exporter (dynamo=False): the torch.export one needs onnxscript, and this
    # static graph gains nothing from it. Its deprecation notice is expected, so it is silenced.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        _export(model, args, tmp)
    m = onnx.load(str(tmp))
    meta = {
        "fusionfly.variant": model.variant,
        "fusionfly.image_size_px": str(s),
        "fusionfly.state_dim": str(model.cfg.state_dim),
        **_model_metadata(model),
        "fusionfly.preprocessing": json.dumps(_preprocessing(s, model.cfg.state_dim, camera, model.cfg.history_frames,
                                                              model.cfg.history_step_s)),
        **{f"fusionfly.{k}": (v if isinstance(v, str) else json.dumps(v)) for k, v in (metadata or {}).items()},
    }
    for k, v in meta.items():
        entry = m.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(m)
    onnx.save(m, str(tmp))


def check_parity(model: StudentNet | StudentEnsemble, onnx_path: str | Path, depth: np.ndarray, bem: np.ndarray,
                 state: np.ndarray) -> float:
    rt = OnnxPolicyRuntime(onnx_path, expected_variant=model.variant)
    with torch.no_grad():
        ref = model(*(torch.from_numpy(np.array(x, np.float32)) for x in (depth, bem, state))).numpy()
    got = rt.predict(depth, bem, state)
    return float(np.abs(ref - got).max())
