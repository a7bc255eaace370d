"""Features of pressure traces (numpy): arrival, first peak, impulse, smoothing, band agreement.

All take a time array ``t`` and a trace ``p`` in the same (usually non-dimensional) units.
"""
from __future__ import annotations

import numpy as np


def smooth(t, p, width):
    """Centred moving average over a window of ``width`` (in units of t)."""
    t = np.asarray(t, float)
    p = np.asarray(p, float)
    if width <= 0 or len(t) < 2:
        return p.copy()
    c = np.concatenate([[0.0], np.cumsum(p)])
    lo = np.searchsorted(t, t - width / 2, side="left")
    hi = np.searchsorted(t, t + width / 2, side="right")
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def arrival(t, p, threshold):
    """First time p exceeds ``threshold`` (NaN if never)."""
    hit = np.nonzero(np.asarray(p) > threshold)[0]
    return float(t[hit[0]]) if len(hit) else float("nan")


def first_impact(t, p, threshold, window):
    """(arrival, first peak, impulse) of the first impact: the peak and the integral of p over
    [arrival, arrival + window]."""
    t = np.asarray(t, float)
    p = np.asarray(p, float)
    ta = arrival(t, p, threshold)
    if not np.isfinite(ta):
        return ta, float("nan"), float("nan")
    sel = (t >= ta) & (t <= ta + window)
    return ta, float(p[sel].max()), float(np.trapezoid(p[sel], t[sel]))


def band_fraction(t_sim, p_sim, t_band, lo, hi, t_range):
    """Fraction of the band's instants in ``t_range`` where the simulated trace (interpolated onto
    them) lies inside [lo, hi]."""
    t_band = np.asarray(t_band)
    sel = (t_band >= t_range[0]) & (t_band <= t_range[1])
    ps = np.interp(t_band[sel], t_sim, p_sim)
    return float(np.mean((ps >= np.asarray(lo)[sel]) & (ps <= np.asarray(hi)[sel])))


def noise(t, p, width, t_range):
    """RMS of the raw trace minus its moving average over ``width`` (``smooth``), over the instants
    in ``t_range``: the high-frequency content a smoothed comparison hides."""
    t = np.asarray(t, float)
    p = np.asarray(p, float)
    sel = (t >= t_range[0]) & (t <= t_range[1])
    if not np.any(sel):
        return float("nan")
    return float(np.sqrt(np.mean((p - smooth(t, p, width))[sel] ** 2)))


def level(t, p, t_range):
    """Mean of p over the instants in ``t_range`` (NaN where none)."""
    t = np.asarray(t, float)
    sel = (t >= t_range[0]) & (t <= t_range[1])
    return float(np.mean(np.asarray(p, float)[sel])) if np.any(sel) else float("nan")
