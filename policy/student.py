"""A learned policy in the runner: the exported ONNX student through ``policy.runtime``.

Inputs: the frame's network depth (float16-rounded, as on the bus and in the dataset) and BEM,
and ``policy.features.state_features``; a model with a frame history gets its earlier frames
from ``policy.history`` (reset at each flight's start). Output: the unit xy velocity × v_set, altitude held
at the course altitude (the paper's student flies xy only).
"""
from __future__ import annotations

import math

import numpy as np

from policy.features import state_features
from policy.frames import quantize_like_the_bus
from policy.interface import Command, Observation
from policy.runtime import OnnxPolicyRuntime

__all__ = ["StudentPolicy"]


class StudentPolicy:
    name = "student"
    needs_frames = True  # the runner renders perception frames at network_size_px (policy.sweep.run_flight)

    def __init__(self, runtime: OnnxPolicyRuntime) -> None:
        self.runtime = runtime
        self.v_set_m_s = 1.0
        self.history = runtime.new_history()

    @property
    def network_size_px(self) -> int:
        """The network input's side (px) the frames must be rendered at: the model's."""
        return self.runtime.image_size_px

    @property
    def native_camera(self):
        """The perception camera the frames must come from: the one in the model's contract
        (policy.runtime ``camera``), with the default camera's mount and clip range."""
        from dataclasses import replace

        from perception.camera import DEFAULT_CAMERA

        c = self.runtime.camera
        return replace(DEFAULT_CAMERA, width_px=c["width_px"], height_px=c["height_px"], vfov_deg=c["vfov_deg"])

    def reset(self, scene, v_set_m_s: float) -> None:  # the student never sees the scene
        self.v_set_m_s = v_set_m_s
        self.history.reset()  # a flight's history starts at its first decision, as in the dataset

    def act(self, obs: Observation) -> Command:
        f = obs.frame
        if f is None:
            raise ValueError("the student needs perception frames (run the runner with a frame source)")
        h_px, w_px = f.depth_m.shape  # the native frame: the model's camera, or an InputError naming both
        self.runtime.check_camera(w_px, h_px)
        st = obs.state
        feats = self.runtime.model_state(state_features(st.vel_ned_m_s, st.q_frd_to_ned, obs.v_set_m_s, -st.pos_ned_m[2],
                                                        obs.hold_alt_m, st.pos_ned_m[1]))
        depth, bem = self.history.stack(f.t_us, quantize_like_the_bus(f.net_depth),
                                        np.ascontiguousarray(f.net_bem, dtype=np.float32))
        vx, vy = self.runtime.velocity_command(depth, bem, feats, obs.v_set_m_s)
        return Command((vx, vy, math.nan), hold_alt_m=obs.hold_alt_m)
