#!/usr/bin/env python3
"""Can one depth frame tell which headings are blocked? A perception probe on a dataset.

The student fails mostly by flying into obstacles it can see (models/README.md). This asks
whether the frame carries what a dodge needs: the small CNN backbone of ``policy.model`` (one
depth channel, no state) learns, for each of the bins head's 23 headings, whether the straight
1 s path at v_set along it passes within ``--clearance`` of an obstacle (the same path distance
as the loss's penalty, ``policy.loss.path_obstacle_distance``, from the recorded nearest
obstacles). Training and validation split by scene as ``tools/train`` does, left/right mirror
augmentation. It prints, on the validation scenes, each heading's accuracy against the
majority-class rate, then for the straight heading the share predicted blocked by the path's
clearance and, for the blocked ones, by how far ahead the blocking obstacle's centre is.

    .venv/bin/python tools/blocked_probe.py --data data/s12_150 [--epochs 3] [--channel bem] [--size 96]

``--size`` area-resamples the stored frames first, so one dataset compares two resolutions on
the same samples (the ``cpu`` preset's 96 px against the paper's 224 px).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy.dataset import load_manifest, load_shards  # noqa: E402
from policy.loss import heading_path_distance  # noqa: E402
from policy.model import BACKBONE_STRIDE_PX, BACKBONES, StudentConfig, make_backbone  # noqa: E402
from policy.train import split_by_scene  # noqa: E402


def path_clearance_m(obstacles: np.ndarray, v_set_m_s: np.ndarray, headings_rad: torch.Tensor,
                     horizon_s: float) -> np.ndarray:
    """(N, K) clearance of each heading's straight path over ``horizon_s`` (policy.loss)."""
    return heading_path_distance(headings_rad, torch.from_numpy(v_set_m_s), torch.from_numpy(obstacles), horizon_s).numpy()


class Probe(nn.Module):
    def __init__(self, size_px: int, n_out: int) -> None:
        super().__init__()
        self.features = make_backbone("small_cnn")  # (B, 3, S, S) -> (B, 64, S/32, S/32)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(BACKBONES["small_cnn"] * (size_px // BACKBONE_STRIDE_PX["small_cnn"]) ** 2, 128),
                                  nn.ReLU(), nn.Linear(128, n_out))

    def forward(self, img: torch.Tensor) -> torch.Tensor:  # (B, S, S) -> (B, n_out) logits
        return self.head(self.features(img.unsqueeze(1).expand(-1, 3, -1, -1)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="dataset folder written by tools/collect")
    ap.add_argument("--channel", choices=("depth", "bem"), default="depth")
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--clearance", type=float, default=0.3, help="m: a path closer than this is blocked")
    ap.add_argument("--horizon", type=float, default=1.0, help="s of straight path at v_set")
    ap.add_argument("--size", type=int, default=None, help="px: resample the frames to this (a multiple of 32)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    manifest = load_manifest(a.data)
    size = a.size or manifest.image_size_px
    if size % 32:
        ap.error(f"--size must be a multiple of 32, got {size}")
    train_names, val_names = split_by_scene(manifest.shards, 0.15, a.seed)
    shards = load_shards(manifest)
    headings = StudentConfig(head="bins").bin_angles_rad()

    def split(names):
        cat = lambda key: np.concatenate([shards[n][key] for n in names if n in shards])  # noqa: E731
        x, obstacles, v = cat(a.channel), cat("obstacles"), cat("meta")[:, 3].copy()
        if size != manifest.image_size_px:
            x = np.stack([cv2.resize(f.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA) for f in x])
        return x, obstacles, v, path_clearance_m(obstacles, v, headings, a.horizon)  # (N, K) m

    x_tr, _, _, clear_tr = split(train_names)
    x_va, obs_va, v_va, clear_va = split(val_names)
    y_tr, y_va = clear_tr < a.clearance, clear_va < a.clearance
    print(f"{len(x_tr)} training and {len(x_va)} validation samples ({len(val_names)} flights), {size} px {a.channel}")
    net = Probe(size, len(headings))
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3)
    loss_fn = nn.BCEWithLogitsLoss()

    def predict() -> np.ndarray:
        net.eval()
        with torch.no_grad():
            p = [torch.sigmoid(net(torch.from_numpy(x_va[i:i + 256].astype(np.float32)))).numpy()
                 for i in range(0, len(x_va), 256)]
        net.train()
        return np.concatenate(p) > 0.5

    for epoch in range(a.epochs):
        t0 = time.perf_counter()
        order = rng.permutation(len(x_tr))
        for i in range(0, len(order) - 63, 64):
            idx = np.sort(order[i:i + 64])
            x, y = torch.from_numpy(x_tr[idx].astype(np.float32)), torch.from_numpy(y_tr[idx].astype(np.float32))
            flip = torch.from_numpy(rng.random(len(idx)) < 0.5)  # the mirror image: headings reversed
            x[flip], y[flip] = x[flip].flip(-1), y[flip].flip(-1)
            loss = loss_fn(net(x), y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        print(f"epoch {epoch + 1}: {time.perf_counter() - t0:.0f} s", flush=True)
    pred = predict()
    base = np.maximum(y_va.mean(0), 1 - y_va.mean(0))
    print("heading (rad)   accuracy   majority class")
    for k, h in enumerate(headings.tolist()):
        print(f"{h:+13.2f}   {np.mean(pred[:, k] == y_va[:, k]):8.3f}   {base[k]:14.3f}")
    mid = len(headings) // 2
    d = clear_va[:, mid]
    print(f"straight heading, predicted blocked by the path's clearance (blocked: < {a.clearance} m):")
    for lo, hi in ((-np.inf, 0.0), (0.0, 0.15), (0.15, 0.3), (0.3, 0.45), (0.45, 0.7), (0.7, 1.5), (1.5, np.inf)):
        s = (d > lo) & (d <= hi) if np.isfinite(lo) else d <= hi
        if s.any():
            print(f"  ({lo:g}, {hi:g}] m: {s.sum():5d} samples, {np.mean(pred[s, mid]):.3f} predicted blocked")
    # the obstacle nearest the straight path, for the paths that enter one: how far ahead is it?
    one = path_clearance_m(obs_va.reshape(-1, 1, 5), np.repeat(v_va, obs_va.shape[1]), headings[mid:mid + 1],
                           a.horizon).reshape(len(obs_va), -1)
    x_ahead = obs_va[np.arange(len(obs_va)), one.argmin(1), 0]
    print("straight paths that enter an obstacle, predicted blocked by the obstacle centre's distance ahead:")
    for lo, hi in ((0, 2), (2, 3.5), (3.5, np.inf)):
        s = (d <= 0) & (x_ahead > lo) & (x_ahead <= hi)
        if s.any():
            print(f"  ({lo:g}, {hi:g}] m: {s.sum():5d} samples, {np.mean(pred[s, mid]):.3f} predicted blocked")
    return 0


if __name__ == "__main__":
    sys.exit(main())
