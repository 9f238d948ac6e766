"""Binary Event Mask (BEM) and the network input: one function used everywhere.

BEM, exactly the paper's equation (event-depth-fusion-paper.tex, eq. ``BEM_represent``)::

    BEM[x, y] = 1( Σ_{e ∈ E} 1(e_p = +1) − Σ_{e ∈ E} 1(e_p = −1) ≠ 0 )

over the events E of one control window. Window convention: ``(t_start_us, t_end_us]``, the
same as the simulator's frame steps (an event stamped exactly at a frame time belongs to the
step that ends there); tonic slices ``[start, end)`` instead, which differs only for events
exactly on a boundary. :meth:`perception.events.EventSimulator.pop_net_counts` gives the same
signed counts without materialising events (``bem_from_counts``).

Network input (:func:`network_input`): both images resized to ``size_px`` × ``size_px`` (224 by
default; the 4:3 image is stretched, not cropped, so the whole field of view is kept):
- depth: clipped to ``[depth_min_m, depth_max_m]``, resized with ``cv2.INTER_AREA`` (area
  averaging: a proper anti-aliased downscale, so a trunk one pixel wide survives as a partial
  value instead of appearing or vanishing with the sampling phase), then normalised
  ``(d − depth_min_m) / (depth_max_m − depth_min_m)`` into [0, 1] (1 = free up to the clip range);
- BEM: resized with ``cv2.INTER_NEAREST`` so it stays exactly binary;
- each single channel repeated to three (the ImageNet-shaped MobileNet-V3 stems), float32,
  channel-first: ``(3, size_px, size_px)``.
"""
from __future__ import annotations

import cv2
import numpy as np

from perception.camera import DEFAULT_CAMERA

__all__ = ["bem_from_events", "bem_from_counts", "network_input", "NETWORK_SIZE_PX"]

NETWORK_SIZE_PX = 224


def bem_from_events(events: np.ndarray, height: int, width: int, t_start_us: float | None = None,
                    t_end_us: float | None = None) -> np.ndarray:
    """BEM (H, W) uint8 of the events with ``t_start_us < t <= t_end_us`` (bounds optional)."""
    sel = np.ones(len(events), bool)
    if t_start_us is not None:
        sel &= events["t"] > t_start_us
    if t_end_us is not None:
        sel &= events["t"] <= t_end_us
    e = events[sel]
    if len(e) and (e["x"].max() >= width or e["y"].max() >= height):
        raise ValueError(f"event coordinates exceed the sensor size {width}x{height}")
    idx = e["y"].astype(np.int64) * width + e["x"].astype(np.int64)
    net = np.bincount(idx, weights=e["p"].astype(np.float64), minlength=height * width)
    return (net != 0).astype(np.uint8).reshape(height, width)


def bem_from_counts(net_counts: np.ndarray) -> np.ndarray:
    """BEM (H, W) uint8 from signed per-pixel event counts."""
    return (np.asarray(net_counts) != 0).astype(np.uint8)


def network_input(
    depth_m: np.ndarray, bem: np.ndarray, *, depth_min_m: float = DEFAULT_CAMERA.depth_min_m,
    depth_max_m: float = DEFAULT_CAMERA.depth_max_m, size_px: int = NETWORK_SIZE_PX,
) -> tuple[np.ndarray, np.ndarray]:
    """``(depth (3, S, S) float32 in [0, 1], bem (3, S, S) float32 in {0, 1})``."""
    depth_m, bem = np.asarray(depth_m), np.asarray(bem)
    if depth_m.ndim != 2 or bem.ndim != 2:
        raise ValueError(f"depth and BEM must be 2-D images, got shapes {depth_m.shape} and {bem.shape}")
    if not 0 < depth_min_m < depth_max_m:
        raise ValueError(f"need 0 < depth_min_m < depth_max_m, got {depth_min_m}..{depth_max_m}")
    if size_px < 1:
        raise ValueError(f"size_px must be >= 1, got {size_px}")
    # the clip, NaN as far (depth_max_m) and ±inf to the nearer bound: fmin/fmax return the
    # operand that is not NaN, so this is clip(nan_to_num(d, nan=max), min, max) in two
    # in-place passes (session 14: 61 µs instead of 127 µs at 320×240, timeit, min of 5;
    # on the frame-to-setpoint path)
    d = depth_m.astype(np.float32)  # a copy: the caller's depth is left alone
    np.fmin(d, np.float32(depth_max_m), out=d)
    np.fmax(d, np.float32(depth_min_m), out=d)
    d = cv2.resize(d, (size_px, size_px), interpolation=cv2.INTER_AREA)
    d = np.clip((d - np.float32(depth_min_m)) * np.float32(1.0 / (depth_max_m - depth_min_m)), 0.0, 1.0)
    b = cv2.resize((bem != 0).astype(np.uint8), (size_px, size_px), interpolation=cv2.INTER_NEAREST)
    return (np.repeat(d[None], 3, axis=0),
            np.repeat(b[None].astype(np.float32), 3, axis=0))
