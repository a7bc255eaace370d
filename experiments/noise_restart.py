"""The Lobovský sensors' noise under one knob at a time, from one shared state after the first impact.

    python experiments/noise_restart.py                         # the knobs of docs/history.md's table
    python experiments/noise_restart.py --where                 # where the pressure rings after t* 3
    python experiments/noise_restart.py --base wall_friction=false shifting=0.1 --base-params relaxation_time=0.01 \
        --variants relaxation_time=0.03 relaxation_time=0.005 shifting=0.2   # from the former defaults

Runs the 2-D H = 300 mm dam break (dx 5 mm, gate 4.53 m/s, experiments/lobovsky.py's settings, each
changed by --base / --base-params) to t* START, then continues that one state to t* END once per
variant, each variant changing one scene argument or parameter. For each variant it prints the
noise metric of experiments/lobovsky.py (RMS of the raw trace minus its 0.05-t* moving average) of
the four sensors over t* SETTLE..END, leaving out the first 0.4 t* after the switch, in which the
particle arrangement of the base run adapts to the new setting (a tenfold higher reading there).
One run of the full case takes 3-4 minutes; a variant here about one. Chaotic flow: compare
variants within one call, and confirm a choice with full runs (``lobovsky.py --realisations``).

``--where`` instead steps the base state on for 0.3 t* and prints where the pressure rings: each
fluid particle's pressure minus its 31-step moving average, RMS over those steps, as the median in
regions of the tank and for the ten ringiest particles (position at mid-window, speed).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import jisph  # noqa: E402
from jisph import traces  # noqa: E402
from lobovsky import NOISE, RELAXATION_TIME, SHIFTING, SOUND_SPEED, WALL_FRICTION, parse  # noqa: E402

START, SETTLE, END = 3.0, 3.5, 4.5  # t*
VARIANTS = ("relaxation_time=0.03", "relaxation_time=0.01", "relaxation_time=0.005", "relaxation_time=0.0015",
            "shifting=0.1", "shifting=0.3", "sound_speed=30", "sound_speed=inf")


def build(dx, scene_kw, params_kw, config_kw=None):
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=dx, water_height=0.3, gate_speed=4.53, **scene_kw)
    params = jisph.default_params(scene, **params_kw)
    config = jisph.Config(h_over_dx_max=1.4).updated(config_kw or {})
    return scene, params, jisph.make_solver(scene, config, params)


def where(solver, state, params, T, P, span=0.3, k=15):
    """Per-particle RMS of the pressure minus its (2k+1)-step moving average over ``span`` t*."""
    import jax
    step = jax.jit(solver.step)
    xs, us, ps = [], [], []
    for _ in range(int(span * T / solver.dt)):
        state, _ = step(state, params)
        xs.append(np.asarray(state.x)), us.append(np.asarray(state.u)), ps.append(np.asarray(state.p) / P)
    p, t = np.array(ps), np.arange(len(ps), dtype=float)  # t in steps: a window of 2k + 1 samples
    rms = np.sqrt(np.mean((p - np.stack([traces.smooth(t, q, 2 * k) for q in p.T], 1)) ** 2, 0))
    x, u = xs[len(xs) // 2], us[len(us) // 2]
    print(f"pressure minus its {2 * k + 1}-step moving average, RMS over t* {float(state.t) / T - span:.2f}-{float(state.t) / T:.2f} (p*):")
    for (x0, x1) in ((0.0, 0.8), (0.8, 1.45), (1.45, 1.61)):
        for (y0, y1) in ((0.0, 0.05), (0.05, 0.15), (0.15, 0.6)):
            m = (x[:, 0] >= x0) & (x[:, 0] < x1) & (x[:, 1] >= y0) & (x[:, 1] < y1)
            if m.any():
                print(f"  x {x0:.2f}-{x1:.2f} m, y {y0:.2f}-{y1:.2f} m: {m.sum():5d} particles, median {np.median(rms[m]):.3f}, "
                      f"90th percentile {np.percentile(rms[m], 90):.3f}")
    for i in np.argsort(rms)[::-1][:10]:
        print(f"  particle {i}: {rms[i]:.3f} at ({x[i, 0]:.3f}, {x[i, 1]:.3f}) m, {np.linalg.norm(u[i]):.2f} m/s")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dx", type=float, default=0.005)
    ap.add_argument("--base", nargs="*", default=[], metavar="KEY=VALUE", help="scene arguments of the base run")
    ap.add_argument("--base-params", nargs="*", default=[], metavar="KEY=VALUE", help="parameters of the base run")
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), metavar="KEY=VALUE",
                    help="one change each: a scene argument (shifting, wall_friction, ...), a parameter "
                         "(relaxation_time, sound_speed, h_over_dx, marker_scale) or config.KEY (config.ppe.tol=1e-7)")
    ap.add_argument("--where", action="store_true", help="where the base run's pressure rings after t* START (no variants)")
    a = ap.parse_args(argv)
    scene_kw = {"shifting": SHIFTING, "wall_friction": WALL_FRICTION, **parse(a.base)}
    params_kw = {"sound_speed": SOUND_SPEED, "relaxation_time": RELAXATION_TIME, **parse(a.base_params)}
    jisph.enable_compilation_cache()
    scene, params, solver = build(a.dx, scene_kw, params_kw)
    T, P, chunk = scene.info["time_scale"], scene.rho0 * 9.81 * 0.3, 100
    t0 = time.perf_counter()
    state, _ = jisph.simulate(solver, solver.init(params), params, int(math.ceil(START * T / solver.dt / chunk)) * chunk, chunk=chunk)
    print(f"base {scene_kw} {params_kw}: t* {float(state.t) / T:.2f} in {time.perf_counter() - t0:.0f} s", flush=True)
    if a.where:
        where(solver, state, params, T, P)
        return
    n = int(math.ceil((END - float(state.t) / T) * T / solver.dt / chunk)) * chunk
    print(f"{'variant':28s} noise over t* {SETTLE}-{END}, sensors 1-4 (p*)")
    for v in ["base"] + a.variants:
        s_kw, p_kw, c_kw = dict(scene_kw), dict(params_kw), {}
        if v != "base":
            (k, val), = parse([v]).items()
            if k.startswith("config."):
                c_kw[k[len("config."):]] = val
            else:
                (p_kw if k in ("relaxation_time", "sound_speed", "h_over_dx", "marker_scale") else s_kw)[k] = val
        _, prm, sv = build(a.dx, s_kw, p_kw, c_kw)
        t0 = time.perf_counter()
        _, hist = jisph.simulate(sv, sv.reallocate(state, prm, extra_capacity=16), prm, n, chunk=chunk)
        t, p = hist.array("t") / T, hist.array("sensors") / P
        noise = [traces.noise(t, p[:, k], NOISE[0], (SETTLE, END)) for k in range(p.shape[1])]
        print(f"{v:28s} " + " / ".join(f"{x:.3f}" for x in noise) + f"   ({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
