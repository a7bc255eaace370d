"""Throughput of the step against particle count, and the step's floor, measured in one process.

    python experiments/benchmark.py            # quick: 2-D dam break 3k-18k particles, 3-D tank 2 sizes
    python experiments/benchmark.py --full     # 2-D up to 192k particles, 3-D up to 57k (about 22 min on 2 cores)
    python experiments/benchmark.py --dx2 0.0035 --dx3 --jacobi   # one size, with the Jacobi solve beside it
    python experiments/benchmark.py --neighbours   # the own neighbour search against jax-md's, rebuild times
    python experiments/benchmark.py --scenes --steps 10   # cost per fluid particle: gates, at rest, 2-D / 3-D

For each case (the 2-D Lobovsky H = 300 mm dam break with its gate, and the 3-D still tank) and each
dx it builds the solver, runs a warm-up chunk (compilation plus ``--warm`` steps), then times one
chunk of ``--steps`` steps and reports: time per step, particle-steps per second (fluid + wall
particles), pair interactions per second (fluid rows x neighbours inside the kernel support 2h),
CG iterations per step, and the floor of one step, measured on the same state in the same process:
one neighbour-list rebuild (forced, although the step rebuilds only when a point moved half the
skin) plus k sparse mat-vecs of the pressure operator's shape (the fluid rows' neighbour table,
gather-multiply-sum), k = the mean CG iterations of the timed chunk. The ratio step / floor says
how much the step does beyond the unavoidable sweep-and-solve. The breakdown columns time the same
chunk again with the solve cut to one CG iteration (``step_1cg``: everything but the solve's
iterations; ``step_1cg / floor`` says what the step's other work alone costs against the floor) and,
with ``--jacobi``, with the Jacobi preconditioner instead of multigrid (``step_jacobi``; its CG
iterations, and its own floor: the same rebuild plus as many mat-vecs as the Jacobi solve's
iterations, timed on the same state). The two ratios say what the floor measures: one mat-vec per CG
iteration is the whole of a Jacobi iteration's cost, not of a multigrid-preconditioned one's, which
costs several mat-vecs and takes many fewer iterations. For the dam break the simulated seconds per
wall second and the projected wall time to t* = 7 follow from the time per step.

Writes results/benchmark/{benchmark.csv, benchmark.md, benchmark.png}. Timings depend on the
machine and on what else runs; the ratios in one run are the comparable numbers.

``--neighbours``: a forced rebuild of the neighbour list by each backend (``Config.neighbors``: the own
search, ``jisph.neighbors``, and jax-md's, ``jisph.neighbors_jax_md``) on the same state, best of 5:
the 2-D dam break and the 3-D tank at the sizes given (after the warm-up steps) and the periodic
Taylor-Green box (n = 100, 3-D n = 24). Writes results/benchmark/neighbours.md.

``--scenes``: the step's cost per fluid particle in scenes that differ in what moves and how much
wall they carry, on the same machine in one run: the 2-D dam break at dx 5 mm (gate), the seed
paper's 3-D H = 600 mm dam break at dx 20 mm with its gate and without, and the bunny at dx 20 mm
with its gates and at rest (scenes/bunny_3d.toml, ``at_rest``), each with its scene's defaults. Each
after ``--warm`` steps, one chunk of ``--steps`` timed, the scenes in turn three times, best of 3;
prints ms per step and us per fluid particle-step, and the ratios gated / ungated, at rest / gated
(per fluid particle) and 3-D / 2-D. Writes results/benchmark/scenes.md.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import jisph
from jisph import operators as ops
from jisph.run import extra_slots, make_chunk

QUICK_2D = (0.01, 0.005, 0.0035)
FULL_2D = (0.01, 0.005, 0.0035, 0.0025, 0.0015, 0.0011, 0.001)
QUICK_3D = (0.04, 0.02)
FULL_3D = (0.04, 0.02, 0.0133, 0.01, 0.008)


def _timed(fn, *args, repeat=3):
    jax.block_until_ready(fn(*args))  # compile
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def _warm_state(solver, params, n_warm):
    state = solver.init(params)
    run = make_chunk(solver.step, n_warm)
    tries = 0
    while True:
        new, diag = run(state, params)
        if not bool(np.any(np.asarray(diag.overflow))):
            return jax.block_until_ready(new)
        tries += 1
        state = solver.reallocate(state, params, extra_slots(state, tries))  # as jisph.simulate does


def _time_chunk(solver, params, state, n_steps):
    """Wall time per step of one compiled chunk from ``state`` (compiled first, best of 3: on this
    2-core machine the same chunk reads up to 1.3x slower from one run to the next) and its mean CG
    iterations."""
    run = make_chunk(solver.step, n_steps)
    _, diag = jax.block_until_ready(run(state, params))
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        _, diag = jax.block_until_ready(run(state, params))
        best = min(best, time.perf_counter() - t0)
    return best / n_steps, float(np.mean(np.asarray(diag.cg_iterations)))


def floor_of_step(solver, params, state, k_iterations):
    """(neighbour rebuild s, k mat-vecs s, pairs in the kernel support, timer) on this state; ``timer(k)``
    times k mat-vecs of the same operator (for another solve's iteration count)."""
    x_w, _, _ = solver.wall_state(state.t)
    pts = jnp.concatenate([state.x, x_w.astype(state.x.dtype)])
    nbrs = state.nbrs
    search = solver.neighbor_search
    rebuild = jax.jit(lambda p, nb: search.rebuild(p, nb).idx)  # the step rebuilds only after skin/2 of motion
    t_nb = _timed(rebuild, pts, nbrs)

    n_f = state.x.shape[0]
    idx = nbrs.idx[:n_f]
    idx_f = jnp.where(idx < n_f, idx, n_f)  # the pressure operator couples fluid rows
    h = float(params.h_over_dx) * solver.scene.dx
    r = jnp.linalg.norm(pts[:, None, :][:n_f] - ops.gather(pts, idx), axis=-1)
    in_support = (idx < pts.shape[0]) & (r < 2.0 * h)
    a = jnp.where(in_support & (idx < n_f), 1.0 / (1.0 + r), 0.0).astype(state.x.dtype)
    diag = jnp.sum(a, axis=1) + 1.0

    @jax.jit
    def k_matvecs(v, k):
        def body(_, v):
            w = diag * v - ops.row_sum(a * ops.gather(v, idx_f))  # as the step's mat-vec sums
            return w / jnp.max(jnp.abs(w))
        return jax.lax.fori_loop(0, k, body, v)

    def timer(k_iter):
        return _timed(k_matvecs, jnp.ones(n_f, state.x.dtype), max(1, int(round(k_iter))))

    return t_nb, timer(k_iterations), int(jnp.sum(in_support)), timer


def bench(scene, config, n_warm, n_steps, breakdown=True, jacobi=False):
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, config, params)
    t_build = time.perf_counter()
    state = _warm_state(solver, params, n_warm)
    t_build = time.perf_counter() - t_build
    t_step, cg = _time_chunk(solver, params, state, n_steps)
    t_nb, t_k, pairs, matvecs = floor_of_step(solver, params, state, cg)
    n_total = scene.n_fluid + len(solver.walls.x)
    row = dict(case=scene.name, dim=scene.dim, dx=scene.dx, n_fluid=scene.n_fluid, n_total=n_total,
               dt=solver.dt, warmup_s=t_build, step_ms=1e3 * t_step, cg_per_step=cg,
               particle_steps_per_s=n_total / t_step, pairs=pairs, pair_interactions_per_s=pairs / t_step,
               floor_ms=1e3 * (t_nb + t_k), neighbour_rebuild_ms=1e3 * t_nb, k_matvec_ms=1e3 * t_k,
               step_over_floor=t_step / (t_nb + t_k), row_slots=int(state.nbrs.idx.shape[1]),
               listed_per_row=float(jnp.mean(jnp.sum(state.nbrs.idx[:scene.n_fluid] < n_total, axis=1))))
    if breakdown:
        one, _ = _time_chunk(jisph.make_solver(scene, config.replace(ppe=dataclasses.replace(config.ppe, maxiter=1)), params), params, state, n_steps)
        row.update(step_1cg_ms=1e3 * one, step_1cg_over_floor=one / (t_nb + t_k))
    if jacobi:
        jac, cg_j = _time_chunk(jisph.make_solver(scene, config.replace(ppe=dataclasses.replace(config.ppe, preconditioner="jacobi")), params), params,
                                state, n_steps)
        floor_j = t_nb + matvecs(cg_j)
        row.update(step_jacobi_ms=1e3 * jac, cg_per_step_jacobi=cg_j, floor_jacobi_ms=1e3 * floor_j,
                   step_over_floor_jacobi=jac / floor_j)
    if "time_scale" in scene.info and scene.name.startswith("lobovsky"):
        row["sim_s_per_wall_s"] = solver.dt / t_step
        T = scene.info["time_scale"]
        row["projected_wall_s_to_tstar7"] = math.ceil(7 * T / solver.dt) * t_step
    return row


