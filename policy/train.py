"""Training: presets, a seeded loop with validation by scene, checkpoints with resume, metrics.

Presets (``PRESETS``):
- ``cpu``: what this 2-core machine trains in about two hours: 96×96 px images, a few hundred
  flights, 12 epochs, batch 32, the heading-classifier head (``head="bins"``, policy.model).
  Smaller resolution and the head are the stated deviations.
- ``paper``: 224×224 px, 1000 trajectories from 50 scenes, 60 epochs, batch 64; CUDA with mixed
  precision where a GPU exists.
Both show the network only v_set, the altitude error and (since session 6) the lateral offset
across the course of the state (``state_inputs="speed_alt_y"``,
see :class:`policy.model.StudentConfig`): fed the velocity and attitude, the cpu student learned
to repeat its own motion (0 of 20 validation flights, no farther than flying straight).

Outputs in ``out_dir``: ``checkpoint.pt`` (model, optimiser, epoch, RNG states; rewritten
atomically each epoch; ``resume=True`` continues from it), ``best.pt`` (lowest validation loss),
``metrics.csv`` (one row per epoch) and ``loss_curve.png``; with ``keep_epochs`` also
``epoch_NNN.pt`` for each epoch (validation loss is not closed-loop success: pick among them by
flying, ``tools/evaluate --split val``). Every checkpoint and ``train_info.json`` keep the
dataset's native camera under ``"camera"`` (session 31, ``policy.camera_contract``), which
``tools/export`` writes into the model's contract. ``init_from`` starts the model from another run's
tensors where name and shape match (a new head on trained backbones; the other run's camera
is not checked: features may be fine-tuned on another camera's frames).
"""
from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from policy.clearance import CLEARANCE_CLIP_M, LABELLER_PRESET, blocked_share, decide_index, heading_xy, mirror_candidates
from policy.dataset import load_manifest, load_shards
from policy.features import STATE_DIM
from policy.history import lag_indices
from policy.loss import binned_imitation_loss, imitation_loss
from policy.model import StudentConfig, StudentNet, load_backbone_weights, mirror_inputs

__all__ = ["TrainConfig", "PRESETS", "train", "split_by_scene", "run_split", "init_from_checkpoint", "InMemorySamples",
           "batch_loss", "late_sample_weights", "lr_at_step"]

TRAIN_INFO = "train_info.json"  # a run's config and sample counts, beside its checkpoints (train, run_split)


@dataclass(frozen=True)
class TrainConfig:
    dataset_dir: Path
    out_dir: Path
    model: StudentConfig = field(default_factory=StudentConfig)
    epochs: int = 12
    batch_size: int = 32
    lr: float = 3e-4
    weight_decay: float = 1e-4
    val_fraction: float = 0.15
    seed: int = 0
    flip_augment: bool = True  # mirror left/right (evfly does)
    backbone_weights: Path | None = None
    device: str = "auto"  # auto | cpu | cuda
    max_steps_per_epoch: int | None = None
    num_threads: int | None = None
    penalty_horizon_s: float = 1.0  # the predicted path the loss's penalty term checks (policy.loss)
    penalty_weight: float = 0.3  # the paper's 0.3
    init_from: Path | None = None  # a checkpoint whose tensors of matching name and shape start the model (fine-tuning)
    keep_epochs: bool = False  # also keep each epoch's weights as epoch_NNN.pt (closed-loop checkpoint choice)
    # the last late_window_s of every flight that ended in a collision (expert or DAgger) is drawn
    # late_weight times as often as the other samples: an epoch's batches are then drawn with
    # replacement, each sample with probability proportional to its weight (late_sample_weights).
    # 1.0 (default): every sample once per epoch in a random order, as before (not in the paper:
    # tools/takeover found the student's flights lost in their last second, models/README.md)
    late_weight: float = 1.0
    late_window_s: float = 2.0
    # None (default): the learning rate stays lr. A value: cosine decay from lr at the run's first
    # step to lr_min at its last (epochs x steps per epoch), as nanoGPT does without the warm-up;
    # a resumed run continues the same curve (lr_at_step). Not in the paper, which gives no schedule.
    lr_min: float | None = None
    # head="clearance" (session 26): None (default) regresses the clearances with a Huber loss
    # (about their median); a value q in (0, 1) with the pinball loss of quantile q instead, so
    # that q < 0.5 predicts low where the frame leaves a clearance uncertain and the decision's
    # argmax prefers candidates that are surely free (models/README.md, "The clearance head")
    clearance_quantile: float | None = None

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0:
            raise ValueError("epochs, batch_size must be >= 1 and lr > 0")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if not (self.penalty_horizon_s > 0 and self.penalty_weight >= 0):
            raise ValueError("penalty_horizon_s must be > 0 and penalty_weight >= 0")
        if not (self.late_weight >= 1.0 and self.late_window_s > 0):
            raise ValueError(f"late_weight must be >= 1 and late_window_s > 0, got {self.late_weight}, {self.late_window_s}")
        if self.clearance_quantile is not None and not 0.0 < self.clearance_quantile < 1.0:
            raise ValueError(f"clearance_quantile must be in (0, 1), got {self.clearance_quantile}")
        if self.clearance_quantile is not None and self.model.head != "clearance":
            raise ValueError(f"clearance_quantile is for head='clearance', not head={self.model.head!r}")
        if self.lr_min is not None and not 0.0 <= self.lr_min <= self.lr:
            raise ValueError(f"lr_min must be in [0, lr = {self.lr}], got {self.lr_min}")


