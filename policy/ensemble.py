"""Test-time averaging of students: several checkpoints, and each one's left/right mirror image.

``StudentEnsemble(members, mirror)`` has a student's signature, (depth, bem, state) -> unit xy
velocity, so ``policy.export`` writes it as one ONNX graph with the same inputs, output and
preprocessing contract: the runtime and the companion load it as they load one student.

- **Members.** Every member must read the same inputs the same way: image size, state length,
  frame history and head (the bins head with the same bins, the clearance head with the same
  candidates, or the regression head). Variants may
  differ; the model's ``fusionfly.variant`` is then the members' variants joined by ``+``.
- **Mirror** (``mirror=True``). Each member also sees the mirror image of its input
  (``policy.model.mirror_inputs``, which the training's flip augmentation uses too), and its
  answer is mirrored back. The averaged policy is
  then exactly left/right symmetric (tested).
- **How answers are averaged.** Bins head: the mean of the members' (and mirror passes')
  probabilities over the headings, decoded as one student decodes its own (its most likely bin,
  refined over its neighbours): a left and a right dodge are never averaged into "straight on",
  the mode with the most probability mass wins. Regression head: the mean of the unit vectors,
  normalised. Clearance head (policy.clearance): the mean of the predicted candidate
  clearances (a mirror pass's right candidates are the left ones), then one decision.

Decision (session 25): averaging is done at test time only; each member is trained alone. On 50
validation and 50 test scenes per kind at 5 m/s (models/README.md, "Averaging students at test
time") it lifted the forest and left the static and mixed scenes where they were.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from policy.model import StudentConfig, StudentNet, mirror_inputs

__all__ = ["StudentEnsemble"]

# what every member must share: the inputs' contract and, for the bins head, the headings
_SHARED = ("image_size_px", "state_dim", "history_frames", "history_step_s", "head")
_SHARED_BINS = ("n_bins", "bin_max_rad")
_SHARED_CLEARANCE = ("cand_per_side", "cand_phi_max_rad", "cand_pieces")


class StudentEnsemble(nn.Module):
    def __init__(self, members: Sequence[StudentNet], mirror: bool = False) -> None:
        super().__init__()
        if not members:
            raise ValueError("an ensemble needs at least one student")
        first = members[0].cfg
        fields = _SHARED + {"bins": _SHARED_BINS, "clearance": _SHARED_CLEARANCE}.get(first.head, ())
        for i, m in enumerate(members[1:], start=1):
            for f in fields:
                if getattr(m.cfg, f) != getattr(first, f):
                    raise ValueError(f"ensemble member {i} has {f}={getattr(m.cfg, f)!r}, member 0 has "
                                     f"{getattr(first, f)!r}: every member must read the same inputs the same way")
        self.members = nn.ModuleList(members)
        self.mirror = bool(mirror)
        self.register_buffer("mirror_xy", torch.tensor([1.0, -1.0]), persistent=False)

    @property
    def cfg(self) -> StudentConfig:
        """The inputs' contract (the first member's config; every member shares it)."""
        return self.members[0].cfg

    @property
    def variant(self) -> str:
        names = list(dict.fromkeys(m.cfg.variant for m in self.members))
        return "+".join(names)

    def forward(self, depth: Tensor, bem: Tensor, state: Tensor) -> Tensor:
        """depth, bem: (B,3,S,S); state: (B, state_dim) -> unit xy velocity (B, 2)."""
        n = depth.shape[0]
        if self.mirror:  # one batch of 2B: the inputs, then their mirror images
            depth, bem, state = (torch.cat([x, xm]) for x, xm in zip((depth, bem, state), mirror_inputs(depth, bem, state)))
        if self.cfg.head == "clearance":  # the mean of the predicted clearances, then one decision
            return self._decide_clearance(depth, bem, state, n)
        bins = self.cfg.head == "bins"
        total = 0
        for m in self.members:
            out = m.head_output(depth, bem, state)  # (B or 2B, n_bins) logits or (.., 2)
            a = torch.softmax(out, dim=1) if bins else F.normalize(out, dim=1, eps=1e-6)
            if self.mirror:
                # a mirrored heading -h is the bins in reverse order (they are symmetric about 0);
                # a mirrored unit vector has its y negated
                a = a[:n] + (a[n:].flip(1) if bins else a[n:] * self.mirror_xy)
            total = total + a
        if bins:  # decode_bins softmaxes its input, so log(total) gives back total / its sum: the mean
            return self.members[0].decode_bins(torch.log(total))
        return F.normalize(total, dim=1, eps=1e-6)

    def _decide_clearance(self, depth: Tensor, bem: Tensor, state: Tensor, n: int) -> Tensor:
        """head="clearance": the members' (and mirror passes') predicted clearances averaged, a
        mirrored candidate being the other side's (policy.clearance.mirror_candidates)."""
        from policy.clearance import mirror_candidates

        first = self.members[0]
        total = 0
        for m in self.members:
            c = m.clearances(m.head_output(depth, bem, state))  # (B or 2B, C, J)
            if self.mirror:
                c = 0.5 * (c[:n] + mirror_candidates(c[n:], m.cfg.cand_per_side))
            total = total + c
        total = total / len(self.members)
        return first.decode_clearance(total.flatten(1), state[:n])
