"""Perception inside the in-process runner: the same SensorHead the perception process runs.

``SensorFrames(scene, cfg)(sim)`` renders the control window that ends at the simulation's
current instant and returns a ``perception.sensor_head.SensorOutput``. The first call (when
the policy takes control, hovering) resets the event model and returns that instant's depth
with an empty BEM: a hovering camera sees no events.
"""
from __future__ import annotations

import numpy as np

from perception.sensor_head import SensorHead, SensorHeadConfig, SensorOutput

__all__ = ["SensorFrames", "quantize_like_the_bus"]


def quantize_like_the_bus(net_depth: np.ndarray) -> np.ndarray:
    """Depth travels (and is stored for training) as float16; every consumer sees that rounding."""
    return net_depth.astype(np.float16).astype(np.float32)


class SensorFrames:
    def __init__(self, scene, cfg: SensorHeadConfig = SensorHeadConfig()) -> None:
        self.scene = scene
        self.head = SensorHead(cfg)
        self._started = False

    def __call__(self, sim) -> SensorOutput:
        state = sim.vehicle_state()
        if not self._started:
            self._started = True
            return self.head.reset(self.scene, state)  # hovering: that instant's depth, empty BEM
        return self.head.window(self.scene, state)
