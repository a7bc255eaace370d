"""Losses between simulated and measured sensor traces, differentiable in the simulated traces.

Impact peaks scatter strongly from one repetition of an experiment to the next (Lobovský et al.
2014: sensor 2's first peak p* ranges 1.3-2.6 over the repeated runs, its timing by a few 0.01 t*),
so a point-wise distance to one run mostly measures that scatter. Three losses, each built once from
the measured traces and the simulation's sample times, then called on the simulated series:

* ``"smoothed"``: mean square difference of the two traces after the same Gaussian smoothing
  (standard deviation ``width``). Narrow spikes lose their weight; the level and the timing of the
  loads of duration > ``width`` remain. The default.
* ``"shift"``: the smoothed distance, minimised softly over time shifts s of the measurement in
  [-max_shift, max_shift]: sum_s w_s d_s with w = softmax(-d / tau), tau = softness x (the
  unshifted distance): close to min_s d_s, and smooth in the trace, unlike the min itself. A trace that is right but early or late by
  less than max_shift costs little; use it when the timing is uncertain (gate opening, t = 0).
* ``"impact"``: per sensor and per time window (one per impact): the impulse I = integral of p dt and
  the load's centroid time t_c = integral of t p dt / I, compared as ((dt_c / T) / sigma_t)^2 +
  ((dI / I_ref) / sigma_I)^2: timing and impulse, not the peak.

All work in non-dimensional units (``time_scale`` T and ``pressure_scale`` P, e.g. sqrt(H/g) and
rho g H), so values are comparable across scenes. ``make_trace_loss`` returns a function of the
simulated series ``(n_samples, n_sensors)`` (Pa) at the sample times given, the measured traces
being constants inside it; ``docs/method.md`` shows how the three behave under shifts and spikes.
"""
from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

LOSSES = ("smoothed", "shift", "impact")


def _gauss_kernel(dt, width):
    if width <= 0:
        return np.ones(1)
    half = max(1, int(np.ceil(3.0 * width / dt)))
    s = np.arange(-half, half + 1) * dt
    k = np.exp(-0.5 * (s / width) ** 2)
    return k / k.sum()


def _smooth_np(p, kern):
    num = np.convolve(np.nan_to_num(p), kern, mode="same")
    den = np.convolve(np.isfinite(p).astype(float), kern, mode="same")
    return num / np.maximum(den, 1e-12)


def _check_inputs(t, references, n_sensors):
    t = np.asarray(t, float)
    if t.ndim != 1 or len(t) < 2 or not np.all(np.diff(t) > 0):
        raise ValueError("make_trace_loss: sample times t must be an increasing 1-D array of length >= 2")
    dts = np.diff(t)
    if np.ptp(dts) > 1e-6 * dts.mean():
        raise ValueError("make_trace_loss: sample times t must be uniformly spaced (one sample per step or per k steps)")
    refs = {}
    for col, ref in references.items():
        if not (isinstance(col, (int, np.integer)) and 0 <= col < n_sensors):
            raise ValueError(f"make_trace_loss: reference key {col!r} is not a sensor column in [0, {n_sensors})")
        tr, pr = (np.asarray(a, float) for a in ref)
        if tr.ndim != 1 or tr.shape != pr.shape or len(tr) < 2 or not np.all(np.diff(tr) > 0):
            raise ValueError(f"make_trace_loss: reference for sensor column {col} needs increasing times and as many values")
        refs[int(col)] = (tr, pr)
    if not refs:
        raise ValueError("make_trace_loss: no reference trace given")
    return t, refs


