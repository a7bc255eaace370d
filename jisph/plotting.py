"""Figures of a run written by ``jisph run`` (``jisph.io`` layout), matplotlib with the Agg backend.

``plot_run(run_dir, data_dir=None)`` writes, into the run directory:

* ``sensors.png``: one panel per sensor (all on one panel beyond 6). In Pa against t (s); for a
  ``lobovsky`` run in p* = p / (rho0 g H) against t* = t sqrt(g/H), the simulated trace raw (light) and
  smoothed over 0.02 t* like ``experiments/lobovsky.py``, and, when water_height = 0.3 m and the data are
  found (``jisph.reference.load_lobovsky``), experimental run 5 (sensors 2 and 4) and the 2.5-97.5 %
  band of sensor 2; impact peaks above the axis (3 p*) are marked at its top with their value. For a
  ``hydrostatic`` run the theory rho0 g (floor + H_v - y) at each sensor (H_v the settled depth) is
  drawn and the axis holds it within +-5 %. Not written when the run has no sensors.
* ``snapshots.png`` and ``speed.png``: up to 6 snapshots spread over the run (first and last
  included), fluid particles coloured by pressure (p* for lobovsky) and by speed |u| (m/s), wall
  particles grey, axes in m, a perceptually uniform colour map (``CMAP``). 3-D runs show the slice
  |z - z_mid| < dx (z_mid the middle of the particles' z range) seen along z.
"""
from __future__ import annotations

import math
import os

import numpy as np

from . import traces
from .io import read_run

SMOOTH = 0.02  # t*, as experiments/lobovsky.py
CMAP = "viridis"  # perceptually uniform: jet's bright bands read as features that are not there
P_TOP = 3.0  # p*: the sensor axes' top (the impact peaks above it are marked, not drawn)


def mark_clipped(ax, t, p, top, color="C3"):
    """Mark each excursion of ``p`` above ``top`` (the axis' upper limit) by a triangle at the top
    edge, the three highest with their value; returns how many were marked."""
    t, p = np.asarray(t), np.asarray(p)
    over = np.flatnonzero(p > top)
    if len(over) == 0:
        return 0
    runs = np.split(over, np.flatnonzero(np.diff(over) > 1) + 1)
    peaks = np.array([r[np.argmax(p[r])] for r in runs])
    ax.plot(t[peaks], np.full(len(peaks), top), "v", color=color, ms=5, clip_on=False,
            label=f"peak above {top:g} (clipped; highest: {p[peaks].max():.3g})")
    written = []
    for i in peaks[np.argsort(-p[peaks])]:  # the highest three, apart enough to be read
        if len(written) == 3:
            break
        if all(abs(t[i] - tw) > 0.03 * (t[-1] - t[0]) for tw in written):
            ax.annotate(f"{p[i]:.2g}", (t[i], top), xytext=(3, -9), textcoords="offset points", fontsize=7, color=color)
            written.append(t[i])
    return len(peaks)


def lobovsky_panel(ax, t_star, p_star, name, exp=None, raw=True, top=P_TOP, color="C3", label="jisph"):
    """One Lobovsky sensor in p* against t*: the experiment's band (sensor 2) and run 5 where given,
    the simulated trace raw (light) and smoothed over SMOOTH t*, the peaks above ``top`` marked."""
    if exp is not None and name == "sensor2":
        b = exp["sensor2_band"]
        ax.fill_between(b["t"], b["lo"], b["hi"], color="0.85", label="experiment 2.5-97.5 %")
    if exp is not None and name in exp:
        ax.plot(exp[name]["t"], exp[name]["p"], "k-", lw=0.6, label="experiment, run 5")
    if raw:
        ax.plot(t_star, p_star, "-", color=color, alpha=0.25, lw=0.5)
    ax.plot(t_star, traces.smooth(t_star, p_star, SMOOTH), "-", color=color, lw=1, label=f"{label} (smoothed {SMOOTH} t*)")
    ax.set_ylim(-0.2, top)
    mark_clipped(ax, t_star, p_star, top, color)
    ax.set_ylabel(f"{name}: p* = p / (rho g H)")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _lobovsky_scales(meta):
    """(T, P, H) for a lobovsky run, else None."""
    if meta.get("scene") != "lobovsky":
        return None
    H = (meta.get("parameters") or {}).get("water_height")
    if not H:
        return None
    g = float(np.linalg.norm(meta.get("gravity", [0.0, -9.81]))) or 9.81
    rho0 = float(meta.get("rho0", 997.0))
    return math.sqrt(H / g), rho0 * g * H, float(H)