NO_CLEARANCES = ("head='clearance' needs the labeller's candidate clearances (cand.npy) in every shard; this "
                 "dataset has shards without them (collected before session 26?): collect a new one")
CLEARANCE_HUBER_M = 0.1  # head="clearance": the Huber loss is quadratic below 0.1 m of error (a margin step is 0.2 m)

PRESETS = {
    # both feed the network only v_set, the altitude error and the course y of the state (StudentConfig.state_inputs)
    # cpu: the heading classifier (head="bins"): bigger dodges, more often on the label's side; its
    # closed-loop successes were within the noise of the regression student's (models/README.md);
    # paper: the paper's regression head
    "cpu": dict(model=StudentConfig(image_size_px=96, state_inputs="speed_alt_y", head="bins"), epochs=12, batch_size=32),
    "paper": dict(model=StudentConfig(image_size_px=224, state_inputs="speed_alt_y"), epochs=60, batch_size=64),
}


def lr_at_step(cfg: TrainConfig, step: int, total_steps: int) -> float:
    """The learning rate of global step ``step`` (0-based) of a run of ``total_steps``: ``cfg.lr``
    throughout without ``lr_min``, else the cosine from ``cfg.lr`` (step 0) to ``lr_min`` (the last step)."""
    if cfg.lr_min is None or total_steps <= 1:
        return cfg.lr
    frac = min(max(step / (total_steps - 1), 0.0), 1.0)
    return cfg.lr_min + 0.5 * (cfg.lr - cfg.lr_min) * (1.0 + math.cos(math.pi * frac))


def split_by_scene(shards: list[dict], val_fraction: float, seed: int) -> tuple[list[str], list[str]]:
    """Whole scenes go to validation (no scene contributes to both sides)."""
    scenes = sorted({s["scene"] for s in shards})
    rng = np.random.default_rng(seed)
    n_val = int(round(len(scenes) * val_fraction)) if len(scenes) > 1 else 0
    if val_fraction > 0 and len(scenes) > 1:
        n_val = max(1, n_val)
    val_scenes = set(rng.permutation(scenes)[:n_val].tolist())
    train = [s["name"] for s in shards if s["scene"] not in val_scenes]
    val = [s["name"] for s in shards if s["scene"] in val_scenes]
    return train, val


def run_split(checkpoint: str | Path) -> tuple[int, float]:
    """(seed, val_fraction) of the run that wrote ``checkpoint``, from the ``train_info.json``
    :func:`train` writes beside it (its values as strings); TrainConfig's defaults where the run
    left none. A tool that scores a checkpoint on "its" validation scenes calls
    ``split_by_scene(shards, fraction, seed)`` with these."""
    defaults = TrainConfig(dataset_dir=Path("."), out_dir=Path("."))
    info = Path(checkpoint).parent / TRAIN_INFO
    cfg = json.loads(info.read_text()).get("train_config", {}) if info.exists() else {}
    return int(cfg.get("seed", defaults.seed)), float(cfg.get("val_fraction", defaults.val_fraction))


