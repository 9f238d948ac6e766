"""Privileged expert planners and a name registry, so worker processes build policies by name.

``make_policy("sps", directions="xy", d_safety_m=0.4)``: keyword arguments set fields of the
expert's config; the fields of its nested ``feasibility`` (FeasibilityConfig) and ``score``
(ScoreConfig) are accepted by name too. Unknown names raise ``ValueError``.

``make_policy("sps", preset="paper")``: the paper-literal SPS (φ_max = π/15 and every other
deviation flag at its paper value, :data:`policy.experts.sps.SPS_PRESETS`); further keywords
override the preset. Without a preset the defaults of :class:`SpsConfig` apply (README.md).

``make_policy("sps", view="camera")``: the same expert knowing only the obstacles the camera
sees at each decision (:mod:`policy.experts.visible`; SPS and the grid).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable

import numpy as np

from policy.experts.common import FeasibilityConfig, ScoreConfig, StraightLine
from policy.experts.grid import GridConfig, GridExpert
from policy.experts.planned import PlannedConfig, PlannedExpert
from policy.experts.sps import SPS_PRESETS, SpsConfig, SpsExpert
from policy.experts.vitfly import VitflyConfig, VitflyExpert
from policy.interface import Policy

__all__ = ["SPS_PRESETS", "VIEW_OPTIONS", "config_options", "make_policy", "sps_config", "POLICIES", "SpsExpert",
           "SpsConfig", "GridExpert", "GridConfig", "VitflyExpert", "VitflyConfig", "PlannedExpert", "PlannedConfig",
           "FeasibilityConfig", "ScoreConfig", "StraightLine"]


def _build_config(cls: type, kw: dict[str, Any]) -> Any:
    top = {f.name for f in dataclasses.fields(cls)}
    nested = {name: {} for name in ("feasibility", "score") if name in top}
    nested_types = {"feasibility": FeasibilityConfig, "score": ScoreConfig}
    flat: dict[str, Any] = {}
    for k, v in kw.items():
        if k in top and k not in nested:
            flat[k] = v
            continue
        owner = next((n for n in nested if k in {f.name for f in dataclasses.fields(nested_types[n])}), None)
        if owner is None:
            raise ValueError(f"{cls.__name__} has no option {k!r}; known: {', '.join(sorted(top))}"
                             + "".join(f", {n}.*" for n in nested))
        nested[owner][k] = v
    defaults = cls()
    for owner, values in ((defaults, flat), *((getattr(defaults, n), f) for n, f in nested.items())):
        for k, v in values.items():  # a flag given as text ("False" from a command line) would be truthy
            if isinstance(getattr(owner, k, None), bool) and not isinstance(v, (bool, np.bool_)):
                raise ValueError(f"option {k!r} must be true or false, got {v!r}")
    for n, fields in nested.items():  # start from the config's own nested defaults
        flat[n] = dataclasses.replace(getattr(defaults, n), **fields)
    return cls(**flat)


VIEW_OPTIONS = ("view", "view_memory_s", "camera")  # make_policy's wrapper options, not fields of a config
_DETERMINISTIC = ("sps", "grid", "plan", "reactive")  # policies that the flight seed does not change


def config_options(name: str, kw: dict[str, Any]) -> dict[str, Any]:
    """``kw`` without the options that make_policy itself consumes: the view's, and ``seed`` for
    the deterministic experts. What is left goes to the policy's config builder."""
    drop = VIEW_OPTIONS + (("seed",) if name in _DETERMINISTIC else ())
    return {k: v for k, v in kw.items() if k not in drop}


def sps_config(preset: str | None = None, **kw: Any) -> SpsConfig:
    """The SpsConfig that ``make_policy("sps", preset=..., **kw)`` builds (``kw`` as
    :func:`config_options` leaves them)."""
    if preset is not None:
        if preset not in SPS_PRESETS:
            raise ValueError(f"unknown SPS preset {preset!r}; known: {', '.join(SPS_PRESETS)}")
        kw = {**SPS_PRESETS[preset], **kw}
    return _build_config(SpsConfig, kw)


def _sps(preset: str | None = None, **kw: Any) -> Policy:
    return SpsExpert(sps_config(preset, **kw))


def _grid(**kw: Any) -> Policy:
    return GridExpert(_build_config(GridConfig, kw))


def _planned(**kw: Any) -> Policy:
    return PlannedExpert(_build_config(PlannedConfig, kw))


def _reactive(**kw: Any) -> Policy:
    from policy.reactive import DepthReactive, ReactiveConfig

    return DepthReactive(_build_config(ReactiveConfig, kw))


def _vitfly(**kw: Any) -> Policy:
    seed = kw.pop("seed", 0)
    return VitflyExpert(_build_config(VitflyConfig, kw), seed=seed)


POLICIES: dict[str, Callable[..., Policy]] = {
    "sps": _sps,
    "grid": _grid,
    "vitfly": _vitfly,
    "plan": _planned,
    "straight": StraightLine,
    "reactive": _reactive,  # not an expert: one depth frame and the state, as the student (policy.reactive)
}


def make_policy(name: str, **kw: Any) -> Policy:
    """A fresh policy by registry name (``sps``, ``grid``, ``vitfly``, ``plan``, ``straight``,
    ``reactive``: the depth-only planner of policy.reactive, which needs perception frames).
    ``view`` (``camera``, ``depth``) wraps the expert in what a camera sees (policy.experts.visible),
    with ``view_memory_s`` and ``camera`` (a ``perception.camera.CameraConfig``; default
    ``DEFAULT_CAMERA``: a collection passes its sensor's, so that the labels see its frames)."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; known: {', '.join(POLICIES)}")
    view, memory_s, camera = kw.get("view"), kw.get("view_memory_s"), kw.get("camera")
    for k in ("view_memory_s", "camera"):
        if kw.get(k) is not None and view is None:
            raise ValueError(f"{k} needs a view (view=camera or view=depth)")
    policy = POLICIES[name](**config_options(name, kw))
    if view is None:
        return policy
    from policy.experts.visible import VIEWS, DepthView, ViewLimited

    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}; known: {', '.join(VIEWS)}")
    cam = {} if camera is None else {"camera": camera}
    if view == "depth":
        return DepthView(policy, memory_s=float(memory_s or 0.0), **cam)
    return ViewLimited(policy, memory_s=float(memory_s or 0.0), **cam)
