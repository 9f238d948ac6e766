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
- :func:`event_step_gray`: the same events from gray frames, with the count path's threshold
  pre-filter: only pixels that can cross a level take the logarithm (of the new and of the
  previous frame), so a step costs two comparisons per quiet pixel plus the work per event.
  Its logarithm is libm's, numpy's may differ in the last bit (timestamps then agree to
  ~1e-10 µs); :func:`event_step` on numpy log frames is the bit-exact path.

Sorting (:func:`sort_events`): a stable counting sort on the event's time bucket (one bucket
per event on average) followed by an insertion pass inside the buckets: the same order as a
stable merge sort by t (ties keep pixel, then crossing order), in O(n) for the near-uniform
times of one step instead of O(n log n).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from perception.events import EVENT_DTYPE

__all__ = ["candidates", "count_step", "event_step", "event_step_gray", "sort_events", "thresholds"]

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


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _band(e, exp_cp, exp_cn, eps):
    """(I−, I+): the intensity-domain crossing thresholds of a pixel whose reference is
    ``log(e)``, widened by the margin (scalars only, so inlining costs nothing)."""
    return 255.0 * (e * exp_cn - eps) * (1.0 + _MARGIN), 255.0 * (e * exp_cp - eps) * (1.0 - _MARGIN)


@njit(cache=True, nogil=True, error_model="numpy")
def thresholds(ref, c_pos, c_neg, eps, thr_lo, thr_hi, exp_cp, exp_cn, e_ref):
    """Intensity-domain crossing thresholds of every pixel (DN), widened by the margin, the
    per-pixel factors ``exp(C+)``, ``exp(−C−)`` and ``exp(ref)``. A pixel that fires ``n``
    levels multiplies ``exp(ref)`` by ``exp(±C)^n`` instead of taking an exponential (relative
    drift ~1e-16 per event, far inside the 1e-7 margin)."""
    for i in range(len(ref)):
        exp_cp[i] = math.exp(c_pos[i])
        exp_cn[i] = math.exp(-c_neg[i])
        e = e_ref[i] = math.exp(ref[i])
        thr_lo[i], thr_hi[i] = _band(e, exp_cp[i], exp_cn[i], eps)


@njit(cache=True, nogil=True, error_model="numpy")
def candidates(gray, thr_lo, thr_hi, out):
    """Indices of the pixels outside their (I−, I+) band into ``out``; returns how many. A
    branch-free compaction (each pixel is written, the count advances by the test), so the
    scan costs no mispredicted branches on the ~10–30 % of pixels that move per step."""
    k = 0
    for i in range(len(gray)):
        g = float(gray[i])
        out[k] = i
        k += (g <= thr_lo[i]) | (g >= thr_hi[i])
    return k


@njit(cache=True, nogil=True, error_model="numpy")
def count_step(gray, ref, c_pos, c_neg, eps, thr_lo, thr_hi, exp_cp, exp_cn, e_ref, net_counts, scratch):
    """Advance every pixel to ``gray`` (flat, DN) and add its signed crossings to
    ``net_counts``; returns the number of pixels that fired. ``scratch``: (H·W,) int64.

    A pixel that certainly crossed exactly one level (its intensity beyond the one-level
    threshold and short of the two-level one, both by the margin) takes no logarithm: the
    count is 1 and ``ref`` moves by one level (the reference's expression). Only pixels near a
    threshold or beyond two levels take the exact log-domain count."""
    fired = 0
    inv255 = 1.0 / 255.0
    lo_m, hi_m = 1.0 - _MARGIN, 1.0 + _MARGIN
    for j in range(candidates(gray, thr_lo, thr_hi, scratch)):
        i = scratch[j]
        g = float(gray[i])
        e = e_ref[i]
        r = ref[i]
        up = g >= thr_hi[i]
        f = exp_cp[i] if up else exp_cn[i]
        a1 = e * f - eps
        a2 = e * f * f - eps
        if up:
            one = a1 > 0 and g >= 255.0 * a1 * hi_m and g < 255.0 * a2 * lo_m
        else:
            one = a2 > 0 and g <= 255.0 * a1 * lo_m and g > 255.0 * a2 * hi_m
        if one:
            n = 1
        else:
            ln = math.log(eps + g * inv255)
            d = ln - r
            if d == 0.0:
                continue
            up = d > 0
            n = _exact_count(d, r, ln, c_pos[i] if up else c_neg[i], up)
            if n <= 0:
                continue
            f = exp_cp[i] if up else exp_cn[i]
        c = c_pos[i] if up else c_neg[i]
        pol = 1.0 if up else -1.0
        ref[i] = r + (n * pol) * c
        net_counts[i] += int(n) if up else -int(n)
        e = e_ref[i] = e * (f if n == 1 else f ** n)
        thr_lo[i], thr_hi[i] = _band(e, exp_cp[i], exp_cn[i], eps)
        fired += 1
    return fired


@njit(cache=True, nogil=True, error_model="numpy")
def event_step(lnew, lprev, ref, c_pos, c_neg, t0, t1, refractory_us, last_event_us, net_counts, width):
    """One step from log frame ``lprev`` (at t0) to ``lnew`` (at t1), all flat float64.
    Returns the emitted events (:data:`perception.events.EVENT_DTYPE`, row-major pixels of
    ``width``) sorted by t (stable: ties in pixel order, then crossing order)."""
    npx = len(lnew)
    fired_idx, fired_n = np.empty(npx, np.int64), np.empty(npx, np.int64)
    nf = 0
    total = 0
    for i in range(npx):
        d = lnew[i] - ref[i]
        if d == 0.0:
            continue
        up = d > 0
        n = _exact_count(d, ref[i], lnew[i], c_pos[i] if up else c_neg[i], up)
        if n > 0:
            fired_idx[nf], fired_n[nf] = i, n if up else -n
            nf += 1
            total += n
    return _emit(fired_idx, fired_n, lnew[fired_idx[:nf]], lprev[fired_idx[:nf]], nf, total, ref, c_pos, c_neg,
                 t0, t1, refractory_us, last_event_us, net_counts, width)