def late_sample_weights(shards: dict[str, dict[str, np.ndarray]], outcomes: dict[str, str], weight: float,
                        window_s: float) -> np.ndarray:
    """One weight per sample, in the order InMemorySamples concatenates ``shards``: ``weight``
    for the samples within ``window_s`` of the last one of a flight whose outcome was
    ``collision``, 1 for the others."""
    out = []
    for name, s in shards.items():
        t = np.asarray(s["meta"][:, 0], dtype=np.float64)
        w = np.ones(len(t))
        if outcomes.get(name) == "collision" and len(t):
            w[t >= t[-1] - window_s] = weight
        out.append(w)
    return np.concatenate(out) if out else np.zeros(0)


class InMemorySamples:
    """Concatenated in-memory view of shards (N small enough for RAM at the training size)."""

    def __init__(self, shards: dict[str, dict[str, np.ndarray]], state_dim: int = STATE_DIM,
                 history_frames: int = 1, history_step_s: float = 0.0) -> None:
        """``state_dim``: keep the first n state features (the model's; features are only appended).
        ``history_frames`` / ``history_step_s``: the model's frame history (policy.history);
        each shard is one flight, so a sample's earlier frames come from its own shard."""
        cat = lambda k: np.concatenate([s[k] for s in shards.values()]) if shards else np.zeros((0, 1))  # noqa: E731
        self.depth, self.bem = cat("depth"), cat("bem")
        self.state = np.ascontiguousarray(cat("state")[:, :state_dim])
        self.label, self.obstacles, self.meta = cat("label"), cat("obstacles"), cat("meta")
        # the labeller's candidate clearances (N, C, J), where every shard has them (head="clearance")
        # (a shard of no samples has no cand.npy: policy.dataset.ShardWriter.write)
        has = [s for s in shards.values() if len(s["label"])]
        self.cand = np.concatenate([s["cand"] for s in has]) if has and all("cand" in s for s in has) else None
        self.history_frames = history_frames
        rows, start = [], 0
        for name, s in shards.items():
            try:
                rows.append(start + lag_indices(s["meta"][:, 0], history_frames, history_step_s))
            except ValueError as e:
                raise ValueError(f"shard {name}: {e}") from None
            start += len(s["label"])
        self.frame_rows = np.concatenate(rows) if rows else np.zeros((0, history_frames), np.int64)  # (N, frames)

    def __len__(self) -> int:
        return len(self.label)

    def batch(self, idx: np.ndarray, flip: np.ndarray | None, device: torch.device):
        rows = self.frame_rows[idx]  # (B, frames): the sample itself, then its earlier frames

        def frames(a: np.ndarray) -> torch.Tensor:  # (B, frames, S, S) float32
            return torch.from_numpy(a[rows.reshape(-1)].astype(np.float32).reshape(*rows.shape, *a.shape[1:]))

        d, b = frames(self.depth), frames(self.bem)
        st = torch.from_numpy(self.state[idx].copy())
        lab = torch.from_numpy(self.label[idx].copy())
        obs = torch.from_numpy(self.obstacles[idx].copy())
        vset = torch.from_numpy(self.meta[idx, 3].copy())
        if flip is not None and flip.any():
            f = torch.from_numpy(flip)
            d[f], b[f], st[f] = mirror_inputs(d[f], b[f], st[f])  # the mirror-image flight's inputs
            lab[f, 1] *= -1
            obs[f, :, 1] *= -1
        if self.history_frames == 1:  # (B, 1, S, S): one frame repeated to the 3 channels
            d3, b3 = d.expand(-1, 3, -1, -1), b.expand(-1, 3, -1, -1)
        else:
            d3, b3 = d, b
        return [t.to(device) for t in (d3, b3, st, lab, obs, vset)]


    def candidates(self, idx: np.ndarray, flip: np.ndarray | None, device: torch.device) -> torch.Tensor:
        """(B, C, J) targets of head="clearance", mirrored where ``flip`` is (the same flip as :meth:`batch`)."""
        if self.cand is None:
            raise ValueError(NO_CLEARANCES)
        c = torch.from_numpy(self.cand[idx].astype(np.float32))
        if flip is not None and flip.any():
            f = torch.from_numpy(flip)
            c[f] = mirror_candidates(c[f], c.shape[1] // 2)
        return c.to(device)


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def batch_loss(model: StudentNet, d, b, st, lab, obs, vset, horizon_s: float = 1.0, w_penalty: float = 0.3,
               amp: bool = False, cand: torch.Tensor | None = None, quantile: float | None = None,
               out: torch.Tensor | None = None, decided: torch.Tensor | None = None):
    """(total, velocity MSE, penalty) of one batch, in the form the model's head calls for (policy.loss).
    head="clearance": (the clearances' Huber loss, or with ``quantile`` their pinball loss; the
    MSE of the ``decided`` candidates' velocity, NaN without them; 0), ``cand`` the targets
    (:func:`clearance_loss`). ``out``: the head's output for these inputs where the caller has
    it already."""
    if out is None:
        with torch.autocast(device_type=d.device.type, dtype=torch.float16, enabled=amp):
            out = model.head_output(d, b, st)
        out = out.float()
    if model.cfg.head == "clearance":
        if cand is None:
            raise ValueError("head='clearance' needs the candidate clearances (cand) of the batch")
        return clearance_loss(model, out, lab, cand, quantile, decided)
    if model.cfg.head == "bins":
        return binned_imitation_loss(out, model.decode_bins(out), model.bin_angles, lab, vset, obs, horizon_s, w_penalty)
    pred = torch.nn.functional.normalize(out, dim=1, eps=1e-6)
    return imitation_loss(pred, lab, vset, obs, horizon_s, w_penalty)


def clearance_loss(model: StudentNet, out: torch.Tensor, lab, cand: torch.Tensor, quantile: float | None = None,
                   decided: torch.Tensor | None = None):
    """(Huber(predicted, clipped target clearances), MSE(decided velocity, label), 0): the
    clearance head learns the clearances; its decision (policy.clearance) has no gradient.
    ``decided``: the (B,) candidate indices the decision chose for these outputs
    (policy.clearance.decide_index, which validation computes once for this and for
    ``val_chosen_blocked``); the velocity error is their headings' against the labels, as the
    other heads report theirs, and NaN without them (a training step decides nothing).
    ``quantile``: the pinball loss of that quantile instead of the Huber loss
    (TrainConfig.clearance_quantile)."""
    lo, hi = CLEARANCE_CLIP_M
    pred = model.clearances(out)
    target = cand.clamp(lo, hi)
    if quantile is None:
        loss = F.smooth_l1_loss(pred, target, beta=CLEARANCE_HUBER_M)
    else:
        e = target - pred
        loss = torch.maximum(quantile * e, (quantile - 1.0) * e).mean()
    if decided is None:
        vel = torch.full((), math.nan, device=out.device)
    else:
        with torch.no_grad():
            vel = ((heading_xy(model.cand_headings[decided]) - lab) ** 2).sum(dim=1).mean()
    return loss, vel, torch.zeros((), device=out.device)


def check_clearance_data(shards: list[dict], model: StudentConfig, *samples: "InMemorySamples") -> None:
    """head="clearance": every sample set has candidate clearances of the model's shape, and
    every shard was labelled by the labeller whose rule ``policy.clearance.decide`` makes: SPS
    in xy with the model's cone and samples and no other option than the view."""
    geom = model.candidates()
    for data in samples:
        if len(data) == 0:
            continue
        if data.cand is None:
            raise ValueError(NO_CLEARANCES)
        if data.cand.shape[1:] != (geom.n_candidates, geom.pieces):
            raise ValueError(f"the dataset's candidate clearances are {data.cand.shape[1:]} per sample; the model's "
                             f"head expects ({geom.n_candidates}, {geom.pieces}) (cand_per_side, cand_pieces)")
    for s in shards:
        opts = dict(s.get("expert_options", {}))
        phi = opts.pop("phi_max_rad", LABELLER_PRESET["phi_max_rad"])
        n = opts.pop("n_per_direction", LABELLER_PRESET["n_per_direction"])
        opts.pop("view", None), opts.pop("view_memory_s", None)  # which obstacles it sees, not how it decides
        if (s.get("policy"), s.get("expert_directions")) != ("sps", "xy") or opts or \
                not math.isclose(float(phi), geom.phi_max_rad) or int(n) != geom.n_per_side:
            raise ValueError(f"shard {s['name']}: labelled by {s.get('policy')!r} ({s.get('expert_directions')!r}, options "
                             f"{s.get('expert_options', {})}), but head='clearance' decides as SPS in xy with "
                             f"phi_max_rad={geom.phi_max_rad} and n_per_direction={geom.n_per_side} and no other option")


def init_from_checkpoint(model: StudentNet, path: Path) -> tuple[int, int]:
    """Copy a checkpoint's tensors into ``model`` where name and shape match (e.g. a regression
    student's backbones and attention into a bins student). A weight matrix that gained input
    columns (a state MLP fed appended features) gets the old columns and zeros, so the new
    inputs start with no effect. Returns (copied, of the model's)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--init-from checkpoint not found: {path}")
    ck = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(ck, dict) or "model" not in ck:
        raise ValueError(f"{path}: not a fusionfly student checkpoint (no 'model' state dict)")
    own = model.state_dict()
    take = {}
    for k, v in ck["model"].items():
        if k not in own:
            continue
        if own[k].shape == v.shape:
            take[k] = v
        elif own[k].ndim == 2 and v.ndim == 2 and own[k].shape[0] == v.shape[0] and own[k].shape[1] > v.shape[1]:
            # a layer that gained appended inputs (state features): the old columns, zeros for the new
            w = torch.zeros_like(own[k])
            w[:, :v.shape[1]] = v
            take[k] = w
    if not take:
        raise ValueError(f"{path}: no tensor matches the model by name and shape")
    model.load_state_dict(take, strict=False)
    return len(take), len(own)


def _evaluate(model, data: InMemorySamples, cfg: TrainConfig, device) -> dict[str, float]:
    """Validation means: ``val_loss``, ``val_velocity_mse``, ``val_penalty``; for head="clearance"
    also ``val_chosen_blocked``, the share of samples where the decided candidate's recorded
    clearance is <= 0 m on some piece, and ``val_label_blocked``, the same for the rule on the
    recorded (clipped) clearances themselves, the goal assumed ``goal_dist_m`` ahead as the
    student assumes it (policy.clearance.blocked_share): how often the argmax over predicted
    clearances picks a blocked path, against the labeller's rule. The second depends on the
    data only; it is recomputed every epoch (one decision per sample, cheap beside the network)."""
    keys = ("val_loss", "val_velocity_mse", "val_penalty") + (
        ("val_chosen_blocked", "val_label_blocked") if model.cfg.head == "clearance" else ())
    if len(data) == 0:
        return dict.fromkeys(keys, math.nan)
    model.eval()
    sums = dict.fromkeys(keys, 0.0)
    with torch.no_grad():
        for i in range(0, len(data), cfg.batch_size):
            idx = np.arange(i, min(i + cfg.batch_size, len(data)))
            d, b, st, lab, obs, vset = data.batch(idx, None, device)
            cand = data.candidates(idx, None, device) if model.cfg.head == "clearance" else None
            out = model.head_output(d, b, st).float()
            chosen = None
            if cand is not None:  # one decision per sample, for the velocity error and the blocked share
                chosen = decide_index(model.clearances(out), st, model.cand_headings, model.cand_geom)
            t, v, p = batch_loss(model, d, b, st, lab, obs, vset, cfg.penalty_horizon_s, cfg.penalty_weight, cand=cand,
                                 quantile=cfg.clearance_quantile, out=out, decided=chosen)
            n = len(idx)
            parts = [t.item(), v.item(), p.item()]
            if cand is not None:
                target = cand.clamp(*CLEARANCE_CLIP_M)
                parts += [blocked_share(chosen, cand),
                          blocked_share(decide_index(target, st, model.cand_headings, model.cand_geom), cand)]
            for k, x in zip(keys, parts):
                sums[k] += x * n
    return {k: x / len(data) for k, x in sums.items()}


def _save_atomic(obj, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _append_metrics(path: Path, row: dict) -> None:
    """Append one epoch's row. A file begun by an older version (a resumed run from before
    session 19 has no ``lr_end``, one from before session 27 no ``val_chosen_blocked``) is
    rewritten, atomically, with its columns followed by the new ones, its rows blank in those, so
    every row stays under its header and nothing recorded is dropped."""
    fields, old, rows = list(row), [], []
    if path.exists():
        with open(path, newline="") as f:
            r = csv.DictReader(f)
            rows, old = list(r), list(r.fieldnames or [])
            fields = old + [k for k in row if k not in old]
    if old and fields != old:  # new columns: rewrite the header (and the rows, blank in them)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            w.writerows(rows)
        os.replace(tmp, path)
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        if f.tell() == 0:
            w.writeheader()
        w.writerow(row)


def _plot(metrics_csv: Path, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    df = pd.read_csv(metrics_csv)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(df.epoch, df.train_loss, "o-", label="train")
    if df.val_loss.notna().any():
        ax.plot(df.epoch, df.val_loss, "s-", label="validation")
    ax.set_xlabel("epoch")
    # imitation: MSE (regression) or cross-entropy (bins); head="clearance": the clearances' loss alone
    ax.set_ylabel("training loss (0.7 imitation + 0.3 penalty)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def _with_dataset_camera(cfg: TrainConfig, cam: dict, progress: bool) -> tuple[TrainConfig, dict]:
    """The run's config with the dataset's camera (``policy.dataset``'s manifest record), and that
    record, which every checkpoint keeps for ``policy.export``'s contract. The camera is a property
    of the data, not a choice: a model config at the default ``camera_hfov_deg`` (the field is not
    a tools/train option) takes the dataset's field of view, which a column clearance head maps
    headings to image columns with; one that names another field of view than the dataset's is
    refused, since its columns would look elsewhere than the frames show."""
    got, default = cfg.model.camera_hfov_deg, StudentConfig.camera_hfov_deg
    if abs(got - cam["hfov_deg"]) <= 1e-6:
        return cfg, cam
    if abs(got - default) > 1e-6:
        raise ValueError(f"{cfg.dataset_dir}: its frames come from a {cam['width_px']}x{cam['height_px']} camera, "
                         f"{cam['hfov_deg']:.3f} deg across, but the model config names camera_hfov_deg {got:.3f}; "
                         f"leave the field at its default and the run takes the dataset's")
    if progress:
        print(f"camera: the dataset's {cam['width_px']}x{cam['height_px']}, {cam['hfov_deg']:.3f} deg across", flush=True)
    return replace(cfg, model=replace(cfg.model, camera_hfov_deg=cam["hfov_deg"])), cam


def train(cfg: TrainConfig, resume: bool = False, progress: bool = True) -> dict:
    """Train; returns the final metrics row. Deterministic for a given seed on CPU."""
    torch.manual_seed(cfg.seed)
    if cfg.num_threads:
        torch.set_num_threads(cfg.num_threads)
    device = _device(cfg.device)
    manifest = load_manifest(cfg.dataset_dir, image_size_px=cfg.model.image_size_px)
    cfg, cam = _with_dataset_camera(cfg, manifest.camera, progress)
    train_names, val_names = split_by_scene(manifest.shards, cfg.val_fraction, cfg.seed)
    shards = load_shards(manifest)
    hist = (cfg.model.history_frames, cfg.model.history_step_s)
    train_shards = {n: shards[n] for n in train_names if n in shards}
    tr = InMemorySamples(train_shards, cfg.model.state_dim, *hist)
    p_draw = None
    if cfg.late_weight != 1.0:
        w = late_sample_weights(train_shards, {s["name"]: s.get("outcome", "") for s in manifest.shards},
                                cfg.late_weight, cfg.late_window_s)
        p_draw = w / w.sum()
    va = InMemorySamples({n: shards[n] for n in val_names if n in shards}, cfg.model.state_dim, *hist)
    if len(tr) == 0:
        raise ValueError(f"{cfg.dataset_dir}: no usable training samples")
    if cfg.model.head == "clearance":
        check_clearance_data(manifest.shards, cfg.model, tr, va)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    model = StudentNet(cfg.model).to(device)
    if cfg.backbone_weights is not None:
        load_backbone_weights(model, cfg.backbone_weights)
    ckpt_path, metrics_path = out / "checkpoint.pt", out / "metrics.csv"
    if cfg.init_from is not None and not (resume and ckpt_path.exists()):  # a resumed run has its own weights
        n, of = init_from_checkpoint(model, cfg.init_from)
        if progress:
            print(f"initialised {n} of {of} tensors from {cfg.init_from}", flush=True)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    amp = device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=amp)
    rng = np.random.default_rng(cfg.seed)
    start_epoch, best = 0, math.inf
    if resume and ckpt_path.exists():
        ck = torch.load(ckpt_path, map_location=device, weights_only=False)
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        start_epoch, best = ck["epoch"], ck["best_val"]
        rng.bit_generator.state = ck["numpy_rng"]
        torch.set_rng_state(ck["torch_rng"])
    elif metrics_path.exists():
        metrics_path.unlink()
    meta = {"train_config": {k: str(v) for k, v in asdict(cfg).items()}, "model": cfg.model.to_dict(), "camera": cam,
            "n_train": len(tr), "n_val": len(va), "train_shards": len(train_names), "val_shards": len(val_names)}
    (out / TRAIN_INFO).write_text(json.dumps(meta, indent=1))
    row: dict = {}
    n_steps = math.ceil(len(tr) / cfg.batch_size)
    if cfg.max_steps_per_epoch:
        n_steps = min(n_steps, cfg.max_steps_per_epoch)
    for epoch in range(start_epoch, cfg.epochs):
        model.train()
        order = rng.permutation(len(tr)) if p_draw is None else rng.choice(len(tr), size=len(tr), p=p_draw)
        t0 = time.perf_counter()
        tot = 0.0
        bar = tqdm(range(n_steps), desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress, leave=False)
        for step in bar:
            idx = np.sort(order[step * cfg.batch_size:(step + 1) * cfg.batch_size])
            flip = rng.random(len(idx)) < 0.5 if cfg.flip_augment else None
            d, b, st, lab, obs, vset = tr.batch(idx, flip, device)
            cand = tr.candidates(idx, flip, device) if model.cfg.head == "clearance" else None
            for g in opt.param_groups:
                g["lr"] = lr_at_step(cfg, epoch * n_steps + step, cfg.epochs * n_steps)
            loss, _, _ = batch_loss(model, d, b, st, lab, obs, vset, cfg.penalty_horizon_s, cfg.penalty_weight, amp, cand,
                                    cfg.clearance_quantile)
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
            tot += loss.item()
            bar.set_postfix(loss=f"{loss.item():.4f}")
        val = _evaluate(model, va, cfg, device)
        val_loss = val["val_loss"]
        row = {"epoch": epoch + 1, "train_loss": tot / n_steps, **val, "epoch_s": round(time.perf_counter() - t0, 2),
               "lr_end": opt.param_groups[0]["lr"]}
        _append_metrics(metrics_path, row)
        score = val_loss if not math.isnan(val_loss) else row["train_loss"]
        # what every checkpoint holds; checkpoint.pt adds what a resumed run needs
        weights = {"model": model.state_dict(), "model_config": cfg.model.to_dict(), "camera": cam, "epoch": epoch + 1}
        if score < best:
            best = score
            _save_atomic(weights, out / "best.pt")
        if cfg.keep_epochs:
            _save_atomic(weights, out / f"epoch_{epoch + 1:03d}.pt")
        _save_atomic({**weights, "optimizer": opt.state_dict(), "best_val": best, "numpy_rng": rng.bit_generator.state,
                      "torch_rng": torch.get_rng_state()}, ckpt_path)
        _plot(metrics_path, out / "loss_curve.png")
        if progress:
            print(f"epoch {epoch + 1}: train {row['train_loss']:.4f}  val {val_loss:.4f}  ({row['epoch_s']} s)", flush=True)
    return row


def config_from_preset(preset: str, **overrides) -> TrainConfig:
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    base = dict(PRESETS[preset])
    model_over = overrides.pop("model", None)
    if model_over is not None:
        base["model"] = model_over
    base.update({k: v for k, v in overrides.items() if v is not None})
    return TrainConfig(**base)


