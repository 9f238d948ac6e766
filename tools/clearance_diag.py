#!/usr/bin/env python3
"""How well does a clearance-head student predict its candidates' clearances, and where do its choices go wrong?

On the validation split of the checkpoint's ``tools/train`` run (its fraction and seed, read
from ``train_info.json`` beside the checkpoint, ``policy.train.run_split``; ``--seed`` and ``--val-fraction`` otherwise), for
a ``--head clearance`` checkpoint (policy.clearance):

1. R² per path piece of the predicted clearances against the recorded ones (the recorded ones
   clipped to ``CLEARANCE_CLIP_M``, as training clips its targets), and the mean absolute error;
2. for the student's decision and for the labeller's rule on the recorded clearances: the share
   of samples whose chosen candidate is blocked (a recorded clearance <= 0 m on some piece: the
   ``val_chosen_blocked`` and ``val_label_blocked`` of ``metrics.csv``), and the share first
   blocked on each piece;
3. the same rule on altered predictions: every clearance lowered by 0.1, 0.2 and 0.3 m, and each
   candidate's clearance taken as the least of its own and its two neighbours' in heading. If
   a margin fixed the blocked choices, the lowered predictions would pick fewer blocked ones.

Session 27 printed these figures with development scripts (models/README.md, "A finer token
grid and longer training for the clearance head"); this tool is those scripts, committed.

    .venv/bin/python tools/clearance_diag.py --data data/s27_dag --checkpoint runs/s27/clear_s16_dag/epoch_002.pt
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy.clearance import CLEARANCE_CLIP_M, blocked_share, decide_index  # noqa: E402
from policy.dataset import load_manifest, load_shards  # noqa: E402
from policy.export import checkpoints_camera, load_student  # noqa: E402
from policy.train import InMemorySamples, run_split, split_by_scene  # noqa: E402

LOWERED_M = (0.1, 0.2, 0.3)


def r2_per_piece(pred: np.ndarray, true: np.ndarray) -> list[float]:
    """(N, C, J) predictions and targets -> J values of 1 - SSE / SST over samples and candidates."""
    return [float(1.0 - ((pred[..., j] - true[..., j]) ** 2).mean() / true[..., j].var()) for j in range(true.shape[2])]


def first_blocked_piece(true_of_chosen: Tensor) -> Tensor:
    """(B, J) recorded clearances of the chosen candidates -> (B,) the first piece at or below 0 m, -1 if none."""
    blocked = true_of_chosen <= 0.0
    return torch.where(blocked.any(1), blocked.float().argmax(1), torch.full((len(blocked),), -1, dtype=torch.long))


def neighbour_min(p: Tensor, n_per_side: int) -> Tensor:
    """(B, C, J) clearances -> each candidate's least of its own and its two neighbours' in heading.
    Candidates are CandidateGeometry's: right 0..n-1 (0 straight), then left n..2n-1 (n straight
    too), so in heading order they run left far .. straight .. right far; the left straight copy
    takes the straight one's value."""
    n = n_per_side
    order = list(range(2 * n - 1, n, -1)) + list(range(n))  # left far .. left nearest, straight, right ..
    q = p[:, order]
    lo = torch.minimum(q, torch.cat([q[:, :1], q[:, :-1]], 1))
    lo = torch.minimum(lo, torch.cat([q[:, 1:], q[:, -1:]], 1))
    out = p.clone()
    out[:, order] = lo
    out[:, n] = out[:, 0]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="the dataset the checkpoint was trained on")
    ap.add_argument("--checkpoint", type=Path, required=True, help="a tools/train checkpoint of a --head clearance student")
    ap.add_argument("--seed", type=int, help="the run's split seed (default: its train_info.json's, else tools/train's)")
    ap.add_argument("--val-fraction", type=float, help="the run's validation fraction (default: as --seed)")
    ap.add_argument("--batch", type=int, default=256)
    a = ap.parse_args()
    torch.set_num_threads(2)
    net = load_student(a.checkpoint)
    if net.cfg.head != "clearance":
        raise SystemExit(f"{a.checkpoint}: head {net.cfg.head!r}; this tool reads clearance-head students")
    seed, fraction = run_split(a.checkpoint)
    seed = seed if a.seed is None else a.seed
    fraction = fraction if a.val_fraction is None else a.val_fraction
    manifest = load_manifest(a.data, image_size_px=net.cfg.image_size_px, camera=checkpoints_camera([a.checkpoint]))
    _, val = split_by_scene(manifest.shards, fraction, seed)
    va = InMemorySamples(load_shards(manifest, names=val), net.cfg.state_dim, net.cfg.history_frames, net.cfg.history_step_s)
    if va.cand is None:
        raise SystemExit(f"{a.data}: its validation shards have no cand.npy (collected before session 26?)")
    cpu = torch.device("cpu")
    preds, states = [], []
    with torch.no_grad():
        for i in range(0, len(va), a.batch):
            d, b, st, *_ = va.batch(np.arange(i, min(i + a.batch, len(va))), None, cpu)
            preds.append(net.clearances(net.head_output(d, b, st)))
            states.append(st)
    pred, state = torch.cat(preds), torch.cat(states)
    true = torch.from_numpy(np.clip(va.cand, *CLEARANCE_CLIP_M).astype(np.float32))
    geom, headings = net.cand_geom, net.cand_headings
    r2 = r2_per_piece(pred.numpy(), true.numpy())
    print(f"{len(va)} validation samples of {len(val)} flights (split seed {seed}, fraction {fraction:g}); "
          f"{geom.n_candidates} candidates x {geom.pieces} pieces")
    print("R² per piece:", " ".join(f"{x:.3f}" for x in r2))
    print("mean |error| per piece, m:", " ".join(f"{x:.3f}" for x in (pred - true).abs().mean((0, 1)).tolist()))
    print(f"\n{'decision':>26} {'blocked':>8}  first blocked on piece 1..{geom.pieces}")
    rows = [("student", pred)] + [(f"student, {m:g} m lower", pred - m) for m in LOWERED_M] + [
        ("student, neighbour min", neighbour_min(pred, geom.n_per_side)), ("rule on recorded", true)]
    for name, p in rows:
        j = decide_index(p, state, headings, geom)
        first = first_blocked_piece(true[torch.arange(len(j)), j])
        shares = " ".join(f"{float((first == k).float().mean()):.3f}" for k in range(geom.pieces))
        print(f"{name:>26} {blocked_share(j, true):8.4f}  {shares}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
