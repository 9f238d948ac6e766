"""Compiled (numba) event-synthesis kernels: the same model as :mod:`perception.events`.

Two kernels, both one pass over the pixels and bit-compatible with the numpy reference (the
same float64 expressions in the same order):

- :func:`count_step` (BEM fast path, no refractory period, no event list): works on the
  grayscale frame directly. Each pixel keeps its two crossing thresholds *in the intensity
  domain*, ``I± = 255·(exp(ref ± C±) − eps)``; a pixel whose intensity lies strictly inside
  ``(I−, I+)`` (widened by a relative 1e-7 for the rounding of exp/log) cannot cross a level
  and costs two comparisons. Only the others take ``log(eps + I/255)`` and the exact count,
  then refresh their thresholds. With typical ego-motion only a small fraction of pixels fire
  per sub-frame, so the logarithm — the dominant cost of a dense ESIM — is mostly skipped.
  No timestamps are needed for a count, so neither is the previous frame.
- :func:`event_step` (events wanted, or a refractory period): log frames in, every crossing
  with its interpolated float64 timestamp out, refractory filtering per pixel in time order
  (ESIM: a dropped event still moves the reference), then a stable sort by time.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["count_step", "event_step", "thresholds"]

_MARGIN = 1e-7  # relative widening of the intensity-domain thresholds (exp/log rounding)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _exact_count(d, r, ln, c, up):
    """The largest n with ``ref ± n·C`` still within L (the reference's expression)."""
    n = math.floor(abs(d) / c)
    if up:
        if r + n * c > ln:
            n -= 1
        if r + (n + 1) * c <= ln:
            n += 1
    else:
        if r - n * c < ln:
            n -= 1
        if r - (n + 1) * c >= ln:
            n += 1
    return n


@njit(cache=True, nogil=True, error_model="numpy")
def thresholds(ref, c_pos, c_neg, eps, thr_lo, thr_hi, exp_cp, exp_cn):
    """Intensity-domain crossing thresholds of every pixel (DN), widened by the margin, and
    the per-pixel factors ``exp(C+)``, ``exp(−C−)`` (one exp per fired pixel afterwards)."""
    for i in range(len(ref)):
        exp_cp[i] = math.exp(c_pos[i])
        exp_cn[i] = math.exp(-c_neg[i])
        e = math.exp(ref[i])
        thr_hi[i] = 255.0 * (e * exp_cp[i] - eps) * (1.0 - _MARGIN)
        thr_lo[i] = 255.0 * (e * exp_cn[i] - eps) * (1.0 + _MARGIN)


@njit(cache=True, nogil=True, error_model="numpy")
def count_step(gray, ref, c_pos, c_neg, eps, thr_lo, thr_hi, exp_cp, exp_cn, net_counts):
    """Advance every pixel to ``gray`` (flat, DN) and add its signed crossings to
    ``net_counts``; returns the number of pixels that fired."""
    fired = 0
    inv255 = 1.0 / 255.0
    for i in range(len(gray)):
        g = float(gray[i])
        if thr_lo[i] < g < thr_hi[i]:
            continue
        ln = math.log(eps + g * inv255)
        r = ref[i]
        d = ln - r
        if d == 0.0:
            continue
        up = d > 0
        c = c_pos[i] if up else c_neg[i]
        n = _exact_count(d, r, ln, c, up)
        if n <= 0:
            continue
        pol = 1.0 if up else -1.0
        r = r + (n * pol) * c
        ref[i] = r
        net_counts[i] += int(n) if up else -int(n)
        e = math.exp(r)
        thr_hi[i] = 255.0 * (e * exp_cp[i] - eps) * (1.0 - _MARGIN)
        thr_lo[i] = 255.0 * (e * exp_cn[i] - eps) * (1.0 + _MARGIN)
        fired += 1
    return fired


@njit(cache=True, nogil=True, error_model="numpy")
def event_step(lnew, lprev, ref, c_pos, c_neg, t0, t1, refractory_us, last_event_us, net_counts):
    """One step from log frame ``lprev`` (at t0) to ``lnew`` (at t1), all flat float64.
    Returns (pixel index int64, t float64 µs, polarity int8) of the emitted events sorted by
    t (stable: ties in pixel order, then crossing order)."""
    npx = len(lnew)
    counts = np.zeros(npx, np.int64)
    total = 0
    for i in range(npx):
        d = lnew[i] - ref[i]
        if d == 0.0:
            continue
        up = d > 0
        n = _exact_count(d, ref[i], lnew[i], c_pos[i] if up else c_neg[i], up)
        if n > 0:
            counts[i] = n
            total += n
    pix = np.empty(total, np.int64)
    ts = np.empty(total, np.float64)
    pol = np.empty(total, np.int8)
    m = 0
    dt = t1 - t0
    for i in range(npx):
        n = counts[i]
        if n == 0:
            continue
        r, l1, l0 = ref[i], lnew[i], lprev[i]
        up = l1 > r
        c = c_pos[i] if up else c_neg[i]
        p = 1.0 if up else -1.0
        for k in range(1, n + 1):
            level = r + (k * p) * c
            if l1 == l0:
                frac = 1.0
            else:
                frac = min(max((level - l0) / (l1 - l0), 0.0), 1.0)
            t = t0 + frac * dt
            if refractory_us == 0.0 or t - last_event_us[i] >= refractory_us:
                if refractory_us != 0.0:
                    last_event_us[i] = t
                pix[m] = i
                ts[m] = t
                pol[m] = 1 if up else -1
                net_counts[i] += 1 if up else -1
                m += 1
        ref[i] = r + (n * p) * c
    pix, ts, pol = pix[:m], ts[:m], pol[:m]
    order = np.argsort(ts, kind="mergesort")
    return pix[order], ts[order], pol[order]
