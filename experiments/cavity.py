"""The lid-driven cavity at Re = 100 against Ghia, Ghia & Shin (1982): centreline velocities.

    python experiments/cavity.py                  # 100 x 100 particles to t = 15 L/U
    python experiments/cavity.py --n 50 --end 10

The run's velocities on the vertical (u) and horizontal (v) centrelines, at Ghia et al.'s points
(``jisph.exact.ghia_re100``, the wall points left out), as the kernel-weighted (Shepard) mean of the
particles within the support around each point; their largest and RMS differences from Ghia's over
U, at the end and one time unit before (how steady the run is); the wall time without compilation. Writes
results/cavity/{cavity.md, cavity.json, cavity.png}; docs/results.md holds the last table.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import jisph
from jisph import exact
from jisph.kernels import get_kernel


def centrelines(x, u, h, kernel, length):
    """Shepard means of u on the centrelines at Ghia's points: (y, u_x at x = L/2), (x, u_y at y = L/2)."""
    (yg, _), (xg, _) = exact.ghia_re100()
    yg, xg = yg[1:-1] * length, xg[1:-1] * length  # the wall points are the boundary condition

    def at(points, comp):
        d = np.linalg.norm(points[:, None, :] - x[None, :, :], axis=-1)
        w = np.asarray(kernel.w(d, h))
        return (w @ u[:, comp]) / np.maximum(w.sum(1), 1e-30)

    pu = np.stack([np.full_like(yg, 0.5 * length), yg], -1)
    pv = np.stack([xg, np.full_like(xg, 0.5 * length)], -1)
    return at(pu, 0), at(pv, 1)


def errors(x, u, h, kernel, length, speed):
    (_, ug), (_, vg) = exact.ghia_re100()
    us, vs = centrelines(x, u, h, kernel, length)
    e = np.concatenate([us / speed - ug[1:-1], vs / speed - vg[1:-1]])
    return float(np.max(np.abs(e))), float(np.sqrt(np.mean(e**2))), us / speed, vs / speed


def run(n, end, relaxation_time=0.1, config=None, h_over_dx=None, shifting=0.5, boundary="mvmrg"):
    """One cavity from rest to ``end`` (L/U): its centreline errors at the end and one time unit
    before, the wall time without compilation. ``config``: Config overrides ({"kernel": ...})."""
    sc = jisph.scenes.lid_driven_cavity(n=n, shifting=shifting)
    prm = jisph.default_params(sc, relaxation_time=relaxation_time, boundary=boundary,
                               **({"h_over_dx": h_over_dx} if h_over_dx else {}))
    solver = jisph.make_solver(sc, jisph.Config(boundary=boundary).updated(config or {}), prm)
    h = float(prm.h_over_dx) * sc.dx
    kernel = get_kernel(solver.config.kernel, 2)
    L, U = sc.info["length"], sc.info["speed"]
    state = solver.init(prm)
    n_before = int(round((end - 1.0) / solver.dt))
    n_after = int(round(end / solver.dt)) - n_before
    t0 = time.perf_counter()
    state, h1 = jisph.simulate(solver, state, prm, n_before, chunk=500)
    before = errors(np.asarray(state.x), np.asarray(state.u), h, kernel, L, U)
    state, h2 = jisph.simulate(solver, state, prm, n_after, chunk=500)
    compile_s = h1.compile_time + h2.compile_time
    wall = time.perf_counter() - t0 - compile_s
    e_max, e_rms, us, vs = errors(np.asarray(state.x), np.asarray(state.u), h, kernel, L, U)
    cg = float(np.mean(np.concatenate([h1.array("cg_iterations"), h2.array("cg_iterations")])))
    return dict(n=n, dx=1.0 / n, end=end, steps=int(state.step), wall_s=wall, compile_s=compile_s, max=e_max,
                rms=e_rms, max_before=before[0], cg=cg, u=us.tolist(), v=vs.tolist())


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--end", type=float, default=15.0)
    ap.add_argument("--relaxation-time", type=float, default=0.1)
    ap.add_argument("--out", default="results/cavity")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    jisph.enable_compilation_cache()
    r = run(a.n, a.end, a.relaxation_time)
    us, vs = np.array(r["u"]), np.array(r["v"])
    line = (f"| {a.n} | {a.end:g} | {r['steps']} | {r['wall_s']:.0f} | {r['max']:.4f} | {r['rms']:.4f} | "
            f"{r['max_before']:.4f} | {r['cg']:.1f} |")
    head = ("| n | t (L/U) | steps | wall s | largest difference / U | RMS / U | largest, 1 L/U before | CG it |\n"
            "|---|---|---|---|---|---|---|---|")
    print(head)
    print(line)
    with open(os.path.join(a.out, "cavity.md"), "w") as f:
        f.write(f"Lid-driven cavity, Re 100, against Ghia et al. (1982)\n\n{head}\n{line}\n")
    (yg, ug), (xg, vg) = exact.ghia_re100()
    with open(os.path.join(a.out, "cavity.json"), "w") as f:
        json.dump(dict(r, y=yg[1:-1].tolist(), x=xg[1:-1].tolist()), f, indent=1)
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(9, 4))
    ax[0].plot(ug, yg, "ks", label="Ghia et al. 1982")
    ax[0].plot(us, yg[1:-1], "o-", label=f"jisph {a.n}x{a.n}")
    ax[0].set_xlabel("u / U at x = L/2")
    ax[0].set_ylabel("y / L")
    ax[0].legend()
    ax[1].plot(xg, vg, "ks")
    ax[1].plot(xg[1:-1], vs, "o-")
    ax[1].set_xlabel("x / L")
    ax[1].set_ylabel("v / U at y = L/2")
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "cavity.png"), dpi=120)
    print("wrote", a.out)


if __name__ == "__main__":
    main()