def plot_sensors(run: dict, path: str, data_dir: str | None = None, notes: list | None = None) -> str | None:
    """Write the sensor figure to ``path``; returns it, or None if the run has no sensors."""
    sens = run.get("sensors")
    if not sens or len(sens["names"]) == 0 or len(sens["t"]) == 0:
        return None
    notes = notes if notes is not None else []
    meta = run.get("metadata", {})
    names, t, p = sens["names"], np.asarray(sens["t"], float), np.asarray(sens["p"], float)
    lob = _lobovsky_scales(meta)
    exp = None
    if lob is not None:
        T, P, H = lob
        tt, pp = t / T, p / P
        xlabel, unit = "t* = t sqrt(g/H)", "p* = p / (rho g H)"
        if abs(H - 0.3) < 1e-9:
            from .reference import load_lobovsky

            try:
                exp = load_lobovsky(data_dir)
            except (FileNotFoundError, OSError) as e:
                notes.append(f"no experiment in the plot: {e}")
    else:
        tt, pp = t, p
        xlabel, unit = "t (s)", "p (Pa)"
    panels = len(names) <= 6
    n_ax = len(names) if panels else 1
    theory = _hydrostatic_theory(meta, names)
    plt = _plt()
    fig, axes = plt.subplots(n_ax, 1, figsize=(9, 2.6 * n_ax + 0.6), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for k, name in enumerate(names):
        ax = axes[k] if panels else axes[0]
        if lob is not None:
            lobovsky_panel(ax, tt, pp[:, k], name, exp, color="C3" if panels else f"C{k}", label=name)
        else:
            ax.plot(tt, pp[:, k], "-", color="C0" if panels else f"C{k}", lw=0.8, label=name)
            if theory and name in theory:
                ref = theory[name]
                ax.axhline(ref, color="k", lw=0.8, ls="--", label=f"rho g (floor + H_v - y) = {ref:.5g} Pa")
                lo, hi = np.percentile(pp[:, k], [1, 99])
                ax.set_ylim(min(0.95 * ref, lo), max(1.05 * ref, hi))
        if panels:
            if lob is None:
                ax.set_ylabel(f"{name}: {unit}")
            ax.legend(loc="upper left", fontsize=8)
    if not panels:
        axes[0].set_ylabel(unit)
        axes[0].legend(loc="upper left", fontsize=7, ncol=3)
    axes[-1].set_xlabel(xlabel)
    axes[0].set_title(f"{meta.get('name', meta.get('scene', 'run'))}: sensors")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _hydrostatic_theory(meta, names):
    """sensor name -> rho0 g (floor + H_v - y) (Pa) for a hydrostatic run (H_v the depth the water has once
    settled, ``scene_info["depth_volume"]``), else {}."""
    info = meta.get("scene_info") or {}
    if meta.get("scene") != "hydrostatic" or "depth_volume" not in info:
        return {}
    g = float(np.linalg.norm(meta.get("gravity", [0.0, -9.81])))
    top = float(info.get("floor_y", 0.0)) + float(info["depth_volume"])
    out = {}
    for s in meta.get("sensors") or []:
        if s.get("name") in names:
            out[s["name"]] = float(meta.get("rho0", 997.0)) * g * (top - float(s["position"][1]))
    return out


def _pick(n, k=6):
    return sorted(set(np.round(np.linspace(0, n - 1, min(k, n))).astype(int).tolist()))


def plot_snapshots(run: dict, path: str, field: str = "p") -> str | None:
    """Write the snapshot grid to ``path``, fluid coloured by ``field`` ("p": pressure, "speed": |u| in
    m/s); returns it, or None if the run has no snapshots."""
    snaps = run.get("snapshots") or []
    if not snaps:
        return None
    meta = run.get("metadata", {})
    chosen = [snaps[i] for i in _pick(len(snaps))]
    dim = chosen[0]["x"].shape[1]
    dx = float(meta.get("dx") or 0.0)
    if dim == 3:
        z = chosen[0]["x"][:, 2]
        zmid = 0.5 * (z.min() + z.max())
        half = dx if dx > 0 else 0.05 * (z.max() - z.min())
    lob = _lobovsky_scales(meta)
    if field == "speed":
        scale, unit = 1.0, "speed |u| (m/s)"
    else:
        scale, unit = (lob[1], "p* = p / (rho g H)") if lob else (1.0, "p (Pa)")
    views = []
    for s in chosen:
        x, kind = s["x"], s["kind"]
        c = np.linalg.norm(np.asarray(s["u"], float), axis=1) if field == "speed" else np.asarray(s["p"], float) / scale
        sel = np.ones(len(x), bool) if dim < 3 else np.abs(x[:, 2] - zmid) < half
        views.append((s["t"], x[sel], c[sel], kind[sel]))
    allx = np.concatenate([v[1][:, :2] for v in views if len(v[1])] or [np.zeros((1, 2))])
    lo, hi = allx.min(0), allx.max(0)
    span = np.maximum(hi - lo, 1e-9)
    lo, hi = lo - 0.02 * span, hi + 0.02 * span
    fluid_c = np.concatenate([v[2][v[3] == 0] for v in views] + [np.zeros(1)])
    vmax = 1.2 if (lob and field == "p") else max(float(np.percentile(fluid_c, 99)), 1e-12)
    vmin = 0.0 if field == "speed" or lob else min(0.0, float(np.percentile(fluid_c, 1)))
    k = len(views)
    ncol = min(3, k)
    nrow = math.ceil(k / ncol)
    aspect = span[1] / span[0]
    w = 4.6
    plt = _plt()
    fig, axes = plt.subplots(nrow, ncol, figsize=(w * ncol + 1.2, max(1.5, w * aspect) * nrow + 1.0), squeeze=False,
                             layout="constrained")
    pts_per_m = 72.0 * w * 0.8 / (hi[0] - lo[0])
    size = float(np.clip((0.9 * (dx if dx > 0 else span[0] / 100) * pts_per_m) ** 2, 0.05, 30.0))
    T = lob[0] if lob else None
    sc = None
    for i, (ax, (t, x, c, kind)) in enumerate(zip(axes.ravel(), views)):
        wall, fluid = kind != 0, kind == 0
        ax.scatter(x[wall, 0], x[wall, 1], s=size, c="0.6", linewidths=0, marker="s")
        sc = ax.scatter(x[fluid, 0], x[fluid, 1], s=size, c=c[fluid], cmap=CMAP, vmin=vmin, vmax=vmax, linewidths=0)
        ax.set_title(f"t = {t:.4g} s" + (f"  (t* = {t / T:.2f})" if T else "") + ("  z-slice" if dim == 3 else ""),
                     fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.tick_params(labelsize=7)
        if i % ncol == 0:
            ax.set_ylabel("y (m)", fontsize=8)
        if i >= k - ncol:
            ax.set_xlabel("x (m)", fontsize=8)
    for ax in axes.ravel()[k:]:
        ax.set_visible(False)
    over = bool(np.any(fluid_c > vmax))
    fig.colorbar(sc, ax=axes.ravel().tolist(), label=unit + "; walls grey", shrink=0.9,
                 extend="max" if over else "neither")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(run_dir: str, data_dir: str | None = None, out_dir: str | None = None) -> tuple[list, list]:
    """Write sensors.png, snapshots.png and speed.png for the run in ``run_dir`` (into ``out_dir``, default the run
    directory). Returns (paths written, notes)."""
    run = read_run(run_dir)
    base = run_dir if os.path.isdir(run_dir) else os.path.dirname(run_dir)
    out_dir = out_dir or base
    os.makedirs(out_dir, exist_ok=True)
    notes = []
    written = []
    for name, what, fn in (("sensors.png", "sensors", lambda q: plot_sensors(run, q, data_dir, notes)),
                           ("snapshots.png", "snapshots", lambda q: plot_snapshots(run, q)),
                           ("speed.png", "snapshots", lambda q: plot_snapshots(run, q, "speed"))):
        q = fn(os.path.join(out_dir, name))
        if q:
            written.append(q)
        else:
            notes.append(f"nothing to plot: {name} not written (the run has no {what})")
    return written, notes


def plot_calibration(path: str, scene, data: dict, series: dict, history) -> str:
    """before_after.png of ``jisph calibrate``: each fitted sensor's measured trace with the simulated
    ones before and after (non-dimensional by the scene's scales), and the loss per iteration."""
    from .calibrate import scales

    plt = _plt()
    T, P = scales(scene)
    names = [s.name for s in scene.sensors]
    fig, axes = plt.subplots(len(data) + 1, 1, figsize=(8, 2.6 * (len(data) + 1)), squeeze=False)
    axes = axes[:, 0]
    for ax, (name, (t, p)) in zip(axes, data.items()):
        j = names.index(name)
        ax.plot(np.asarray(t) / T, np.asarray(p) / P, color="0.6", lw=0.8, label="measured")
        for label, style in (("before", "--"), ("after", "-")):
            ts, s = series[label]
            ax.plot(ts / T, traces.smooth(ts / T, s[:, j] / P, SMOOTH), style, lw=1.2, label=f"{label} (smoothed {SMOOTH})")
        ts = series["after"][0] / T
        ax.set_xlim(ts[0], ts[-1])
        ax.set_ylabel(f"{name}: p / P")
        ax.legend(fontsize=7, loc="upper left")
    lob = getattr(scene, "name", "") == "lobovsky"
    axes[0].set_title(f"P = {P:.4g} Pa" + (" = rho g H" if lob else " (scene.info pressure_scale)")
                      + f", T = {T:.4g} s" + (" = sqrt(H/g): p / P = p*, t / T = t*" if lob else " (scene.info time_scale)"),
                      fontsize=9)
    axes[-2].set_xlabel("t / T (simulated time over the scene's time scale)")
    ax = axes[-1]
    ax.semilogy(np.arange(len(history.loss)), history.loss, "o-", ms=3)
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss (misfit to the data)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
