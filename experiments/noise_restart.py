"""The Lobovský sensors' noise under one knob at a time, from one shared state after the first impact.

    python experiments/noise_restart.py                         # the knobs of docs/history.md's table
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
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
import tomllib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import jisph  # noqa: E402
from jisph import traces  # noqa: E402
from lobovsky import NOISE, RELAXATION_TIME, SHIFTING, SOUND_SPEED, WALL_FRICTION  # noqa: E402

START, SETTLE, END = 3.0, 3.5, 4.5  # t*
VARIANTS = ("relaxation_time=0.03", "relaxation_time=0.01", "relaxation_time=0.005", "relaxation_time=0.0015",
            "shifting=0.1", "shifting=0.3", "sound_speed=30", "sound_speed=inf")


def build(dx, scene_kw, params_kw):
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=dx, water_height=0.3, gate_speed=4.53, **scene_kw)
    params = jisph.default_params(scene, **params_kw)
    return scene, params, jisph.make_solver(scene, jisph.Config(h_over_dx_max=1.4), params)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dx", type=float, default=0.005)
    ap.add_argument("--base", nargs="*", default=[], metavar="KEY=VALUE", help="scene arguments of the base run")
    ap.add_argument("--base-params", nargs="*", default=[], metavar="KEY=VALUE", help="parameters of the base run")
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS), metavar="KEY=VALUE",
                    help="one change each: a scene argument (shifting, wall_friction, ...) or a parameter "
                         "(relaxation_time, sound_speed, h_over_dx, marker_scale)")
    a = ap.parse_args(argv)
    parse = lambda kvs: {k: tomllib.loads(f"v = {v}")["v"] for k, v in (kv.split("=", 1) for kv in kvs)}
    scene_kw = {"shifting": SHIFTING, "wall_friction": WALL_FRICTION, **parse(a.base)}
    params_kw = {"sound_speed": SOUND_SPEED, "relaxation_time": RELAXATION_TIME, **parse(a.base_params)}
    jisph.enable_compilation_cache()
    scene, params, solver = build(a.dx, scene_kw, params_kw)
    T, P, chunk = scene.info["time_scale"], scene.rho0 * 9.81 * 0.3, 100
    t0 = time.perf_counter()
    state, _ = jisph.simulate(solver, solver.init(params), params, int(math.ceil(START * T / solver.dt / chunk)) * chunk, chunk=chunk)
    print(f"base {scene_kw} {params_kw}: t* {float(state.t) / T:.2f} in {time.perf_counter() - t0:.0f} s", flush=True)
    n = int(math.ceil((END - float(state.t) / T) * T / solver.dt / chunk)) * chunk
    print(f"{'variant':28s} noise over t* {SETTLE}-{END}, sensors 1-4 (p*)")
    for v in ["base"] + a.variants:
        s_kw, p_kw = dict(scene_kw), dict(params_kw)
        if v != "base":
            (k, val), = parse([v]).items()
            (p_kw if k in ("relaxation_time", "sound_speed", "h_over_dx", "marker_scale") else s_kw)[k] = val
        _, prm, sv = build(a.dx, s_kw, p_kw)
        t0 = time.perf_counter()
        _, hist = jisph.simulate(sv, sv.reallocate(state, prm, extra_capacity=16), prm, n, chunk=chunk)
        t, p = hist.array("t") / T, hist.array("sensors") / P
        noise = [traces.noise(t, p[:, k], NOISE[0], (SETTLE, END)) for k in range(p.shape[1])]
        print(f"{v:28s} " + " / ".join(f"{x:.3f}" for x in noise) + f"   ({time.perf_counter() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
