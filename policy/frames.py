"""Perception inside the in-process runner: the same SensorHead the perception process runs.

``SensorFrames(scene, cfg)(sim)`` renders the control window that ends at the simulation's
current instant and returns a ``perception.sensor_head.SensorOutput``. The first call (when
the policy takes control, hovering) resets the event model and returns that instant's depth
with an empty BEM: a hovering camera sees no events.
"""
from __future__ import annotations

import numpy as np

from perception.bem import network_input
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
            self.head.reset(self.scene, state)
            frame = self.head.renderer.render(self.scene, state.pos_ned_m, state.q_frd_to_ned, state.t_us * 1e-6)
            cam = self.head.cfg.camera
            bem = np.zeros(frame.depth_m.shape, np.uint8)
            nd, nb = network_input(frame.depth_m, bem, depth_min_m=cam.depth_min_m, depth_max_m=cam.depth_max_m,
                                   size_px=self.head.cfg.network_size_px)
            return SensorOutput(state.t_us, frame.depth_m, frame.gray, bem, nd, nb, 1)
        return self.head.window(self.scene, state)
