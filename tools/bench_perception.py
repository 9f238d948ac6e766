#!/usr/bin/env python3
"""Perception benchmark (issue 3): rendering, event synthesis and the whole sensor head.

One core (BLAS/OpenMP threads = 1 and the process pinned to one CPU), a ``static`` medium scene
and a ``forest`` scene (test-split seed), flown along the straight, level 17 m/s line with the
largest minimum clearance (in the medium static scene no straight line is fully clear).

Figures (the numba kernels, the default backend; the numpy reference backend measured in the
same run as the baseline):
- render depth + grayscale, frames/s at 320×240 (native) and 224×224, rendering into a kept
  buffer (the sensor head's hot path); the numpy reference allocates per frame and is measured
  with glibc's heap kept (``_keep_heap_pages``: without it every numpy temporary is a fresh
  mmap and that path runs 2–2.5× slower). The tweak is applied only here, after the numba
  measurements, never at import;
- event synthesis, events/s and ms/frame of :class:`perception.events.EventSimulator`, of its
  numpy backend and of a plain vectorised numpy ESIM (the events.md baseline: dense over all
  pixels, ESIM's crossing loop, events sorted per frame; implemented below, measured in the
  same run), on two 346×260 videos: the events.md CPU-anchor protocol (a smooth texture moving
  0.5 px per frame; ``events_per_s``, the key compared with the target of 2 × 8.6 M/s) and
  the static flight line at 17 m/s, sub-frames 1/480 s apart (``events_per_s_flight``: far
  fewer events per frame, so per-frame costs weigh more);
- sensor head (sub-frames + events + BEM + resize) per 30 Hz window at 17 m/s, default
  settings: real-time factor = simulated time / wall time (numpy backends: over the first
  ``--numpy-windows`` windows only, it is slow);
- BEM IoU of the default sub-frame setting against 1-pixel sub-frame spacing over the whole
  flight of each scene (or the first ``--iou-windows``), Σ intersections / Σ unions, per
  scene and over both.

The last line printed is one JSON object with keys fps_224, fps_native, events_per_s,
sensor_rtf_17ms, bem_iou_default (plus a few extra keys).
"""
from __future__ import annotations

import os

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_v] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from perception.camera import CameraConfig  # noqa: E402
from perception.events import EventConfig, EventSimulator, log_intensity  # noqa: E402
from perception.render import Renderer  # noqa: E402
from perception.sensor_head import SensorHead, SensorHeadConfig  # noqa: E402
from perception.subframes import SubframeConfig  # noqa: E402
from sitl.msgs import VehicleState  # noqa: E402
from sitl.world import TEST_SEEDS, Scene, generate_scene  # noqa: E402

SPEED_M_S = 17.0
LEVEL_Q = (1.0, 0.0, 0.0, 0.0)
X0_M, X1_M = 2.0, 58.0


def flight_line(scene: Scene) -> tuple[float, float, float]:
    """(y, altitude, min clearance) of the clearest straight level line x ∈ [X0, X1]."""
    xs = np.linspace(X0_M, X1_M, 300)
    best = (0.0, 2.5, -np.inf)
    for y in np.linspace(-8, 8, 65):
        for alt in (1.5, 2.5, 3.5, 5.0, 7.0, 8.5):
            p = np.column_stack([xs, np.full_like(xs, y), np.full_like(xs, -alt)])
            c = float(scene.clearance_many(p, 0.0, 0.0, include_bounds=False).min())
            if c > best[2]:
                best = (float(y), alt, c)
    return best


def state(t_us: int, y: float, alt: float) -> VehicleState:
    return VehicleState(t_us=t_us, pos_ned_m=(X0_M + SPEED_M_S * t_us * 1e-6, y, -alt),
                        vel_ned_m_s=(SPEED_M_S, 0.0, 0.0), q_frd_to_ned=LEVEL_Q, rates_frd_rad_s=(0.0, 0.0, 0.0))


def _keep_heap_pages() -> None:
    """Stop glibc returning every freed numpy temporary to the OS (numpy baseline only).

    A numpy frame allocates dozens of 0.1–3 MB temporaries; with glibc's defaults each is a
    fresh mmap, so every frame page-faults its memory back in. Raising M_MMAP_THRESHOLD /
    M_TRIM_THRESHOLD keeps those pages in the heap. Process-wide, Linux/glibc only.
    """
    import ctypes

    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 32 * 1024 * 1024)  # M_MMAP_THRESHOLD
        libc.mallopt(-1, 128 * 1024 * 1024)  # M_TRIM_THRESHOLD
    except (OSError, AttributeError):
        pass


