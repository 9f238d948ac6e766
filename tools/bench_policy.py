#!/usr/bin/env python3
"""Student-policy benchmark (issue 5): ONNX latency, training throughput, closed-loop success.

1. ONNX latency per decision, onnxruntime on one thread at batch 1 (graph optimisation
   ORT_ENABLE_ALL, onnxruntime's default), p50 / p99 over ``--decisions`` calls with fixed
   seeded inputs, after a warm-up:
   - the shipped model (``--model``, default ``models/student_fusion.onnx``: the ``cpu``
     preset's 96 × 96 inputs; since session 31 the dilated MobileNet pair with the column
     clearance head, models/README.md) — the JSON keys ``onnx_p50_ms`` / ``onnx_p99_ms``;
   - the ``cpu`` preset's network at the paper's 224 × 224 (random init, exported here; needs the train
     extra) — the shape the issue's 7 ms reference figure is for;
   - ``--baseline FILE``: another model's latency in the same run (the model shipped before,
     say), since this VM's speed varies from day to day — JSON ``onnx_p50_ms_baseline`` / ``_p99``;
   - the shipped model quantised to int8 with ``onnxruntime.quantization.quantize_dynamic``,
     for reference only: it is not what flies, so its closed-loop success is not claimed.
2. Training throughput on CPU (all cores): forward + loss + backward + AdamW step of the
   ``cpu`` and ``paper`` presets on synthetic batches, samples per second (best of the timed
   steps after two warm-up steps). CUDA as well when a GPU is present.
3. Closed loop on held-out ``static`` test seeds at 5 and 17 m/s: the shipped student (with
   the in-process sensor head) and the SPS expert on the same seeds, success rates with 95 %
   Wilson intervals. Target: student ≥ 70 % of the expert's success at 5 m/s.

Last line: one JSON object with keys onnx_p50_ms, onnx_p99_ms, train_samples_per_s,
student_success_5, expert_success_5 (plus extra keys).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _bootstrap  # noqa: E402

_bootstrap.ensure_venv()

import numpy as np  # noqa: E402

ROOT = _bootstrap.ROOT
sys.path.insert(0, str(ROOT))

from policy.features import STATE_DIM  # noqa: E402
from policy.runtime import OnnxPolicyRuntime  # noqa: E402


def onnx_latency(path: Path, decisions: int, seed: int = 0, pace_hz: float = 0.0) -> tuple[float, float, int]:
    """(p50 ms, p99 ms, image size) of OnnxPolicyRuntime.predict, one thread, batch 1.

    ``pace_hz`` > 0: idle (sleep) between decisions so they start at that rate, as in flight,
    where the companion waits for the next frame. On this 2-core VM a decision that follows
    33 ms of idling took about twice as long as one straight after another (session 9), so the
    back-to-back figure alone understates what a flight sees (tools/bench companion)."""
    rt = OnnxPolicyRuntime(path, threads=1)
    s = rt.image_size_px
    rng = np.random.default_rng(seed)
    depth = rng.random((3, s, s), dtype=np.float32)
    bem = (rng.random((3, s, s)) < 0.1).astype(np.float32)
    state = rng.standard_normal(STATE_DIM).astype(np.float32)
    for _ in range(20):
        rt.predict(depth, bem, state)
    ts = np.empty(decisions)
    for i in range(decisions):
        t0 = time.perf_counter()
        rt.predict(depth, bem, state)
        ts[i] = time.perf_counter() - t0
        if pace_hz > 0:
            time.sleep(max(0.0, 1.0 / pace_hz - ts[i]))
    return float(np.percentile(ts, 50) * 1e3), float(np.percentile(ts, 99) * 1e3), s


def export_random(size_px: int, out: Path) -> Path | None:
    try:
        import torch

        from policy.export import export_onnx
        from policy.model import StudentConfig, StudentNet
    except ImportError:
        return None
    torch.manual_seed(0)
    return export_onnx(StudentNet(StudentConfig(image_size_px=size_px)), out / f"fusion_{size_px}.onnx")


def quantized(path: Path, out: Path) -> Path | None:
    try:
        from onnxruntime.quantization import QuantType, quantize_dynamic
    except ImportError:
        return None
    import logging

    q = out / (path.stem + "_int8.onnx")
    level = logging.getLogger().level
    logging.getLogger().setLevel(logging.ERROR)  # its "consider pre-processing" advice, every call
    try:
        quantize_dynamic(str(path), str(q), weight_type=QuantType.QInt8)
    finally:
        logging.getLogger().setLevel(level)
    return q


def train_throughput(preset: str, device: str, steps: int) -> float | None:
    """Samples/s of the preset's training step (synthetic batch), best of ``steps``."""
    try:
        import torch

        from policy.model import StudentNet
        from policy.train import PRESETS, batch_loss
    except ImportError:
        return None
    p = PRESETS[preset]
    cfg, bs = p["model"], p["batch_size"]
    dev = torch.device(device)
    torch.manual_seed(0)
    model = StudentNet(cfg).to(dev).train()
    opt = torch.optim.AdamW(model.parameters(), lr=3e-4)
    s = cfg.image_size_px
    g = torch.Generator().manual_seed(0)
    d, b = torch.rand(bs, 3, s, s, generator=g).to(dev), (torch.rand(bs, 3, s, s, generator=g) < 0.1).float().to(dev)
    st = torch.randn(bs, STATE_DIM, generator=g).to(dev)
    lab = torch.nn.functional.normalize(torch.randn(bs, 2, generator=g), dim=1).to(dev)
    vset = torch.full((bs,), 9.0, device=dev)
    # 10 obstacles per sample, [dx, dy, dz, r, kind] (the dataset's layout), some within reach
    obs = torch.stack([torch.rand(bs, 10, generator=g) * 9 + 1, torch.rand(bs, 10, generator=g) * 6 - 3,
                       torch.rand(bs, 10, generator=g) * 2 - 1, torch.rand(bs, 10, generator=g) * 1.4 + 0.1,
                       torch.zeros(bs, 10)], dim=-1).to(dev)
    amp = dev.type == "cuda"
    best = np.inf
    for i in range(steps + 2):
        if amp:
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        loss, _, _ = batch_loss(model, d, b, st, lab, obs, vset, amp=amp)  # the training step's loss, its head's form
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if amp:
            torch.cuda.synchronize()
        if i >= 2:
            best = min(best, time.perf_counter() - t0)
    return bs / best


