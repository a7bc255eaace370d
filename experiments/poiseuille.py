"""Plane Poiseuille flow (periodic along x, no-slip walls) against its exact solution, by wall offset
and resolution.

    python experiments/poiseuille.py                        # n = 20, 40 across; offsets 0 and 0.3 dx
    python experiments/poiseuille.py --n 40 --offsets 0.3 --boundaries mvmrg pseudo_neumann

For each case: the start-up at t = 0.1 s against the series solution, and at t = 1 s (the slowest
mode has decayed to 5e-5) the centreline speed and the profile's RMS error against the parabola,
both over the steady centreline speed U; the mean error of the first two layers at each wall (for an
offset below 0.5 the bottom wall's first wall layer lies (0.5 + offset) dx inside it, the top wall's
(0.5 - offset) dx); the wall time (without compilation). Morris et al. (1997)'s case: H = 1 mm, nu = 1e-6 m^2/s,
U = 1.25e-5 m/s.

Writes results/poiseuille/{poiseuille.md, poiseuille.json}; docs/results.md holds the last table.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import jisph
from jisph import exact


def _errors(scene, state):
    H, U = scene.info["width"], scene.info["speed"]
    y, u = np.asarray(state.x)[:, 1], np.asarray(state.u)[:, 0]
    ue = exact.poiseuille(y, float(state.t), H, scene.info["force"], scene.info["nu"])
    layer = np.round(y / scene.dx - 0.5).astype(int)
    n = int(round(H / scene.dx))
    centre = np.abs(y - H / 2) < 0.6 * scene.dx
    wall = lambda ks: float(np.mean([(u[layer == k].mean() - ue[layer == k].mean()) / U for k in ks]))
    return dict(rms=float(np.sqrt(np.mean((u - ue) ** 2)) / U), centre=float((u[centre].mean() - ue[centre].mean()) / U),
                bottom=wall((0, 1)), top=wall((n - 2, n - 1)))


def run(n, offset, boundary, config=None, h_over_dx=None):
    """One channel to t = 1 s: the errors at t = 0.1 s and 1 s, the wall time without compilation.
    ``config``: Config overrides ({"kernel": ...}); ``h_over_dx``: the smoothing length's."""
    scene = jisph.scenes.poiseuille(n=n, offset=offset)
    prm = jisph.default_params(scene, boundary=boundary, **({"h_over_dx": h_over_dx} if h_over_dx else {}))
    config = jisph.Config(ppe={"preconditioner": "jacobi"}, boundary=boundary).updated(config or {})
    solver = jisph.make_solver(scene, config, prm)
    state = solver.init(prm)
    n1 = int(round(0.1 / solver.dt))
    n2 = int(round(1.0 / solver.dt)) - n1
    c1 = min(n1, 500)
    t0 = time.perf_counter()
    state, h1 = jisph.simulate(solver, state, prm, n1, chunk=c1)
    early = _errors(scene, state)
    state, h2 = jisph.simulate(solver, state, prm, n2, chunk=500)
    compile_s = h1.compile_time + h2.compile_time
    wall = time.perf_counter() - t0 - compile_s
    late = _errors(scene, state)
    cg = float(np.mean(np.concatenate([h1.array("cg_iterations"), h2.array("cg_iterations")])))
    return dict(n=n, dx=scene.dx / scene.info["width"], offset=offset, boundary=boundary, steps=int(state.step),
                wall_s=wall, compile_s=compile_s, cg=cg, start_rms=early["rms"], **late)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, nargs="+", default=[20, 40])
    ap.add_argument("--offsets", type=float, nargs="+", default=[0.0, 0.3])
    ap.add_argument("--boundaries", nargs="+", default=["mvmrg"])
    ap.add_argument("--out", default="results/poiseuille")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    head = ("| treatment | n | offset (dx) | steps | wall s | start-up RMS, t 0.1 s | centreline, t 1 s | RMS, t 1 s | "
            "bottom layers | top layers |")
    lines = [head, "|---|---|---|---|---|---|---|---|---|---|"]
    print(head, flush=True)
    rows = []
    for b in a.boundaries:
        for off in a.offsets:
            for n in a.n:
                r = run(n, off, b)
                rows.append(r)
                line = (f"| {b} | {n} | {off:g} | {r['steps']} | {r['wall_s']:.0f} | {100 * r['start_rms']:.2f} % | "
                        f"{100 * r['centre']:+.2f} % | {100 * r['rms']:.2f} % | {100 * r['bottom']:+.2f} % | "
                        f"{100 * r['top']:+.2f} % |")
                lines.append(line)
                print(line, flush=True)
    with open(os.path.join(a.out, "poiseuille.md"), "w") as f:
        f.write("Poiseuille flow (errors over the steady centreline speed U)\n\n" + "\n".join(lines) + "\n")
    with open(os.path.join(a.out, "poiseuille.json"), "w") as f:
        json.dump(rows, f, indent=1)
    print("wrote", a.out)


if __name__ == "__main__":
    main()