def bench_render(scene: Scene, y: float, alt: float, cam: CameraConfig, n: int, backend: str = "numba",
                 repeats: int = 3) -> float:
    """Best of ``repeats`` passes over the flight line (the machine may be shared)."""
    r = Renderer(cam, backend=backend)
    buf = r.new_frame() if backend == "numba" else None
    xs = np.linspace(X0_M, X1_M, n)
    r.render(scene, (xs[0], y, -alt), LEVEL_Q, 0.0, out=buf)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for x in xs:
            r.render(scene, (x, y, -alt), LEVEL_Q, (x - X0_M) / SPEED_M_S, out=buf)
        best = min(best, time.perf_counter() - t0)
    return n / best


def baseline_esim(logs: list[np.ndarray], ts: list[float], c: float) -> tuple[int, float]:
    """Plain vectorised numpy ESIM: dense per frame, ESIM's crossing loop, sorted events."""
    ref = logs[0].reshape(-1).copy()
    prev = ref.copy()
    h, w = logs[0].shape
    n_ev = 0
    t_start = time.perf_counter()
    for lg, t0, t1 in zip(logs[1:], ts[:-1], ts[1:]):
        cur = lg.reshape(-1)
        diff = cur - prev
        pol = np.where(diff >= 0, 1.0, -1.0)
        active = np.abs(diff) > 1e-6
        cross = ref.copy()
        xs, ys, tt, pp = [], [], [], []
        while True:
            cross = np.where(active, cross + pol * c, cross)
            hit = active & np.where(pol > 0, (cross > prev) & (cross <= cur), (cross < prev) & (cross >= cur))
            if not hit.any():
                break
            idx = np.flatnonzero(hit)
            tt.append(t0 + (cross[idx] - prev[idx]) * (t1 - t0) / diff[idx])
            xs.append(idx % w)
            ys.append(idx // w)
            pp.append(pol[idx].astype(np.int8))
            ref[idx] = cross[idx]
            active = hit
        if tt:
            t_all = np.concatenate(tt)
            order = np.argsort(t_all, kind="stable")
            ev = np.empty(len(t_all), dtype=[("x", "<u2"), ("y", "<u2"), ("t", "<f8"), ("p", "i1")])
            ev["x"], ev["y"] = np.concatenate(xs)[order], np.concatenate(ys)[order]
            ev["t"], ev["p"] = t_all[order], np.concatenate(pp)[order]
            n_ev += len(ev)
        prev = cur
    return n_ev, time.perf_counter() - t_start


def anchor_video(n_frames: int = 101, seed: int = 0) -> tuple[list[np.ndarray], list[float]]:
    """The events.md CPU-anchor protocol: 346×260, a smooth texture (uniform noise blurred with
    a σ = 1 px Gaussian, stretched to 10–245 DN) moving 0.5 px per frame, frames 1 ms apart."""
    import cv2

    h, w = 260, 346
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.random((h + 8, w + n_frames)), (0, 0), 1.0)
    tex = (tex - tex.min()) / (tex.max() - tex.min()) * 235.0 + 10.0
    frames = [cv2.warpAffine(tex, np.float32([[1, 0, -0.5 * i], [0, 1, 0]]), (w + n_frames, h + 8),
                             flags=cv2.INTER_LINEAR)[4:4 + h, 4:4 + w].astype(np.float32) for i in range(n_frames)]
    return frames, [1000.0 * i for i in range(n_frames)]


def flight_video(scene: Scene, y: float, alt: float, n_frames: int) -> tuple[list[np.ndarray], list[float]]:
    """346×260 frames of the 17 m/s flight line, 1/480 s apart."""
    r = Renderer(CameraConfig(346, 260))
    dt_us = 1e6 / 480
    ts = [i * dt_us for i in range(n_frames)]
    return [r.render(scene, (X0_M + 5.0 + SPEED_M_S * t * 1e-6, y, -alt), LEVEL_Q, t * 1e-6).gray for t in ts], ts


