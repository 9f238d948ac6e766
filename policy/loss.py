"""The paper's imitation loss: 0.7 × velocity MSE + 0.3 × obstacle-proximity penalty.

Penalty (paper eq. ``loss2``): ``2·exp(−3·d_near)`` when ``d_near ≤ 0.5 m``, else 0, with
``d_near`` the distance between the *predicted path* and the nearest obstacle. Decision: the
predicted path is the straight horizontal segment the command would fly in ``horizon_s``
(from the vehicle, along the predicted unit xy velocity × v_set); spheres use the 3-D distance
from their centre to that segment minus the radius, vertical cylinders the 2-D distance minus
the radius. The distance is differentiable in the prediction, so the penalty pushes the
predicted direction away from obstacles the expert's label alone would not explain.

A path that enters an obstacle has distance 0 (decision, session 5): the signed segment
distance is clamped at 0, so the penalty is at most 2, its value at contact. Unclamped,
2·e^(−3d) grows without bound inside an obstacle: on the training split of ``data/cpu_xy`` the
expert's own labels reached 113.5, because their 1 s straight path enters an obstacle in 11.9 %
of the samples, though the expert's curved path does not. Those few samples swamped the
imitation term (``tools/label_penalty.py`` prints both figures).

The heading classifier (``StudentConfig.head="bins"``, :func:`binned_imitation_loss`) keeps the
0.7 / 0.3 split with each term in its classification form (decision, session 6): the imitation
term is the cross-entropy against the label's heading spread over the bins as a Gaussian of one
bin's width (a label between bins, or one bin off, is nearly right, not wrong), and the penalty
is its expectation under the predicted distribution, Σ_k p_k · penalty(d_k), with d_k the
distance of bin k's straight path; it pushes probability off the headings that enter an
obstacle. The velocity MSE of the decoded direction is still returned for the metrics.
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["penalty", "path_obstacle_distance", "heading_path_distance", "imitation_loss", "binned_imitation_loss", "W_VELOCITY", "W_PENALTY"]

W_VELOCITY = 0.7
W_PENALTY = 0.3


def penalty(d_near_m: Tensor) -> Tensor:
    """2·e^(−3d) for 0 ≤ d ≤ 0.5 m, 0 above; a negative (penetrating) distance counts as contact."""
    d = torch.clamp(d_near_m, min=0.0)
    return torch.where(d <= 0.5, 2.0 * torch.exp(-3.0 * d), torch.zeros_like(d))


def path_obstacle_distance(unit_xy: Tensor, v_set_m_s: Tensor, obstacles: Tensor, horizon_s: float = 1.0) -> Tensor:
    """unit_xy (B,2), v_set (B,), obstacles (B,K,5) [dx,dy,dz,r,kind] -> d_near (B,)."""
    length = (v_set_m_s * horizon_s).unsqueeze(1)  # (B,1)
    c = obstacles[..., 0:2]  # (B,K,2)
    # projection of each centre onto the segment [0, length] along unit_xy
    s = torch.clamp((c * unit_xy.unsqueeze(1)).sum(-1), min=torch.zeros_like(length), max=length)  # (B,K)
    closest = s.unsqueeze(-1) * unit_xy.unsqueeze(1)  # (B,K,2)
    dxy2 = ((c - closest) ** 2).sum(-1)
    is_cyl = obstacles[..., 4] > 0.5
    dz2 = torch.where(is_cyl, torch.zeros_like(dxy2), obstacles[..., 2] ** 2)
    d = torch.sqrt(dxy2 + dz2 + 1e-9) - obstacles[..., 3]
    return d.min(dim=1).values


def heading_path_distance(headings_rad: Tensor, v_set_m_s: Tensor, obstacles: Tensor, horizon_s: float = 1.0) -> Tensor:
    """headings (K,) rad from the course axis, v_set (B,), obstacles (B,K_obs,5) -> (B, K): each
    heading's straight path (:func:`path_obstacle_distance`) against each sample's obstacles."""
    b, k = len(obstacles), len(headings_rad)
    dirs = torch.stack([torch.cos(headings_rad), torch.sin(headings_rad)], dim=1).repeat(b, 1)  # (B·K, 2)
    return path_obstacle_distance(dirs, v_set_m_s.repeat_interleave(k), obstacles.repeat_interleave(k, dim=0),
                                  horizon_s).view(b, k)


def imitation_loss(pred_unit_xy: Tensor, label_unit_xy: Tensor, v_set_m_s: Tensor, obstacles: Tensor,
                   horizon_s: float = 1.0, w_penalty: float = W_PENALTY) -> tuple[Tensor, Tensor, Tensor]:
    """Returns (total, velocity term, penalty term), each averaged over the batch; the total is
    0.7 × velocity + ``w_penalty`` × penalty over a path of ``horizon_s``."""
    vel = ((label_unit_xy - pred_unit_xy) ** 2).sum(dim=1).mean()
    pen = penalty(path_obstacle_distance(pred_unit_xy, v_set_m_s, obstacles, horizon_s)).mean()
    return W_VELOCITY * vel + w_penalty * pen, vel, pen


def binned_imitation_loss(logits: Tensor, decoded_unit_xy: Tensor, bin_angles_rad: Tensor, label_unit_xy: Tensor,
                          v_set_m_s: Tensor, obstacles: Tensor, horizon_s: float = 1.0,
                          w_penalty: float = W_PENALTY) -> tuple[Tensor, Tensor, Tensor]:
    """logits (B,K) over headings ``bin_angles_rad`` (K,); decoded_unit_xy (B,2) the network's
    output. Returns (total, velocity MSE of the decoded direction, expected penalty), batch means;
    total = 0.7 × cross-entropy + ``w_penalty`` × expected penalty (module docstring)."""
    width = (bin_angles_rad[1] - bin_angles_rad[0]).abs()
    heading = torch.atan2(label_unit_xy[:, 1], label_unit_xy[:, 0]).clamp(bin_angles_rad[0], bin_angles_rad[-1])
    target = torch.softmax(-0.5 * ((bin_angles_rad.unsqueeze(0) - heading.unsqueeze(1)) / width) ** 2, dim=1)
    logp = torch.log_softmax(logits, dim=1)
    ce = -(target * logp).sum(dim=1).mean()
    with torch.no_grad():  # each bin's straight path against the sample's obstacles
        pen_k = penalty(heading_path_distance(bin_angles_rad, v_set_m_s, obstacles, horizon_s))  # (B, K)
    pen = (logp.exp() * pen_k).sum(dim=1).mean()
    vel = ((label_unit_xy - decoded_unit_xy) ** 2).sum(dim=1).mean()
    return W_VELOCITY * ce + w_penalty * pen, vel.detach(), pen
