"""Perception inside the in-process runner: the same SensorHead the perception process runs.

``SensorFrames(scene, cfg)(sim)`` renders the control window that ends at the simulation's
current instant and returns a ``perception.sensor_head.SensorOutput``. The first call (when
the policy takes control, hovering) resets the event model and returns that instant's depth
with an empty BEM: a hovering camera sees no events.

``depth_only=True`` (session 18) is for consumers of the depth image alone (policy.reactive,
the expert with ``view="depth"``): each window renders one frame, at its end, and the event
model sees that frame only, so the depth is the same as with every sub-frame and the BEM is
not the event camera's. It skips about 20 sub-frame renders and event steps per decision at
5 m/s. A policy asks for it with ``frames_depth_only = True`` (policy.sweep.run_flight).
"""
from __future__ import annotations

import numpy as np

from perception.sensor_head import SensorHead, SensorHeadConfig, SensorOutput

__all__ = ["SensorFrames", "quantize_like_the_bus"]


def quantize_like_the_bus(net_depth: np.ndarray) -> np.ndarray:
    """Depth travels (and is stored for training) as float16; every consumer sees that rounding."""
    return net_depth.astype(np.float16).astype(np.float32)


class SensorFrames:
    def __init__(self, scene, cfg: SensorHeadConfig = SensorHeadConfig(), depth_only: bool = False) -> None:
        self.scene = scene
        self.head = SensorHead(cfg)
        self.depth_only = depth_only
        self._started = False

    def __call__(self, sim) -> SensorOutput:
        state = sim.vehicle_state()
        if not self._started:
            self._started = True
            return self.head.reset(self.scene, state)  # hovering: that instant's depth, empty BEM
        return self.head.window(self.scene, state, n_subframes=1 if self.depth_only else None)