def closed_loop(model: Path, flights: int, speeds: list[float], workers: int, out: Path) -> dict:
    from policy.sweep import FlightSpec, run_sweep, success_cells
    from sitl.world import seeds_for_split

    seeds = seeds_for_split("test", flights)
    specs = [FlightSpec("student", f"static:{s}", v, policy_kw=(("model", str(model.resolve())),)) for v in speeds for s in seeds]
    specs += [FlightSpec("sps", f"static:{s}", v) for v in speeds for s in seeds]
    summary = run_sweep(specs, out / "results.jsonl", workers=workers)
    return {(pol, v): c for (pol, _, v), c in success_cells(specs, summary.results).items()}


def main(a: argparse.Namespace) -> int:
    model = Path(a.model)
    rows = []
    paced = min(a.decisions, 300)  # decisions paced at 30 Hz: 10 s
    with tempfile.TemporaryDirectory(prefix="bench_policy_") as tmp:
        tmp = Path(tmp)
        p50, p99, size = onnx_latency(model, a.decisions)
        shipped = model.resolve() == (ROOT / "models" / "student_fusion.onnx").resolve()
        rows.append((f"{model.name} ({'shipped' if shipped else '--model'}, {size} px, fp32)", p50, p99))
        p50_paced, p99_paced, _ = onnx_latency(model, paced, pace_hz=30.0)
        rows.append(("  the same, paced at 30 Hz (idle between decisions)", p50_paced, p99_paced))
        base = None
        if a.baseline is not None:  # another model on the same machine in the same run, e.g. the one shipped before
            base = onnx_latency(Path(a.baseline), a.decisions)
            rows.append((f"baseline {Path(a.baseline).name} ({base[2]} px, fp32)", base[0], base[1]))
        big = export_random(224, tmp)
        p50_224 = p99_224 = None
        if big is not None:
            p50_224, p99_224, _ = onnx_latency(big, a.decisions)
            rows.append(("fusion 224 px, random init, fp32", p50_224, p99_224))
        q = quantized(model, tmp)
        p50_q = None
        if q is not None:
            p50_q, p99_q, _ = onnx_latency(q, a.decisions)
            rows.append((f"{model.name} int8 (dynamic; reference only)", p50_q, p99_q))
    print(f"ONNX latency per decision, onnxruntime, 1 thread, batch 1, {a.decisions} decisions back to back "
          f"({paced} when paced):")
    for name, p50_, p99_ in rows:
        print(f"  {name:50} p50 {p50_:7.2f} ms   p99 {p99_:7.2f} ms")
    print("  reference (issue 5): vitfly ViT+LSTM ~25 ms, evfly ~73 ms on a 12-core CPU; target p50 <= 4 ms")

    thr = {}
    for preset in ("cpu", "paper"):
        thr[f"cpu_{preset}"] = train_throughput(preset, "cpu", a.train_steps)
    try:
        import torch

        if torch.cuda.is_available():
            for preset in ("cpu", "paper"):
                thr[f"cuda_{preset}"] = train_throughput(preset, "cuda", a.train_steps)
    except ImportError:
        pass
    print("training throughput (synthetic batches, forward + loss + backward + AdamW):")
    for k, v in thr.items():
        print(f"  {k:12} " + ("n/a (torch not installed)" if v is None else f"{v:8.1f} samples/s"))

    speeds = [5.0, 17.0]
    cells = closed_loop(model, a.flights, speeds, a.workers, Path(a.out))
    print(f"closed loop, {a.flights} held-out static test scenes per cell (95% Wilson interval):")
    for pol in ("student", "sps"):
        for v in speeds:
            ok, n, lo, hi = cells[(pol, v)]
            print(f"  {pol:8} {v:4g} m/s  {ok}/{n} = {100 * ok / n:5.1f}%  ({100 * lo:.0f}-{100 * hi:.0f}%)")
    rate = {k: round(ok / n, 3) for k, (ok, n, _, _) in cells.items()}
    st5, ex5 = rate[("student", 5.0)], rate[("sps", 5.0)]
    print(f"  student / expert at 5 m/s: {st5:.3f} / {ex5:.3f} (target >= 0.70 of the expert's)")
    result = {
        "onnx_p50_ms": round(p50, 3), "onnx_p99_ms": round(p99, 3),
        "train_samples_per_s": None if thr["cpu_cpu"] is None else round(thr["cpu_cpu"], 1),
        "student_success_5": st5, "expert_success_5": ex5,
        "student_success_17": rate[("student", 17.0)], "expert_success_17": rate[("sps", 17.0)],
        "onnx_image_size_px": size,
        "onnx_p50_ms_paced_30hz": round(p50_paced, 3), "onnx_p99_ms_paced_30hz": round(p99_paced, 3),
        "onnx_p50_ms_224": None if p50_224 is None else round(p50_224, 3),
        "onnx_p99_ms_224": None if p99_224 is None else round(p99_224, 3),
        "onnx_p50_ms_int8": None if p50_q is None else round(p50_q, 3),
        "train_samples_per_s_paper": None if thr["cpu_paper"] is None else round(thr["cpu_paper"], 1),
        **{f"train_samples_per_s_{k}": round(v, 1) for k, v in thr.items() if k.startswith("cuda") and v},
        "flights_per_cell": a.flights,
        **({} if base is None else {"onnx_p50_ms_baseline": round(base[0], 3), "onnx_p99_ms_baseline": round(base[1], 3)}),
    }
    print(json.dumps(result))
    return 0


def cli() -> int:
    p = argparse.ArgumentParser(description="student policy benchmark")
    p.add_argument("--model", default=str(ROOT / "models" / "student_fusion.onnx"))
    p.add_argument("--decisions", type=int, default=500)
    p.add_argument("--train-steps", type=int, default=5)
    p.add_argument("--flights", type=int, default=10, help="held-out static scenes per speed")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=str(ROOT / "runs" / "bench_policy"))
    p.add_argument("--baseline", default=None, help="another ONNX model whose latency is measured in the same run "
                   "(e.g. the previously shipped one: git show REV:models/student_fusion.onnx > FILE)")
    a = p.parse_args()
    if a.decisions < 10 or a.train_steps < 1 or a.flights < 1:
        p.error("--decisions >= 10, --train-steps >= 1, --flights >= 1")
    for f in (a.model, a.baseline):
        if f is not None and not Path(f).is_file():
            p.error(f"model file not found: {f}")
    return main(a)


if __name__ == "__main__":
    sys.exit(cli())
