"""Figures of a run written by ``jisph run`` (``jisph.io`` layout), matplotlib with the Agg backend.

``plot_run(run_dir, data_dir=None)`` writes, into the run directory:

* ``sensors.png``: one panel per sensor (all on one panel beyond 6). In Pa against t (s); for a
  ``lobovsky`` run in p* = p / (rho0 g H) against t* = t sqrt(g/H), the simulated trace raw (light) and
  smoothed over 0.02 t* like ``experiments/lobovsky.py``, and, when water_height = 0.3 m and the data are
  found (``jisph.reference.load_lobovsky``), experimental run 5 (sensors 2 and 4) and the 2.5-97.5 %
  band of sensor 2. Not written when the run has no sensors.
* ``snapshots.png``: up to 6 snapshots spread over the run (first and last included), fluid particles
  coloured by pressure (p* for lobovsky), wall particles grey. 3-D runs show the slice
  |z - z_mid| < dx (z_mid the middle of the particles' z range) seen along z.
"""
from __future__ import annotations

import math
import os

import numpy as np

from . import traces
from .io import read_run

SMOOTH = 0.02  # t*, as experiments/lobovsky.py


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
        xlabel, unit = "t* = t sqrt(g/H)", "p*"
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
    plt = _plt()
    fig, axes = plt.subplots(n_ax, 1, figsize=(9, 2.6 * n_ax + 0.6), sharex=True, squeeze=False)
    axes = axes[:, 0]
    for k, name in enumerate(names):
        ax = axes[k] if panels else axes[0]
        if lob is not None:
            if exp is not None and name == "sensor2":
                b = exp["sensor2_band"]
                ax.fill_between(b["t"], b["lo"], b["hi"], color="0.85", label="experiment 2.5-97.5 %")
            if exp is not None and name in exp:
                ax.plot(exp[name]["t"], exp[name]["p"], "k-", lw=0.6, label="experiment, run 5")
            ax.plot(tt, pp[:, k], "-", color="C3", alpha=0.25, lw=0.5)
            ax.plot(tt, traces.smooth(tt, pp[:, k], SMOOTH), "-", color="C3" if panels else f"C{k}", lw=1,
                    label=f"{name} (smoothed {SMOOTH} t*)")
            ax.set_ylim(-0.2, 3.0)
        else:
            ax.plot(tt, pp[:, k], "-", color="C0" if panels else f"C{k}", lw=0.8, label=name)
        if panels:
            ax.set_ylabel(f"{name} {unit}")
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


def _pick(n, k=6):
    return sorted(set(np.round(np.linspace(0, n - 1, min(k, n))).astype(int).tolist()))


def plot_snapshots(run: dict, path: str) -> str | None:
    """Write the snapshot grid to ``path``; returns it, or None if the run has no snapshots."""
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
    scale, unit = (lob[1], "p*") if lob else (1.0, "p (Pa)")
    views = []
    for s in chosen:
        x, p, kind = s["x"], np.asarray(s["p"], float) / scale, s["kind"]
        sel = np.ones(len(x), bool) if dim < 3 else np.abs(x[:, 2] - zmid) < half
        views.append((s["t"], x[sel], p[sel], kind[sel]))
    allx = np.concatenate([v[1][:, :2] for v in views if len(v[1])] or [np.zeros((1, 2))])
    lo, hi = allx.min(0), allx.max(0)
    span = np.maximum(hi - lo, 1e-9)
    lo, hi = lo - 0.02 * span, hi + 0.02 * span
    fluid_p = np.concatenate([v[2][v[3] == 0] for v in views] + [np.zeros(1)])
    vmax = 1.2 if lob else max(float(np.percentile(fluid_p, 99)), 1e-12)
    k = len(views)
    ncol = min(3, k)
    nrow = math.ceil(k / ncol)
    aspect = span[1] / span[0]
    w = 4.6
    plt = _plt()
    fig, axes = plt.subplots(nrow, ncol, figsize=(w * ncol + 1.2, max(1.5, w * aspect) * nrow + 0.8), squeeze=False,
                             layout="constrained")
    pts_per_m = 72.0 * w * 0.8 / (hi[0] - lo[0])
    size = float(np.clip((0.9 * (dx if dx > 0 else span[0] / 100) * pts_per_m) ** 2, 0.05, 30.0))
    T = lob[0] if lob else None
    sc = None
    for ax, (t, x, p, kind) in zip(axes.ravel(), views):
        wall, fluid = kind != 0, kind == 0
        ax.scatter(x[wall, 0], x[wall, 1], s=size, c="0.6", linewidths=0, marker="s")
        sc = ax.scatter(x[fluid, 0], x[fluid, 1], s=size, c=p[fluid], cmap="jet", vmin=0.0, vmax=vmax, linewidths=0)
        ax.set_title(f"t = {t:.4g} s" + (f"  (t* = {t / T:.2f})" if T else "") + ("  z-slice" if dim == 3 else ""),
                     fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.tick_params(labelsize=7)
    for ax in axes.ravel()[k:]:
        ax.set_visible(False)
    fig.colorbar(sc, ax=axes.ravel().tolist(), label=unit, shrink=0.9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(run_dir: str, data_dir: str | None = None, out_dir: str | None = None) -> tuple[list, list]:
    """Write sensors.png and snapshots.png for the run in ``run_dir`` (into ``out_dir``, default the run
    directory). Returns (paths written, notes)."""
    run = read_run(run_dir)
    base = run_dir if os.path.isdir(run_dir) else os.path.dirname(run_dir)
    out_dir = out_dir or base
    os.makedirs(out_dir, exist_ok=True)
    notes = []
    written = []
    for name, fn in (("sensors.png", lambda q: plot_sensors(run, q, data_dir, notes)),
                     ("snapshots.png", lambda q: plot_snapshots(run, q))):
        q = fn(os.path.join(out_dir, name))
        if q:
            written.append(q)
        else:
            notes.append(f"nothing to plot: {name} not written (the run has no {name[:-5]})")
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
        ax.set_ylabel(f"{name}  p / P")
        ax.legend(fontsize=7, loc="upper left")
    axes[-2].set_xlabel("t / T")
    ax = axes[-1]
    ax.semilogy(np.arange(len(history.loss)), history.loss, "o-", ms=3)
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