def bench_events(frames: list[np.ndarray], ts: list[float], repeats: int = 3) -> dict[str, float]:
    """EventSimulator (numba: best of ``repeats`` passes; numpy backend) and the plain numpy
    ESIM baseline, on the same video."""
    h, w = frames[0].shape
    sim = EventSimulator(EventConfig(), h, w)
    sim.reset(frames[0], 0.0)
    sim.step(frames[1], ts[1])  # compile outside the timing
    ours = np.inf
    for _ in range(repeats):
        sim.reset(frames[0], 0.0)
        t0 = time.perf_counter()
        n_ev = sum(len(sim.step(f, t)) for f, t in zip(frames[1:], ts[1:]))
        ours = min(ours, time.perf_counter() - t0)
    npsim = EventSimulator(EventConfig(), h, w, backend="numpy")
    npsim.reset(frames[0], 0.0)
    t0 = time.perf_counter()
    n_np = sum(len(npsim.step(f, t)) for f, t in zip(frames[1:], ts[1:]))
    np_wall = time.perf_counter() - t0
    counts = np.inf
    for _ in range(repeats):
        sim.reset(frames[0], 0.0)
        t0 = time.perf_counter()
        for f, t in zip(frames[1:], ts[1:]):
            sim.step(f, t, events=False)
        counts = min(counts, time.perf_counter() - t0)
    logs = [log_intensity(f) for f in frames]
    n_base, base = baseline_esim(logs, ts, 0.2)
    steps = len(frames) - 1
    return {"events": n_ev, "events_per_s": n_ev / ours, "ms_per_frame": 1e3 * ours / steps,
            "counts_ms_per_frame": 1e3 * counts / steps, "baseline_events": n_base,
            "numpy_sim_events_per_s": n_np / np_wall, "numpy_sim_ms_per_frame": 1e3 * np_wall / steps,
            "baseline_events_per_s": n_base / base, "baseline_ms_per_frame": 1e3 * base / steps,
            "events_per_frame": n_ev / steps}


def run_head(scene: Scene, y: float, alt: float, sub: SubframeConfig, n_windows: int,
             backend: str = "numba") -> tuple[float, list[np.ndarray], float]:
    head = SensorHead(SensorHeadConfig(subframes=sub))
    if backend != "numba":
        head.renderer = Renderer(head.cfg.camera, head.cfg.texture, backend=backend)
        head.events = EventSimulator(head.cfg.events, head.cfg.camera.height_px, head.cfg.camera.width_px, backend=backend)
    head.reset(scene, state(0, y, alt))
    bems, ns = [], []
    t0 = time.perf_counter()
    for k in range(1, n_windows + 1):
        out = head.window(scene, state(int(round(k * 1e6 / 30)), y, alt))
        bems.append(out.bem)
        ns.append(out.n_subframes)
    wall = time.perf_counter() - t0
    return (n_windows / 30) / wall, bems, float(np.mean(ns))