def neighbour_backends(cases, n_warm, out):
    """Forced rebuild times of both backends on the same states; one line per state."""
    lines = ["| case | N points | own ms | jax-md ms | jax-md / own |", "|---|---|---|---|---|"]
    for name, scene, extra in cases:
        times = []
        for nb in ("own", "jax_md"):
            config = jisph.Config(h_over_dx_max=1.4, neighbors=nb, **extra)
            params = jisph.default_params(scene)
            solver = jisph.make_solver(scene, config, params)
            state = _warm_state(solver, params, n_warm)
            x_w, _, _ = solver.wall_state(state.t)
            pts = jnp.concatenate([state.x, x_w.astype(state.x.dtype)])
            rebuild = jax.jit(lambda p, nb, s=solver.neighbor_search: s.rebuild(p, nb).idx)
            times.append(_timed(rebuild, pts, state.nbrs, repeat=5))
        line = (f"| {name} | {len(pts)} | {1e3 * times[0]:.2f} | {1e3 * times[1]:.2f} | {times[1] / times[0]:.1f} |")
        lines.append(line)
        print(line, flush=True)
    with open(os.path.join(out, "neighbours.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {out}/neighbours.md")


def scene_costs(warm, steps, out):
    """--scenes: one line per scene and the ratios between them (see the module's docstring)."""
    from jisph.scenefile import build, load_scene_file

    bunny = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "scenes", "bunny_3d.toml")
    lob = jisph.scenes.lobovsky_dam_break
    cases = [("dam break 2-D dx 5 mm, gate", lambda: lob(dim=2, dx=0.005, water_height=0.3)),
             ("dam break 3-D H 600 mm dx 20 mm, gate", lambda: lob(dim=3, dx=0.02, water_height=0.6)),
             ("dam break 3-D H 600 mm dx 20 mm, no gate", lambda: lob(dim=3, dx=0.02, water_height=0.6, gate_speed=None)),
             ("bunny dx 20 mm, gates", lambda: load_scene_file(bunny)),
             ("bunny dx 20 mm, at rest", lambda: load_scene_file(bunny, ["parameters.at_rest=true"]))]
    built = {}
    for name, make in cases:
        made = make()
        if hasattr(made, "scene"):  # a scene file's spec
            solver, params = build(made)
            scene = made.scene
        else:
            scene = made
            params = jisph.default_params(scene)
            solver = jisph.make_solver(scene, jisph.Config(h_over_dx_max=1.4), params)
        state = solver.init(params)
        state, _ = jisph.simulate(solver, state, params, warm, chunk=warm)
        run = make_chunk(solver.step, steps)
        jax.block_until_ready(run(state, params))
        built[name] = (scene, solver, params, state, run)
    # round robin, best of 3 each: the machine's drift falls on every scene alike
    best, cg = {name: math.inf for name in built}, {}
    for _ in range(3):
        for name, (scene, solver, params, state, run) in built.items():
            t0 = time.perf_counter()
            _, diag = jax.block_until_ready(run(state, params))
            best[name] = min(best[name], (time.perf_counter() - t0) / steps)
            cg[name] = float(np.mean(np.asarray(diag.cg_iterations)))
    head = "| scene | fluid | wall | ms / step | us / fluid particle-step | CG it / step |"
    lines, cost = [head, "|---|---|---|---|---|---|"], {}
    print(head, flush=True)
    for name, (scene, solver, params, state, run) in built.items():
        cost[name] = best[name] / scene.n_fluid
        line = (f"| {name} | {scene.n_fluid} | {len(solver.walls.x)} | {1e3 * best[name]:.1f} | {1e6 * cost[name]:.1f} | "
                f"{cg[name]:.1f} |")
        lines.append(line)
        print(line, flush=True)
    c = list(cost.values())
    lines += ["", f"3-D gate / no gate: {c[1] / c[2]:.2f} per step; bunny at rest / gates per fluid particle: "
                  f"{c[4] / c[3]:.2f}; 3-D (no gate) / 2-D per fluid particle-step: {c[2] / c[0]:.1f}"]
    print(lines[-1])
    with open(os.path.join(out, "scenes.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {out}/scenes.md")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", action="store_true", help="2-D up to 192k particles, 3-D up to 57k")
    ap.add_argument("--dx2", type=float, nargs="*", default=None, metavar="DX",
                    help="the 2-D dam break's spacings in m instead of the quick or full list (none: skip the case)")
    ap.add_argument("--dx3", type=float, nargs="*", default=None, metavar="DX", help="the same for the 3-D tank")
    ap.add_argument("--warm", type=int, default=20, help="steps run before timing (after compilation)")
    ap.add_argument("--steps", type=int, default=20, help="steps in the timed chunk")
    ap.add_argument("--no-breakdown", action="store_true", help="skip the 1-CG-iteration timing")
    ap.add_argument("--jacobi", action="store_true", help="also time the Jacobi preconditioner (slow at large N)")
    ap.add_argument("--config", nargs="*", default=[], metavar="KEY=VALUE",
                    help="jisph.Config fields and dotted options, e.g. neighbor_capacity=1.3 ppe.tol=1e-4 (values read as TOML)")
    ap.add_argument("--neighbours", action="store_true", help="time the own and jax-md's neighbour rebuilds")
    ap.add_argument("--scenes", action="store_true", help="the step's cost per fluid particle in five scenes")
    ap.add_argument("--out", default="results/benchmark")
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    if a.scenes:
        return scene_costs(a.warm, a.steps, a.out)
    if a.neighbours:
        jacobi = {"ppe": {"preconditioner": "jacobi"}}
        cases = [(f"dam break 2-D dx {dx * 1e3:g} mm", jisph.scenes.lobovsky_dam_break(dim=2, dx=dx, water_height=0.3), {})
                 for dx in (a.dx2 if a.dx2 is not None else [0.01, 0.005])]
        cases += [(f"tank 3-D dx {dx * 1e3:g} mm", jisph.scenes.hydrostatic_tank(dim=3, dx=dx, depth=0.2, width=0.4,
                                                                                    breadth=0.2), {})
                  for dx in (a.dx3 if a.dx3 is not None else [0.02])]
        cases += [("Taylor-Green 2-D n 100 (periodic)", jisph.scenes.taylor_green(n=100), jacobi),
                  ("Taylor-Green 3-D n 24 (periodic)", jisph.scenes.taylor_green(dim=3, n=24), jacobi)]
        return neighbour_backends(cases, a.warm, a.out)
    # the dam break as experiments/lobovsky.py runs it (neighbour cutoff for h/dx <= 1.4)
    import tomllib

    config = jisph.Config(h_over_dx_max=1.4).updated(
        {k: tomllib.loads(f"v = {v}")["v"] for k, v in (kv.split("=", 1) for kv in a.config)})
    rows = []
    dx2 = a.dx2 if a.dx2 is not None else (FULL_2D if a.full else QUICK_2D)
    dx3 = a.dx3 if a.dx3 is not None else (FULL_3D if a.full else QUICK_3D)
    cases = [(lambda dx: jisph.scenes.lobovsky_dam_break(dim=2, dx=dx, water_height=0.3), dx2),
             (lambda dx: jisph.scenes.hydrostatic_tank(dim=3, dx=dx, depth=0.2, width=0.4, breadth=0.2), dx3)]
    for make, dxs in cases:
        for dx in dxs:
            row = bench(make(dx), config, a.warm, a.steps, breakdown=not a.no_breakdown, jacobi=a.jacobi)
            rows.append(row)
            print(f"{row['case']:>20s} {row['dim']}-D dx {dx * 1e3:5.2f} mm  N {row['n_total']:7d}  "
                  f"step {row['step_ms']:8.1f} ms  CG {row['cg_per_step']:5.1f}  "
                  f"{row['particle_steps_per_s']:.3g} particle-steps/s  {row['pair_interactions_per_s']:.3g} pairs/s  "
                  f"floor {row['floor_ms']:7.1f} ms (rebuild {row['neighbour_rebuild_ms']:.1f} + {row['cg_per_step']:.0f} mat-vecs "
                  f"{row['k_matvec_ms']:.1f})  step/floor {row['step_over_floor']:.2f}"
                  + (f"  1-CG step {row['step_1cg_ms']:.1f} ms ({row['step_1cg_over_floor']:.2f} floors)" if "step_1cg_ms" in row else "")
                  + (f", Jacobi {row['step_jacobi_ms']:.1f} ms ({row['cg_per_step_jacobi']:.0f} it, floor "
                     f"{row['floor_jacobi_ms']:.1f} ms, step/floor {row['step_over_floor_jacobi']:.2f})" if "step_jacobi_ms" in row else "")
                  + (f"  {row['sim_s_per_wall_s']:.2e} sim s / wall s, t* = 7 in {row['projected_wall_s_to_tstar7']:.0f} s"
                     if "sim_s_per_wall_s" in row else ""), flush=True)
    if not rows:
        raise SystemExit("no case to run: --dx2 and --dx3 both empty")
    keys = list(dict.fromkeys(list(rows[0]) + [k for r in rows for k in r]))
    with open(os.path.join(a.out, "benchmark.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    show = ["case", "dim", "dx", "n_total", "step_ms", "cg_per_step", "particle_steps_per_s", "pair_interactions_per_s",
            "floor_ms", "step_over_floor", "row_slots", "listed_per_row", "step_1cg_ms", "step_1cg_over_floor", "step_jacobi_ms",
            "cg_per_step_jacobi", "floor_jacobi_ms", "step_over_floor_jacobi", "sim_s_per_wall_s"]
    with open(os.path.join(a.out, "benchmark.md"), "w") as f:
        f.write("| " + " | ".join(show) + " |\n|" + "---|" * len(show) + "\n")
        for r in rows:
            f.write("| " + " | ".join(_fmt(r.get(k, "")) for k in show) + " |\n")
    slopes = plot(rows, os.path.join(a.out, "benchmark.png"))
    for case, s in slopes.items():
        mine = [r for r in rows if r["case"] == case]
        if len(mine) > 1:  # the pair passes run over the fluid rows: the growth in those too
            s_rows = np.polyfit(np.log([r["n_fluid"] for r in mine]), np.log([r["step_ms"] for r in mine]), 1)[0]
            print(f"{case}: time per step grows as N^{s:.2f} in all particles, as n_fluid^{s_rows:.2f} in the fluid "
                  f"rows (least squares over the sizes run)")
    print(f"wrote {a.out}/benchmark.csv, benchmark.md, benchmark.png")


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.3g}"
    return str(v)


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    slopes = {}
    for case in dict.fromkeys(r["case"] for r in rows):
        rs = [r for r in rows if r["case"] == case]
        n = np.array([r["n_total"] for r in rs], float)
        t = np.array([r["step_ms"] for r in rs])
        a1.loglog(n, t, "o-", label=f"{case} step")
        a1.loglog(n, [r["floor_ms"] for r in rs], "x--", label=f"{case} floor")
        a2.semilogx(n, [r["cg_per_step"] for r in rs], "o-", label=case)
        if len(n) > 1:
            slopes[case] = float(np.polyfit(np.log(n), np.log(t), 1)[0])
    n_all = np.array([r["n_total"] for r in rows], float)
    ref = np.array([n_all.min(), n_all.max()])
    t0 = min(r["step_ms"] for r in rows if r["n_total"] == n_all.min())
    a1.loglog(ref, t0 * ref / ref[0], "k:", lw=0.8, label="linear in N")
    a1.set_xlabel("particles (fluid + wall)")
    a1.set_ylabel("ms per step")
    a1.legend(fontsize=7)
    a2.set_xlabel("particles (fluid + wall)")
    a2.set_ylabel("CG iterations per step")
    a2.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return slopes


if __name__ == "__main__":
    main()
