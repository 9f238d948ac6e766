#!/usr/bin/env python3
"""Does a student checkpoint dodge the way its labels do? On the validation split of ``tools/train``.

For every 3rd validation sample: the share of samples where the predicted lateral (y) component
has the sign of the label's, and the mean |y| of both, by the label's |y|; then the correlation
of predicted and label y per speed. A network that cannot tell left from right scores about
0.5 sign agreement; one that averages "left" and "right" shrinks its |y|.

Without ``--checkpoint`` it describes the labels themselves, per kind of flight (the expert's
own, noise-free or noisy, and DAgger's): how often the label's dodge changes side within one
flight (a sign change between successive labels with |y| > 0.3, ignoring the ones in between),
and the share of labels with |y| >= 0.5. Labels that change side many times a second cannot be
predicted from one frame (models/README.md, "Why the student stays far from the expert").

    .venv/bin/python tools/dodge_agreement.py --data data/cpu_xy --checkpoint runs/cpu_xy/e9.pt
    .venv/bin/python tools/dodge_agreement.py --data data/cpu_xy
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy.dataset import load_manifest, load_shards  # noqa: E402
from policy.export import checkpoints_camera, load_student  # noqa: E402
from policy.train import InMemorySamples, run_split, split_by_scene  # noqa: E402


def side_changes(label_y: np.ndarray, threshold: float = 0.3) -> int:
    """Sign changes between successive labels with |y| > threshold (the others are skipped)."""
    s = np.sign(label_y[np.abs(label_y) > threshold])
    return int(np.count_nonzero(s[1:] != s[:-1]))


def label_statistics(manifest) -> int:
    groups: dict[str, list[tuple[int, float, int, int]]] = {}
    info_of = {s["name"]: s for s in manifest.shards}
    for name, arrays in load_shards(manifest).items():
        info = info_of[name]
        kind = "dagger" if "_dagger" in name else (  # policy.collect.Job.name
            "expert, noise-free" if info.get("repeat", 0) == 0 else "expert, noisy")
        y, t = np.asarray(arrays["label"])[:, 1], np.asarray(arrays["meta"])[:, 0]
        groups.setdefault(kind, []).append((side_changes(y), float(t[-1] - t[0]) if len(t) > 1 else 0.0,
                                            int(np.count_nonzero(np.abs(y) >= 0.5)), len(y)))
    print(f"{'flights':>22} {'n':>5} {'side changes / flight':>21} {'per s':>6} {'|y| >= 0.5':>10}")
    for kind, rows in sorted(groups.items()):
        ch, dur, big, n = (np.array(c, float) for c in zip(*rows))
        print(f"{kind:>22} {len(rows):5d} {ch.mean():21.2f} {ch.sum() / max(dur.sum(), 1e-9):6.2f} {big.sum() / n.sum():10.2f}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--checkpoint", type=Path, help="a tools/train checkpoint; without one, label statistics")
    a = ap.parse_args()
    if a.checkpoint is None:
        return label_statistics(load_manifest(a.data))
    torch.set_num_threads(1)
    net = load_student(a.checkpoint)
    manifest = load_manifest(a.data, image_size_px=net.cfg.image_size_px, camera=checkpoints_camera([a.checkpoint]))
    seed, fraction = run_split(a.checkpoint)  # the run's own validation scenes (policy.train)
    _, val = split_by_scene(manifest.shards, fraction, seed)
    data = InMemorySamples(load_shards(manifest, names=val), net.cfg.state_dim, net.cfg.history_frames,
                           net.cfg.history_step_s)
    idx = np.arange(0, len(data), 3)
    preds = []
    with torch.no_grad():
        for i in range(0, len(idx), 64):
            d, b, st, *_ = data.batch(idx[i:i + 64], None, torch.device("cpu"))
            preds.append(net(d, b, st).numpy())
    pred, label, speed = np.concatenate(preds), data.label[idx], data.meta[idx, 3]
    print(f"{'|label y|':>12} {'n':>6} {'sign agrees':>11} {'mean |pred y|':>13} {'mean |label y|':>14}")
    for lo, hi in ((0.0, 0.2), (0.2, 0.5), (0.5, 1.01)):
        sel = (np.abs(label[:, 1]) >= lo) & (np.abs(label[:, 1]) < hi)
        agree = float(np.mean(np.sign(pred[sel, 1]) == np.sign(label[sel, 1])))
        print(f"{f'[{lo}, {hi:.1f})':>12} {int(sel.sum()):6d} {agree:11.2f} {np.abs(pred[sel, 1]).mean():13.2f} "
              f"{np.abs(label[sel, 1]).mean():14.2f}")
    for v in np.unique(speed):
        s = speed == v
        print(f"{v:g} m/s: corr(pred y, label y) = {np.corrcoef(pred[s, 1], label[s, 1])[0, 1]:.3f} (n = {int(s.sum())})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
