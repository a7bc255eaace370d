"""The 2-D Taylor-Green vortex (periodic box, Re = 100) against its exact solution, by resolution.

    python experiments/taylor_green.py                    # n = 25, 50, 100 particles per side, to t = 1
    python experiments/taylor_green.py --n 25 50 --end 0.5
    python experiments/taylor_green.py --dim 3 --n 16 24 --out results/taylor_green_3d   # 3-D, coarse

For each n: the kinetic energy's decay rate (half the slope of ln KE) fitted over t in [0.4, 1] (after
the start-up) and over the whole run, against b = 8 pi^2 nu / L^2; the largest excess of KE over the
exact one on the way; the velocity L2 error at the end (sum |u - u_exact|^2 / sum |u_exact|^2, the
exact field at the particles' own positions); the wall time of the run (without compilation) and its
steps. The observed order of the L2 error between successive n, and one log-log figure (error
against dx and against wall time) with the fitted order on it. Time unit L / U.

One choice changed at a time (kernel, h/dx, time-step factor, CG tolerance, shifting): the accuracy-
cost sweep, ``python experiments/accuracy_cost.py --cases taylor_green``.

Writes results/taylor_green/{taylor_green.md, taylor_green.json, taylor_green.png}; docs/results.md
holds the last table.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time

import jax.numpy as jnp
import numpy as np

import jisph
from jisph import exact


def run(n, end, relaxation_time, shifting, samples=25, config=None, h_over_dx=1.3, dim=2):
    sc = jisph.scenes.taylor_green(dim=dim, n=n, shifting=shifting)
    nu = sc.info["nu"]
    prm = jisph.default_params(sc, relaxation_time=relaxation_time, h_over_dx=h_over_dx)
    config = jisph.Config(ppe={"preconditioner": "jacobi"}).updated(config or {})
    solver = jisph.make_solver(sc, config, prm)
    state = solver.init(prm)
    steps = int(round(end / solver.dt))
    chunk = max(1, steps // samples)
    ke0 = float(jnp.mean(jnp.sum(state.u**2, -1)))
    t0 = time.perf_counter()
    # simulate re-allocates the neighbour list on overflow and redoes the chunk
    state, hist = jisph.simulate(solver, state, prm, steps, chunk=chunk)
    done = int(state.step)
    t_hist = np.array([0.0] + [sn["t"] for sn in hist.snapshots])
    ke_hist = np.array([ke0] + [float(np.mean(np.sum(sn["u"] ** 2, -1))) for sn in hist.snapshots])
    cg = hist.array("cg_iterations")
    compile_s = hist.compile_time
    wall = time.perf_counter() - t0 - compile_s
    t_hist, ke_hist = np.asarray(t_hist), np.asarray(ke_hist)
    b = exact.taylor_green_decay_rate(nu=nu)
    late = t_hist >= 0.4 * t_hist[-1]
    rate_late = -0.5 * np.polyfit(t_hist[late], np.log(ke_hist[late]), 1)[0]
    rate_all = -0.5 * math.log(ke_hist[-1] / ke0) / t_hist[-1]
    excess = float(np.max(ke_hist / (ke0 * np.exp(-2 * b * t_hist))) - 1.0)
    u_ex, _ = exact.taylor_green(np.asarray(state.x), float(state.t), nu=nu)
    u = np.asarray(state.u)
    l2 = float(np.sqrt(np.sum((u - u_ex) ** 2) / np.sum(u_ex**2)))
    return dict(n=n, dx=sc.dx, steps=done, t=float(t_hist[-1]), wall_s=wall, compile_s=compile_s, exact_rate=b, rate_late=float(rate_late),
                rate_all=float(rate_all), ke_excess=excess, l2=l2, cg=float(np.mean(cg)), relaxation_time=relaxation_time,
                shifting=shifting, reallocations=hist.reallocations)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, nargs="+", default=[25, 50, 100])
    ap.add_argument("--end", type=float, default=1.0)
    ap.add_argument("--relaxation-time", type=float, default=0.1)
    ap.add_argument("--shifting", type=float, default=0.5)
    ap.add_argument("--dim", type=int, default=2, choices=(2, 3), help="3: the 2-D field in a periodic cube")
    ap.add_argument("--out", default="results/taylor_green")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    rows = []
    head = "| n | dx | steps | wall s | rate [0.4 t, t] / exact | rate [0, t] / exact | KE excess | L2 at t | CG it |"
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    print(head, flush=True)
    for n in a.n:
        r = run(n, a.end, a.relaxation_time, a.shifting, dim=a.dim)
        rows.append(r)
        line = (f"| {n} | {r['dx']:.4g} | {r['steps']} | {r['wall_s']:.0f} | {r['rate_late'] / r['exact_rate']:.4f} | "
                f"{r['rate_all'] / r['exact_rate']:.4f} | {100 * r['ke_excess']:+.1f} % | {100 * r['l2']:.2f} % | "
                f"{r['cg']:.0f} |")
        lines.append(line)
        print(line, flush=True)
    orders = []
    for r0, r1 in zip(rows, rows[1:]):
        orders.append(math.log(r0["l2"] / r1["l2"]) / math.log(r0["dx"] / r1["dx"]))
    if orders:
        lines.append("")
        lines.append("observed order of the L2 error: " + ", ".join(f"{r0['n']}->{r1['n']}: {o:.2f}"
                                                               for r0, r1, o in zip(rows, rows[1:], orders)))
        print(lines[-1])
    with open(os.path.join(a.out, "taylor_green.md"), "w") as f:
        f.write(f"Taylor-Green vortex, {a.dim}-D, Re 100, t = {a.end}, relaxation time {a.relaxation_time}, shifting "
                f"{a.shifting}\n\n" + "\n".join(lines) + "\n")
    with open(os.path.join(a.out, "taylor_green.json"), "w") as f:
        json.dump(dict(rows=rows, orders=orders), f, indent=1)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
    dx = np.array([r["dx"] for r in rows])
    l2 = np.array([r["l2"] for r in rows])
    wall = np.array([r["wall_s"] for r in rows])
    ax[0].loglog(dx, l2, "o-")
    ax[0].set_xlabel("dx / L")
    ax[0].set_ylabel("velocity L2 error at t")
    if len(rows) > 1:
        k = np.polyfit(np.log(dx), np.log(l2), 1)[0]
        ax[0].set_title(f"fitted order {k:.2f}")
    ax[1].loglog(wall, l2, "o-")
    ax[1].set_xlabel("wall time (s, this machine)")
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "taylor_green.png"), dpi=120)
    print("wrote", a.out)


if __name__ == "__main__":
    main()
