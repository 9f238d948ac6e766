#!/usr/bin/env python3
"""How the imitation loss's terms score the expert's own labels on a dataset.

For the training and validation splits of ``tools/train`` (by scene, the same seed): the
velocity MSE of a constant prediction (the mean label) and of flying straight, and the penalty
term (``policy.loss``) of the labels and of flying straight for several path horizons. A penalty
the labels themselves pay is a term the network cannot lower by imitating the expert. The last
two columns: the share of label paths that enter an obstacle (signed distance < 0, where the
penalty is clamped at its contact value 2) and the largest penalty the unclamped formula
2·e^(−3d) would give.

    .venv/bin/python tools/label_penalty.py --data data/cpu [--horizons 0.1,0.2,0.5,1.0]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy.dataset import load_manifest, load_shards  # noqa: E402
from policy.loss import path_obstacle_distance, penalty  # noqa: E402
from policy.train import TrainConfig, InMemorySamples, split_by_scene  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="dataset folder written by tools/collect")
    ap.add_argument("--size", type=int, default=96, help="the dataset's image size, px")
    ap.add_argument("--horizons", default="0.1,0.2,0.5,1.0", help="penalty path horizons, s, comma separated")
    a = ap.parse_args()
    defaults = TrainConfig(dataset_dir=a.data, out_dir=Path("."))
    manifest = load_manifest(a.data, image_size_px=a.size)
    train_names, val_names = split_by_scene(manifest.shards, defaults.val_fraction, defaults.seed)
    shards = load_shards(manifest)
    print(f"{'split':6} {'n':>6} {'MSE const':>9} {'MSE straight':>12} {'horizon s':>9} {'penalty labels':>14} {'penalty straight':>16} {'labels enter':>12} {'unclamped max':>13}")
    for split, names in (("train", train_names), ("val", val_names)):
        data = InMemorySamples({n: shards[n] for n in names if n in shards})
        if len(data) == 0:
            continue
        label, obs = torch.from_numpy(data.label), torch.from_numpy(data.obstacles)
        v_set = torch.from_numpy(data.meta[:, 3].copy())
        straight = torch.tensor([1.0, 0.0]).expand_as(label).contiguous()
        mse_const = ((label - label.mean(0)) ** 2).sum(1).mean().item()
        mse_straight = ((label - straight) ** 2).sum(1).mean().item()
        for h in (float(x) for x in a.horizons.split(",")):
            d_label = path_obstacle_distance(label, v_set, obs, horizon_s=h)
            pen_label = penalty(d_label).mean().item()
            enter = (d_label < 0).float().mean().item()
            unclamped = 2.0 * torch.exp(-3.0 * d_label.min()).item()
            pen_straight = penalty(path_obstacle_distance(straight, v_set, obs, horizon_s=h)).mean().item()
            print(f"{split:6} {len(data):6d} {mse_const:9.4f} {mse_straight:12.4f} {h:9.2f} {pen_label:14.3f} {pen_straight:16.3f} {100 * enter:11.1f}% {unclamped:13.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
