"""ESIM-style event synthesis (shared/reference/events.md §1), vectorised in numpy.

Model, per pixel:
- log intensity ``L = log(eps + I / 255)`` (I in DN on a 0–255 scale, ``eps`` = 1e-3 as ESIM);
- a reference level ``ref``, set to the first frame's L by :meth:`EventSimulator.reset` (the
  first frame makes no events);
- between two rendered frames (t0, L0) → (t1, L1) the pixel fires one event per crossing level
  ``ref + k·C+`` (k = 1, 2, …) in ``(ref, L1]`` when L rose, or ``ref − k·C−`` in ``[L1, ref)``
  when it fell (one polarity per pixel per step, as ESIM); **the count is taken against the
  reference** (esim_torch / v2e / OpenEB), not against L0, so no crossing is lost to ESIM's
  "first level must lie beyond L0" quirk (events.md defect 1) and no tolerance skip is needed;
- each event is timed by linear interpolation in the log domain between the two frames,
  ``t = t0 + clip((level − L0) / (L1 − L0), 0, 1)·(t1 − t0)``, float64 µs (defect 3);
- after the step ``ref`` moves to the last crossing level, ``ref + n·C`` (written as one product,
  not an accumulated sum, so every implementation agrees bit for bit);
- refractory period: an event is emitted only if the pixel never fired or
  ``t − t_last ≥ refractory_us`` (ESIM's ``≥``); **a dropped event still moves the reference**
  (ESIM ``event_simulator.cpp``), it is only not reported and does not reset ``t_last``;
- optional threshold mismatch: per-pixel ``C± ~ N(C±, σ)`` clamped to ≥ 0.01, drawn **once**
  from a seeded ``numpy.random.Generator`` (a fixed pattern, as v2e), never re-drawn per step.

Events are a numpy structured array of :data:`EVENT_DTYPE` with the field names most event
libraries read (``x``, ``y``, ``t``, ``p``): ``x``/``y`` uint16 pixel column/row, ``t`` float64
**microseconds** on the simulated clock, ``p`` int8 polarity ±1 (tonic wants p ∈ {0, 1}: use
:func:`to_tonic`). Each step's events are sorted by t (stable: ties in pixel order, row-major).

Window convention: an event at exactly a frame time t1 belongs to the step (t0, t1], so a
control window (t_a, t_b] gets every event of the steps ending in it.

Backends: ``"numba"`` (default, :mod:`perception.event_kernels`: compiled passes that, from
gray frames, skip the logarithm for pixels that cannot cross a level, for counts and events
alike) and ``"numpy"`` (the vectorised reference). Both give the same events, bit for bit,
from the same log frames (:meth:`EventSimulator.step_log`; tests/unit/test_events_bem.py);
from gray frames (:meth:`EventSimulator.step`) the numba paths take the logarithm with libm
instead of numpy's, which can differ in the last bit: timestamps then agree to ~1e-10 µs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["EVENT_DTYPE", "EventConfig", "EventSimulator", "log_intensity", "to_tonic", "reference_step"]

EVENT_DTYPE = np.dtype([("x", "<u2"), ("y", "<u2"), ("t", "<f8"), ("p", "i1")])


@dataclass(frozen=True)
class EventConfig:
    contrast_pos: float = 0.2
    contrast_neg: float = 0.2
    threshold_sigma: float = 0.0  # per-pixel mismatch std (fixed pattern); 0 = identical pixels
    refractory_us: float = 0.0
    log_eps: float = 1e-3
    seed: int = 0  # for the threshold pattern

    def __post_init__(self) -> None:
        if not (self.contrast_pos > 0 and self.contrast_neg > 0):
            raise ValueError(f"contrast thresholds must be > 0, got C+={self.contrast_pos}, C-={self.contrast_neg}")
        if self.threshold_sigma < 0 or self.refractory_us < 0:
            raise ValueError("threshold_sigma and refractory_us must be >= 0")
        if not self.log_eps > 0:
            raise ValueError(f"log_eps must be > 0, got {self.log_eps}")


def log_intensity(gray_dn: np.ndarray, eps: float = 1e-3) -> np.ndarray:
    """``log(eps + I/255)``, float64."""
    return np.log(np.float64(eps) + np.asarray(gray_dn, dtype=np.float64) * (1.0 / 255.0))


def to_tonic(events: np.ndarray) -> np.ndarray:
    """Copy with ``p`` in {0, 1} (1 = ON) and ``t`` int64 µs (rounded), as tonic expects."""
    out = np.empty(len(events), dtype=[("x", "<u2"), ("y", "<u2"), ("t", "<i8"), ("p", "u1")])
    out["x"], out["y"] = events["x"], events["y"]
    out["t"] = np.rint(events["t"]).astype(np.int64)
    out["p"] = (events["p"] > 0).astype(np.uint8)
    return out


BACKENDS = ("numba", "numpy")


class EventSimulator:
    """Stateful per-pixel event model for one sensor of ``height`` × ``width`` pixels."""

    def __init__(self, cfg: EventConfig, height: int, width: int, backend: str = "numba") -> None:
        if backend not in BACKENDS:
            raise ValueError(f"event backend must be one of {BACKENDS}, got {backend!r}")
        self.cfg, self.height, self.width, self.backend = cfg, height, width, backend
        shape = (height * width,)
        if cfg.threshold_sigma > 0:
            rng = np.random.default_rng(cfg.seed)
            self.c_pos = np.maximum(rng.normal(cfg.contrast_pos, cfg.threshold_sigma, shape), 0.01)
            self.c_neg = np.maximum(rng.normal(cfg.contrast_neg, cfg.threshold_sigma, shape), 0.01)
        else:
            self.c_pos = np.full(shape, float(cfg.contrast_pos))
            self.c_neg = np.full(shape, float(cfg.contrast_neg))
        self._c_min = float(min(self.c_pos.min(), self.c_neg.min()))
        self.ref: np.ndarray | None = None
        self._last_log: np.ndarray | None = None
        self._last_gray: np.ndarray | None = None  # set instead of _last_log by the count path
        self._thr: tuple[np.ndarray, ...] | None = None  # numba gray paths: I−, I+, exp(C+), exp(−C−), exp(ref)
        self._fired_buf: tuple[np.ndarray, ...] | None = None  # numba event path scratch
        self._empty = np.zeros(0)
        self._steps = 0  # gray-path steps: the event kernel's log cache is valid for the previous one
        self.fired = 0  # pixels that crossed a level in the last count-path step
        self.last_event_us = np.full(shape, -np.inf)
        self.t_us = 0.0
        self.net_counts = np.zeros(shape, np.int32)  # signed emitted events since the last pop

    def reset(self, first_frame: np.ndarray, t_us: float) -> None:
        """Start (or restart) from a frame: references = its log intensity, no events."""
        self.reset_log(log_intensity(self._check(first_frame), self.cfg.log_eps), t_us)

    def reset_log(self, log_frame: np.ndarray, t_us: float) -> None:
        self.ref = np.array(log_frame, dtype=np.float64).reshape(-1)
        self._last_log, self._last_gray, self._thr = self.ref.copy(), None, None
        self._steps += 1
        self.last_event_us[:] = -np.inf
        self.net_counts[:] = 0
        self.t_us = float(t_us)

    @property
    def last_log(self) -> np.ndarray | None:
        """Log intensity (H·W,) float64 of the last frame."""
        if self._last_log is None and self._last_gray is not None:
            self._last_log = log_intensity(self._last_gray, self.cfg.log_eps).reshape(-1)
        return self._last_log

    def _check(self, frame: np.ndarray) -> np.ndarray:
        if np.shape(frame) != (self.height, self.width):
            raise ValueError(f"frame shape {np.shape(frame)} != sensor ({self.height}, {self.width})")
        return frame

    def step(self, frame: np.ndarray, t_us: float, *, events: bool = True) -> np.ndarray | None:
        """Advance to ``frame`` (gray DN) at ``t_us``; returns this step's events (sorted by t).
        With ``events=False`` only :attr:`net_counts` is updated (the fast BEM path)."""
        frame = self._check(frame)
        if self.backend == "numba":
            if not events and self.cfg.refractory_us == 0.0:
                return self._count_gray(frame, t_us)
            return self._events_gray(frame, t_us, events)
        return self.step_log(log_intensity(frame, self.cfg.log_eps), t_us, events=events)

    def _gray_setup(self, t_us: float) -> float:
        """Checks and the threshold tables shared by the numba gray-frame paths."""
        from perception.event_kernels import thresholds

        if self.ref is None:
            raise ValueError("EventSimulator.step before reset(first_frame, t_us)")
        t_us = float(t_us)
        if not t_us > self.t_us:
            raise ValueError(f"frame time {t_us} us is not after the previous frame ({self.t_us} us)")
        if self._thr is None:
            self._thr = tuple(np.empty_like(self.ref) for _ in range(5))
            thresholds(self.ref, self.c_pos, self.c_neg, float(self.cfg.log_eps), *self._thr)
        return t_us

    def _keep_gray(self, gray: np.ndarray, t_us: float) -> None:
        self._steps += 1
        if self._last_gray is None or self._last_gray.dtype != gray.dtype:
            self._last_gray = np.empty_like(gray)
        np.copyto(self._last_gray, gray)  # into a kept buffer: no allocation per frame
        self._last_log = None
        self.t_us = t_us

    def _alloc_scratch(self) -> None:
        n = self.height * self.width
        self._ln_cache = (np.zeros(n), np.full(n, -2, np.int64))
        self._fired_buf = (np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n), np.empty(n))

    def _count_gray(self, frame: np.ndarray, t_us: float) -> None:
        from perception.event_kernels import count_step

        t_us = self._gray_setup(t_us)
        gray = np.ascontiguousarray(frame).reshape(-1)
        if self._fired_buf is None:
            self._alloc_scratch()
        self.fired = count_step(gray, self.ref, self.c_pos, self.c_neg, float(self.cfg.log_eps), *self._thr,
                                self.net_counts, self._fired_buf[0])
        self._keep_gray(gray, t_us)
        return None

    def _events_gray(self, frame: np.ndarray, t_us: float, events: bool) -> np.ndarray | None:
        from perception.event_kernels import event_step_gray

        t_us = self._gray_setup(t_us)
        gray = np.ascontiguousarray(frame).reshape(-1)
        if self._fired_buf is None:
            self._alloc_scratch()
        use_log = self._last_gray is None
        prev_log = self._last_log if use_log else self._empty
        prev_gray = gray if use_log else self._last_gray
        ev, self.fired = event_step_gray(
            gray, prev_gray, prev_log, use_log, self.ref, self.c_pos, self.c_neg, float(self.cfg.log_eps),
            *self._thr, self.t_us, t_us, float(self.cfg.refractory_us), self.last_event_us, self.net_counts,
            self._steps, *self._ln_cache, *self._fired_buf, self.width)
        self._keep_gray(gray, t_us)
        return ev if events else None

    def step_log(self, log_frame: np.ndarray, t_us: float, *, events: bool = True) -> np.ndarray | None:
        if self.ref is None or self.last_log is None:
            raise ValueError("EventSimulator.step before reset(first_frame, t_us)")
        t_us = float(t_us)
        if not t_us > self.t_us:
            raise ValueError(f"frame time {t_us} us is not after the previous frame ({self.t_us} us)")
        lnew = np.asarray(log_frame, dtype=np.float64).reshape(-1)
        if lnew.shape != self.ref.shape:
            raise ValueError(f"log frame has {lnew.size} pixels, sensor {self.ref.size}")
        lp = self.last_log
        self._steps += 1  # invalidates the gray event path's log cache
        self._thr = None  # the count path's thresholds are recomputed from ref when next used
        if self.backend == "numba":
            return self._step_numba(lnew, lp, t_us, events)
        ref = self.ref
        d = lnew - ref
        # Only these pixels can cross a level (a hair conservative; the exact test is in _fire).
        act = np.flatnonzero(np.abs(d) >= self._c_min * (1.0 - 1e-9))
        ev = None
        if len(act):
            ev = self._fire(act, d[act], lnew[act], lp[act], ref[act], t_us, events)
        self._last_log, self._last_gray = lnew, None
        self.t_us = t_us
        if not events:
            return None
        return ev if ev is not None else np.empty(0, EVENT_DTYPE)

    def _step_numba(self, lnew: np.ndarray, lp: np.ndarray, t_us: float, events: bool) -> np.ndarray | None:
        from perception.event_kernels import event_step

        lnew = np.ascontiguousarray(lnew)
        ev = event_step(lnew, np.ascontiguousarray(lp), self.ref, self.c_pos, self.c_neg, self.t_us,
                        t_us, float(self.cfg.refractory_us), self.last_event_us, self.net_counts, self.width)
        self._last_log, self._last_gray = lnew.copy(), None
        self.t_us = t_us
        return ev if events else None

    def _fire(self, act, d, ln, lp, r, t_us, want_events):
        up = d > 0
        c = np.where(up, self.c_pos[act], self.c_neg[act])
        pol = np.where(up, 1.0, -1.0)
        n = np.floor(np.abs(d) / c)
        # Exact count: the largest n with ref + n·pol·C still within L (same expression as the
        # scalar reference, so both agree bit for bit). floor() is at most one off.
        n = np.where(up, np.where(r + n * c > ln, n - 1, n), np.where(r - n * c < ln, n - 1, n))
        n = np.where(up, np.where(r + (n + 1) * c <= ln, n + 1, n), np.where(r - (n + 1) * c >= ln, n + 1, n))
        fired = n > 0
        act, n, c, pol, ln, lp, r = act[fired], n[fired].astype(np.int64), c[fired], pol[fired], ln[fired], lp[fired], r[fired]
        self.ref[act] = r + (n * pol) * c
        if not want_events and self.cfg.refractory_us == 0.0:
            self.net_counts[act] += (n * pol.astype(np.int64)).astype(np.int32)
            return None
        first = np.cumsum(n) - n
        total = int(n.sum())
        owner = np.repeat(np.arange(len(n)), n)
        k = (np.arange(total) - first[owner] + 1).astype(np.float64)
        cp = c[owner]
        pp = pol[owner]
        level = r[owner] + (k * pp) * cp
        l0 = lp[owner]
        l1 = ln[owner]
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(l1 == l0, 1.0, np.clip((level - l0) / (l1 - l0), 0.0, 1.0))
        t = self.t_us + frac * (t_us - self.t_us)
        pix = act[owner]
        keep = self._refractory(pix, k, t)
        pix, t, pp = pix[keep], t[keep], pp[keep]
        np.add.at(self.net_counts, pix, pp.astype(np.int32))
        if not want_events:
            return None
        order = np.argsort(t, kind="stable")
        out = np.empty(len(t), EVENT_DTYPE)
        pix_o = pix[order]
        out["x"] = pix_o % self.width
        out["y"] = pix_o // self.width
        out["t"] = t[order]
        out["p"] = pp[order]
        return out

    def _refractory(self, pix: np.ndarray, k: np.ndarray, t: np.ndarray) -> np.ndarray:
        if self.cfg.refractory_us == 0.0:  # every event is kept; t_last is never consulted
            return np.ones(len(t), bool)
        keep = np.zeros(len(t), bool)
        refr = self.cfg.refractory_us
        for kk in range(1, int(k.max()) + 1 if len(k) else 1):  # each pixel once per level k
            sel = np.flatnonzero(k == kk)
            p = pix[sel]
            ok = t[sel] - self.last_event_us[p] >= refr
            keep[sel[ok]] = True
            self.last_event_us[p[ok]] = t[sel[ok]]
        return keep

    def pop_net_counts(self) -> np.ndarray:
        """Signed emitted-event count per pixel (H, W) since the last pop, and zero it."""
        out = self.net_counts.reshape(self.height, self.width).copy()
        self.net_counts[:] = 0
        return out


def reference_step(ref: np.ndarray, last_log: np.ndarray, last_event_us: np.ndarray,
                   c_pos: np.ndarray, c_neg: np.ndarray, log_frame: np.ndarray, t0_us: float,
                   t1_us: float, refractory_us: float) -> list[tuple[int, int, float, int]]:
    """Scalar per-pixel reference of one step (pure Python loop, for tests). Mutates ``ref``,
    ``last_event_us`` (flat float64 arrays) like the simulator; returns (x, y, t_us, p) sorted
    by t (stable)."""
    h, w = log_frame.shape
    out: list[tuple[int, int, float, int]] = []
    for y in range(h):
        for x in range(w):
            i = y * w + x
            l1, l0, r = float(log_frame[y, x]), float(last_log[i]), float(ref[i])
            if l1 == r:
                continue
            pol = 1.0 if l1 > r else -1.0
            c = float(c_pos[i]) if pol > 0 else float(c_neg[i])
            k = 1
            while (r + (k * pol) * c <= l1) if pol > 0 else (r + (k * pol) * c >= l1):
                level = r + (k * pol) * c
                frac = 1.0 if l1 == l0 else min(max((level - l0) / (l1 - l0), 0.0), 1.0)
                t = t0_us + frac * (t1_us - t0_us)
                if t - float(last_event_us[i]) >= refractory_us:
                    out.append((x, y, t, int(pol)))
                    last_event_us[i] = t
                ref[i] = level
                k += 1
    out.sort(key=lambda e: e[2])
    return out