def make_trace_loss(kind: str, t: Sequence[float], references: dict, n_sensors: int, *, time_scale: float,
                    pressure_scale: float, width: float = 0.02, max_shift: float = 0.1, n_shifts: int = 21,
                    softness: float = 0.01, windows: dict | None = None, sigma_t: float = 0.05, sigma_impulse: float = 0.1,
                    t_range: tuple | None = None) -> Callable:
    """Build a loss ``f(sim) -> scalar`` for a simulated sensor series ``sim`` of shape
    ``(len(t), n_sensors)`` in Pa, sampled at the times ``t`` (s, uniform).

    references: {sensor column: (t_ref, p_ref)} measured traces in s and Pa (any sampling; they are
        interpolated onto ``t``; outside their time range a sample carries no weight).
    time_scale, pressure_scale: T (s) and P (Pa) that make times and pressures non-dimensional.
    width: Gaussian smoothing standard deviation in units of T (``smoothed``, ``shift``).
    max_shift, n_shifts, softness: the shifts tried (units of T) and the soft-min temperature of
        ``shift`` relative to the unshifted distance.
    windows: ``impact`` only: {sensor column: [(t0, t1), ...]} in units of T, one window per impact.
    sigma_t, sigma_impulse: ``impact`` scales: centroid time error in units of T, impulse error relative
        to the measured impulse.
    t_range: (t0, t1) in units of T: only samples inside count (``smoothed``, ``shift``).
    """
    if kind not in LOSSES:
        raise ValueError(f"unknown loss {kind!r}: one of {list(LOSSES)}")
    if not (time_scale > 0 and pressure_scale > 0):
        raise ValueError("make_trace_loss: time_scale and pressure_scale must be positive")
    t, refs = _check_inputs(t, references, n_sensors)
    ts = t / time_scale
    dts = ts[1] - ts[0]
    cols = sorted(refs)

    def resampled(col, shift=0.0):  # measured p* at t* - shift, NaN outside the measurement
        tr, pr = refs[col]
        trs = tr / time_scale
        return np.interp(ts - shift, trs, pr / pressure_scale, left=np.nan, right=np.nan)

    in_range = np.ones_like(ts, bool) if t_range is None else (ts >= t_range[0]) & (ts <= t_range[1])

    if kind in ("smoothed", "shift"):
        if width < 0:
            raise ValueError("make_trace_loss: width must be >= 0")
        kern = _gauss_kernel(dts, width)
        if len(kern) > len(ts):  # np.convolve's "same" would return the kernel's length
            raise ValueError(f"make_trace_loss: the smoothing (width {width:g}) spans {len(kern)} steps, the run has "
                             f"{len(ts)}: a longer end_time or a smaller width")
        shifts = np.array([0.0]) if kind == "smoothed" else np.linspace(-max_shift, max_shift, n_shifts)
        if kind == "shift" and not (max_shift > 0 and n_shifts >= 3 and n_shifts % 2 and softness > 0):
            raise ValueError("make_trace_loss: 'shift' needs max_shift > 0, an odd n_shifts >= 3 and softness > 0")
        # (n_shifts, n_t, n_cols): smoothed measurement and its weight (0 outside the data or t_range)
        ref = np.stack([np.stack([resampled(c, s) for c in cols], -1) for s in shifts])
        wts = (np.isfinite(ref) & in_range[None, :, None]).astype(float)
        ref_s = np.stack([np.stack([_smooth_np(ref[k, :, j], kern) for j in range(len(cols))], -1)
                          for k in range(len(shifts))])
        ref_s = np.where(wts > 0, ref_s, 0.0)
        norm = np.maximum(wts.sum(axis=(1, 2)), 1.0)
        if np.all(wts.sum(axis=(1, 2)) == 0):
            raise ValueError("make_trace_loss: the measured traces do not overlap the simulated times (t_range)")
        # the simulated side: the same Gaussian, normalised at the series' ends
        kern_j = jnp.asarray(kern)
        edge = np.convolve(np.ones_like(ts), kern, mode="same")
        cols_j = jnp.asarray(cols)

        def loss(sim):
            s = jnp.asarray(sim)[:, cols_j] / pressure_scale
            sm = jnp.stack([jnp.convolve(s[:, j], kern_j, mode="same") for j in range(len(cols))], -1) / edge[:, None]
            d = jnp.sum(wts * (sm[None] - ref_s) ** 2, axis=(1, 2)) / norm  # per shift
            if kind == "smoothed":
                return d[0]
            # soft arg-min over the shifts; the temperature scales with the unshifted distance
            temp = softness * d[len(shifts) // 2] + 1e-12
            w = jax.nn.softmax(-d / temp)
            return jnp.sum(w * d)

        return loss

    # impact
    if not windows:
        raise ValueError("make_trace_loss: 'impact' needs windows {sensor column: [(t0, t1), ...]} in units of T")
    terms = []
    for col, wins in windows.items():
        if col not in refs:
            raise ValueError(f"make_trace_loss: impact window for sensor column {col} without a reference trace")
        tr, pr = refs[col]
        trs, prs = tr / time_scale, pr / pressure_scale
        for (a, b) in wins:
            if not b > a:
                raise ValueError(f"make_trace_loss: impact window ({a}, {b}) must have t1 > t0")
            sel = (trs >= a) & (trs <= b)
            if sel.sum() < 2:
                raise ValueError(f"make_trace_loss: the measurement of sensor column {col} has no data in ({a}, {b})")
            pp = np.maximum(prs[sel], 0.0)
            imp = float(np.trapezoid(pp, trs[sel]))
            if imp <= 0:
                raise ValueError(f"make_trace_loss: no load in the measurement of sensor column {col} in ({a}, {b})")
            tc = float(np.trapezoid(pp * trs[sel], trs[sel]) / imp)
            msk = ((ts >= a) & (ts <= b)).astype(float)
            if msk.sum() < 2:
                raise ValueError(f"make_trace_loss: impact window ({a}, {b}) holds fewer than 2 simulated samples")
            terms.append((col, msk, imp, tc))

    def loss(sim):
        s = jnp.asarray(sim) / pressure_scale
        total = 0.0
        for col, msk, imp, tc in terms:
            pp = jnp.maximum(s[:, col], 0.0) * msk
            i_sim = jnp.sum(pp) * dts
            tc_sim = jnp.sum(pp * ts) * dts / jnp.maximum(i_sim, 1e-12)
            tc_sim = jnp.where(i_sim > 1e-12, tc_sim, 0.5 * (ts[msk > 0][0] + ts[msk > 0][-1]))  # no load: mid-window
            total = total + ((tc_sim - tc) / sigma_t) ** 2 + ((i_sim - imp) / (imp * sigma_impulse)) ** 2
        return total / len(terms)

    return loss