def main(render_frames: int, event_frames: int, iou_windows: int, numpy_windows: int) -> int:
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except (AttributeError, OSError):
        pass
    seed = TEST_SEEDS.start
    scenes = {k: generate_scene(k, seed) for k in ("static", "forest")}
    lines = {k: flight_line(s) for k, s in scenes.items()}
    n_windows = int((X1_M - X0_M) / SPEED_M_S * 30)
    iou_windows = min(iou_windows, n_windows) if iou_windows > 0 else n_windows
    rows, fps = [], {"native": [], "224": []}
    rtf_sim, rtf_wall, inter, union = 0.0, 0.0, 0, 0
    mean_sub = {}
    for kind, s in scenes.items():
        y, alt, clr = lines[kind]
        f_nat = bench_render(s, y, alt, CameraConfig(), render_frames)
        f_224 = bench_render(s, y, alt, CameraConfig().with_size(224, 224), render_frames)
        fps["native"].append(f_nat)
        fps["224"].append(f_224)
        run_head(s, y, alt, SubframeConfig(), 2)  # warm-up (kernel caches loaded)
        rtf, bems, nsub = run_head(s, y, alt, SubframeConfig(), n_windows)
        mean_sub[kind] = nsub
        rtf_sim += n_windows / 30
        rtf_wall += (n_windows / 30) / rtf
        _, ref, nref = run_head(s, y, alt, SubframeConfig(max_px_per_subframe=1.0, max_count=4000), iou_windows)
        i = sum(int((a & b).sum()) for a, b in zip(ref, bems[:iou_windows]))
        u = sum(int((a | b).sum()) for a, b in zip(ref, bems[:iou_windows]))
        inter, union = inter + i, union + u
        rows.append((kind, f"y={y:+.1f} m alt={alt:.1f} m clr={clr:+.2f} m", f_nat, f_224, rtf, nsub, nref, i / max(u, 1)))
    ev_anchor = bench_events(*anchor_video())
    ev = bench_events(*flight_video(scenes["static"], *lines["static"][:2], event_frames))
    _keep_heap_pages()  # numpy baseline from here on (see the module docstring)
    base_rows, base_fps = [], {"native": [], "224": []}
    base_sim, base_wall = 0.0, 0.0
    for kind, s in scenes.items():
        y, alt, _ = lines[kind]
        f_nat = bench_render(s, y, alt, CameraConfig(), max(render_frames // 4, 2), backend="numpy", repeats=1)
        f_224 = bench_render(s, y, alt, CameraConfig().with_size(224, 224), max(render_frames // 4, 2), backend="numpy",
                             repeats=1)
        rtf, _, _ = run_head(s, y, alt, SubframeConfig(), numpy_windows, backend="numpy")
        base_fps["native"].append(f_nat)
        base_fps["224"].append(f_224)
        base_sim += numpy_windows / 30
        base_wall += (numpy_windows / 30) / rtf
        base_rows.append((kind, f_nat, f_224, rtf))

    print(f"perception benchmark, 1 core, seed {seed}, {SPEED_M_S} m/s, {n_windows} windows of 1/30 s per scene")
    print(f"{'scene':8} {'flight line':34} {'fps 320x240':>11} {'fps 224':>8} {'head RTF':>9} {'sub/win':>8} {'ref sub/win':>11} {'BEM IoU':>8}")
    for k, line, fn, f2, rtf, nsub, nref, iou in rows:
        print(f"{k:8} {line:34} {fn:11.0f} {f2:8.0f} {rtf:9.3f} {nsub:8.1f} {nref:11.1f} {iou:8.4f}")
    for k, fn, f2, rtf in base_rows:
        print(f"{k + ' np':8} {'numpy reference backend (baseline)':34} {fn:11.0f} {f2:8.0f} {rtf:9.3f}")
    for name, e in (("events.md anchor video: 346x260, smooth texture at 0.5 px/frame, 100 steps", ev_anchor),
                    (f"static flight video: 346x260, {event_frames} frames 1/480 s apart", ev)):
        print(f"{name}, {e['events_per_frame']:.0f} events/frame:")
        print(f"  EventSimulator (events, sorted)    {e['events_per_s'] / 1e6:7.2f} M events/s  {e['ms_per_frame']:6.2f} ms/frame")
        print(f"  EventSimulator (counts only, BEM)  {'':18} {e['counts_ms_per_frame']:6.2f} ms/frame")
        print(f"  EventSimulator numpy backend       {e['numpy_sim_events_per_s'] / 1e6:7.2f} M events/s  {e['numpy_sim_ms_per_frame']:6.2f} ms/frame")
        print(f"  baseline plain numpy ESIM          {e['baseline_events_per_s'] / 1e6:7.2f} M events/s  {e['baseline_ms_per_frame']:6.2f} ms/frame"
              f"  ({e['baseline_events']} events vs {e['events']})")
    print("  target: >= 17.2 M events/s (2x the events.md anchor's 8.6 M/s plain numpy ESIM at 346x260)")
    hmean = lambda v: round(len(v) / sum(1 / f for f in v), 1)  # noqa: E731
    result = {
        "fps_224": round(len(fps["224"]) / sum(1 / f for f in fps["224"]), 1),
        "fps_native": round(len(fps["native"]) / sum(1 / f for f in fps["native"]), 1),
        "events_per_s": round(ev_anchor["events_per_s"]),
        "sensor_rtf_17ms": round(rtf_sim / rtf_wall, 3),
        "bem_iou_default": round(inter / max(union, 1), 4),
        "baseline_events_per_s": round(ev_anchor["baseline_events_per_s"]),
        "events_ms_per_frame": round(ev_anchor["ms_per_frame"], 3),
        "events_per_s_flight": round(ev["events_per_s"]),
        "baseline_events_per_s_flight": round(ev["baseline_events_per_s"]),
        "mean_subframes_default": {k: round(v, 1) for k, v in mean_sub.items()},
        "bem_iou_by_scene": {r[0]: round(r[7], 4) for r in rows},
        "fps_224_numpy": hmean(base_fps["224"]),
        "fps_native_numpy": hmean(base_fps["native"]),
        "sensor_rtf_17ms_numpy": round(base_sim / base_wall, 3),
        "events_per_s_numpy_sim": round(ev["numpy_sim_events_per_s"]),
    }
    print(json.dumps(result))
    return 0


def cli() -> int:
    p = argparse.ArgumentParser(description="perception benchmark (one core)")
    p.add_argument("--render-frames", type=int, default=200, help="frames per render measurement")
    p.add_argument("--event-frames", type=int, default=200, help="frames of the 346x260 event video")
    p.add_argument("--iou-windows", type=int, default=0, help="windows per scene for the BEM IoU (0: the whole flight)")
    p.add_argument("--numpy-windows", type=int, default=12, help="windows per scene for the numpy sensor-head baseline")
    a = p.parse_args()
    if min(a.render_frames, a.event_frames, a.numpy_windows) < 2 or a.iou_windows == 1 or a.iou_windows < 0:
        p.error("frame and window counts must be >= 2 (--iou-windows 0: all)")
    return main(a.render_frames, a.event_frames, a.iou_windows, a.numpy_windows)


if __name__ == "__main__":
    sys.exit(cli())