@njit(cache=True, nogil=True, error_model="numpy")
def _emit(fired_idx, fired_n, fired_ln, fired_l0, nf, total, ref, c_pos, c_neg, t0, t1, refractory_us,
          last_event_us, net_counts, width):
    """Events of the ``nf`` fired pixels (index, signed level count, log intensity now and at
    t0; ``total`` = Σ|count|): each crossing timed by linear interpolation in the log domain,
    the refractory period applied per pixel in time order, the reference moved to the last
    crossing level. Returns them sorted by t (:func:`sort_events`)."""
    ev = np.empty(total, EVENT_DTYPE)
    m = 0
    dt = t1 - t0
    for j in range(nf):
        i, sn, l1, l0 = fired_idx[j], fired_n[j], fired_ln[j], fired_l0[j]
        up = sn > 0
        n = sn if up else -sn
        y = i // width
        x = i - y * width
        r = ref[i]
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
                ev[m]["x"] = x
                ev[m]["y"] = y
                ev[m]["t"] = t
                ev[m]["p"] = 1 if up else -1
                net_counts[i] += 1 if up else -1
                m += 1
        ref[i] = r + (n * p) * c
    return sort_events(ev[:m], t0, dt)


@njit(cache=True, nogil=True, error_model="numpy")
def sort_events(ev, t0, dt):
    """A copy of the events ``ev`` reordered by t, stable (see the module docstring); ``t0``,
    ``dt``: the step's time span (bucket range; times outside it are clamped into it)."""
    m = len(ev)
    out = np.empty(m, EVENT_DTYPE)
    if m == 0:
        return out
    scale = m / dt if dt > 0 else 0.0
    key = np.empty(m, np.int64)
    start = np.zeros(m + 1, np.int64)
    for k in range(m):
        b = min(max(int((ev[k]["t"] - t0) * scale), 0), m - 1)
        key[k] = b
        start[b + 1] += 1
    for b in range(m):
        start[b + 1] += start[b]
    for k in range(m):
        j = start[key[k]]
        start[key[k]] = j + 1
        out[j] = ev[k]
    for k in range(1, m):  # buckets are in order: only moves within a bucket remain
        if not out[k - 1]["t"] > out[k]["t"]:
            continue
        rec = out[k]
        x, y, t, p = rec["x"], rec["y"], rec["t"], rec["p"]
        j = k - 1
        while j >= 0 and out[j]["t"] > t:
            out[j + 1] = out[j]
            j -= 1
        out[j + 1]["x"], out[j + 1]["y"], out[j + 1]["t"], out[j + 1]["p"] = x, y, t, p
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def event_step_gray(gray, prev_gray, prev_log, use_prev_log, ref, c_pos, c_neg, eps, thr_lo, thr_hi, exp_cp,
                    exp_cn, e_ref, t0, t1, refractory_us, last_event_us, net_counts, step, ln_cache, ln_step,
                    fired_idx, fired_n, fired_ln, fired_l0, width):
    """:func:`event_step` from gray frames (flat, DN) with the threshold pre-filter. The
    previous frame is ``prev_log`` (log intensity) when ``use_prev_log``, else ``prev_gray``
    (its logarithm reused from ``ln_cache`` where this kernel took it in the previous step,
    ``ln_step[i] == step - 1``). ``fired_*`` are (H·W,) scratch. Updates ``ref``, the
    thresholds, ``last_event_us``, ``net_counts`` and the cache; returns the events
    (:data:`perception.events.EVENT_DTYPE`, sorted by t) and the fired-pixel count."""
    inv255 = 1.0 / 255.0
    nf = 0
    total = 0
    nc = candidates(gray, thr_lo, thr_hi, fired_idx)
    for j in range(nc):
        i = fired_idx[j]  # nf <= j: the fired list overwrites only candidates already read
        g = float(gray[i])
        ln = math.log(eps + g * inv255)
        cached = ln_step[i] == step - 1
        l_prev = ln_cache[i]
        ln_cache[i], ln_step[i] = ln, step
        r = ref[i]
        d = ln - r
        if d == 0.0:
            continue
        up = d > 0
        n = _exact_count(d, r, ln, c_pos[i] if up else c_neg[i], up)
        if n > 0:
            fired_idx[nf], fired_n[nf], fired_ln[nf] = i, n if up else -n, ln
            if use_prev_log:
                fired_l0[nf] = prev_log[i]
            elif cached:
                fired_l0[nf] = l_prev
            else:
                fired_l0[nf] = math.log(eps + float(prev_gray[i]) * inv255)
            nf += 1
            total += n
    ev = _emit(fired_idx, fired_n, fired_ln, fired_l0, nf, total, ref, c_pos, c_neg, t0, t1, refractory_us,
               last_event_us, net_counts, width)
    for j in range(nf):  # the thresholds follow the moved references
        i, sn = fired_idx[j], fired_n[j]
        f = exp_cp[i] if sn > 0 else exp_cn[i]
        e = e_ref[i] = e_ref[i] * (f if sn == 1 or sn == -1 else f ** abs(sn))
        thr_lo[i], thr_hi[i] = _band(e, exp_cp[i], exp_cn[i], eps)
    return ev, nf
