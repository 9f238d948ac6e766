"""The clearance head's decision: the labeller's own choice rule, in torch, on predicted clearances.

Not in the paper (session 26; models/README.md, "The clearance head"). The paper's student
regresses the expert's unit velocity. The depth labeller (``tools/collect --expert-option
view=depth --expert-option phi_max_rad=0.75 --expert-option n_per_direction=8``: SPS preset
``student_xy`` on the depth frame, ``policy.collect``) decides in two steps: a clearance for each of its C candidate paths
over each of their J pieces (a smooth function of the frame and the velocity), then an argmax
of its score over the candidates that keep the margin (a discontinuous one: two dodges that
score within 0.03 of each other swap from one frame to the next; models/README.md, "Why the
student stays far from the expert"). A network that regresses the velocity must learn both,
the second from one label per frame. ``head="clearance"`` (policy.model) regresses the C × J
clearances instead (``cand.npy`` of the dataset) and :func:`decide` makes the labeller's choice
from them, inside the exported graph, so the ONNX output is the same unit xy velocity.

:func:`decide` is :func:`policy.experts.common.score_candidates` followed by
:func:`~policy.experts.common.relax_horizon_and_select` for level candidates at headings ψ_c
about the course axis, with their weights and margins (the labeller's defaults, read from
``ScoreConfig`` and ``FeasibilityConfig``). What the student cannot know, it assumes:
- the distance to the goal along the course (x is not a state feature): ``goal_dist_m``
  (30 m, the middle of the 60 m course). The goal term has weight 0.2 and its direction is off
  by atan(y / D) - atan(y / 30 m), so near the centre line and away from the goal only
  near-ties between candidates change; the error grows over the course's last metres;
- the candidates' look-ahead is the labeller's sphere, r = max(v_set · 1 s, 8 m), from v_set
  (state feature 7), the lateral offset y from feature 9, the altitude error from feature 8.
Given the labeller's recorded clearances and the true distance to the goal it returns the
labeller's own command (tests/unit/test_clearance_head.py checks this on a collected flight).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from policy.experts.common import FeasibilityConfig, ScoreConfig
from policy.experts.sps import SPS_PRESETS, SpsConfig
from policy.features import ALT_ERR_NORM_M, COURSE_HALF_WIDTH_M, SPEED_NORM_M_S
from policy.model import StudentConfig

__all__ = ["CandidateGeometry", "decide", "decide_index", "heading_xy", "blocked_share", "mirror_candidates", "CLEARANCE_CLIP_M"]

# targets are clipped to this range (m): on a first collected flight the labeller's clearances lay in [-0.24, 3.05]
# (its broad phase saturates them), the score saturates at ScoreConfig.safety_norm_m = 2 m and
# the margins that decide are 0.5 m and below
CLEARANCE_CLIP_M = (-0.5, 3.0)
_FEAS, _SCORE = FeasibilityConfig(), ScoreConfig()
_STUDENT = StudentConfig()  # the candidate set's defaults (CandidateGeometry)
LABELLER_PRESET = SPS_PRESETS["student_xy"]  # the labeller's SPS preset (policy.collect), before --expert-option


@dataclass(frozen=True)
class CandidateGeometry:
    """The labeller's candidate set: ``n_per_side`` headings from 0 to ``phi_max_rad`` to the
    right (+y), then the same to the left, direction-major as ``policy.experts.sps.sps_angles``
    orders them (θ = 0, then θ = π); ``pieces``: path pieces (FeasibilityConfig.path_samples).
    The defaults are the student's (``StudentConfig.cand_*``): the depth labeller's
    ``phi_max_rad=0.75, n_per_direction=8`` and its path pieces, which must equal
    ``FeasibilityConfig.path_samples``, the pieces ``cand.npy`` records (tested)."""

    n_per_side: int = _STUDENT.cand_per_side
    phi_max_rad: float = _STUDENT.cand_phi_max_rad
    pieces: int = _STUDENT.cand_pieces
    radius_time_s: float = LABELLER_PRESET["radius_time_s"]  # its sphere: r = max(v_set · this, radius_min_m)
    radius_min_m: float = SpsConfig().radius_min_m
    goal_dist_m: float = 30.0

    def __post_init__(self) -> None:
        if self.n_per_side < 1 or self.pieces < 1 or not 0 < self.phi_max_rad < math.pi / 2:
            raise ValueError(f"candidates need n_per_side >= 1, pieces >= 1 and 0 < phi_max_rad < pi/2, got "
                             f"{self.n_per_side}, {self.pieces}, {self.phi_max_rad}")

    @property
    def n_candidates(self) -> int:
        return 2 * self.n_per_side

    def headings_rad(self) -> Tensor:
        phi = torch.linspace(0.0, self.phi_max_rad, self.n_per_side, dtype=torch.float64)
        return torch.cat([phi, -phi]).float()  # (C,)


def mirror_candidates(t: Tensor, n_per_side: int) -> Tensor:
    """(B, C, ...) candidates of the mirror-image flight (y -> -y): the right and left halves of
    dim 1 swap."""
    return torch.cat([t[:, n_per_side:], t[:, :n_per_side]], dim=1)


def decide(pieces: Tensor, state: Tensor, headings: Tensor, geom: CandidateGeometry,
           goal_dist_m: Tensor | None = None) -> Tensor:
    """pieces (B, C, J) clearances in m, state (B, >= 10) policy.features -> unit xy (B, 2).

    ``goal_dist_m`` (B,): the distance from the vehicle to the goal along x where it is known
    (tests); None: ``geom.goal_dist_m``."""
    return heading_xy(headings[decide_index(pieces, state, headings, geom, goal_dist_m)])


def heading_xy(psi: Tensor) -> Tensor:
    """(B,) headings about the course axis, rad -> (B, 2) unit xy (cos ψ, sin ψ)."""
    return torch.stack([torch.cos(psi), torch.sin(psi)], dim=1)


def blocked_share(chosen: Tensor, true_pieces: Tensor) -> float:
    """The share of samples whose ``chosen`` (B,) candidate has a true clearance (B, C, J) at or
    below 0 m on some piece: a decision that flies into an obstacle (training's
    ``val_chosen_blocked``, models/README.md)."""
    worst = true_pieces.min(dim=2).values.gather(1, chosen[:, None])[:, 0]  # (B,)
    return float((worst <= 0.0).double().mean()) if len(worst) else math.nan


def decide_index(pieces: Tensor, state: Tensor, headings: Tensor, geom: CandidateGeometry,
                 goal_dist_m: Tensor | None = None) -> Tensor:
    """:func:`decide`'s choice as the candidate's index (B,), int64."""
    if not torch.jit.is_tracing() and (pieces.ndim != 3 or pieces.shape[1] != len(headings)):
        raise ValueError(f"pieces must be (B, {len(headings)}, J), one row per candidate heading, got {tuple(pieces.shape)}")
    v_set = state[:, 7] * SPEED_NORM_M_S  # policy.features.state_features, inverted
    y = state[:, 9] * COURSE_HALF_WIDTH_M
    alt_err = state[:, 8] * ALT_ERR_NORM_M  # hold altitude - altitude, m
    r = torch.clamp(v_set * geom.radius_time_s, min=geom.radius_min_m)  # (B,)
    gx = torch.full_like(r, geom.goal_dist_m) if goal_dist_m is None else goal_dist_m
    gx = torch.maximum(gx, r)
    g_norm = torch.sqrt(gx * gx + y * y + alt_err * alt_err)
    c, s = torch.cos(headings), torch.sin(headings)  # (C,)
    s_goal = 0.5 * (1.0 + (c[None] * gx[:, None] - s[None] * y[:, None]) / g_norm[:, None])  # (B, C)
    x_off = (y[:, None] + r[:, None] * s[None]).abs() / _SCORE.lateral_norm_m
    kappa = torch.where(headings.abs() > 1e-6, _SCORE.turn_factor, 1.0)
    y_off = alt_err.abs()[:, None] / _SCORE.vertical_norm_m
    base = _SCORE.w_goal * s_goal + _SCORE.w_x_offset * (1.0 - x_off) - _SCORE.w_y_offset * kappa[None] * y_off

    # the horizon: the whole path if some candidate keeps horizon_margin_m over it, else the
    # longest first k < J pieces that some candidate keeps it over (k = 1 when none does)
    running = [pieces[:, :, 0]]  # cummin, unrolled (ONNX has no CumMin)
    for j in range(1, pieces.shape[2]):
        running.append(torch.minimum(running[-1], pieces[:, :, j]))
    cum = torch.stack(running, dim=2)  # (B, C, J): clearance over the first j + 1 pieces
    ok = (cum.max(dim=1).values > _FEAS.horizon_margin_m).to(torch.int64)  # (B, J), non-increasing in k
    k = torch.clamp(ok.sum(dim=1), min=1) if _FEAS.relax_horizon else torch.full_like(ok[:, 0], cum.shape[2])
    clear = torch.gather(cum, 2, (k - 1)[:, None, None].expand(-1, cum.shape[1], 1))[:, :, 0]  # (B, C)

    # the margin: d_safety_m, relaxed in relax_step_m steps until some candidate keeps it. As
    # relax_and_select's loop: from k0 = floor((d - best) / step) - 1 (at least 0) on, one more
    # step while best <= d - k step, the margins in float64 as the expert's (never more than
    # three steps past k0); its fallback after max_relax_steps (best below -19.5 m) is not
    # reproduced: the training targets lie in CLEARANCE_CLIP_M
    best = clear.max(dim=1, keepdim=True).values.double()  # (B, 1)
    d, step = _FEAS.d_safety_m, _FEAS.relax_step_m
    k0 = torch.clamp(torch.floor((d - best) / step) - 1.0, min=0.0)
    k_relax = k0
    for j in range(4):
        k_relax = k_relax + (best <= d - (k0 + j) * step).double()
    margin = d - k_relax * step
    feasible = clear.double() > margin  # (B, C)
    score = base + _SCORE.w_safety * torch.clamp(clear / _SCORE.safety_norm_m, 0.0, 1.0)
    return torch.argmax(torch.where(feasible, score, torch.full_like(score, -1e9)), dim=1)  # (B,) first of equals
