"""The GPU check: the seed paper's 3-D case at production resolution for a fixed number of steps, and
the 2-D benchmark sizes, in one command (docs/gpu.md).

    python experiments/gpu_check.py                 # on a GPU: 3-D H = 600 mm at dx 5 mm; 2-D dam break 10 to 1 mm
    python experiments/gpu_check.py --dx3 0.04 --dx2 0.01 --warm 2 --steps 3   # the same at a tiny size (a CPU: tests)

For each case, in turn: the scene and solver are built (walls, packed fill), one warm-up chunk of
``--warm`` steps runs (it compiles), then one chunk of ``--steps`` steps is compiled and timed (best
of ``--repeat``). The first line names jax and the devices; then one line per case: particles, build
and compile seconds, ms per step, fluid particle-steps per second, CG iterations per step, the memory
of the compiled chunk (XLA's analysis for this backend), the device's peak bytes in use so far where
the backend counts them (a GPU's; never reset, so read it on the case that ran first or largest) and
the wall time projected to the end of the case's run at that rate: t* = 3 for the 3-D H = 600 mm case
(paper Fig. 10 is t* 1.87), t* = 7 for the 2-D H = 300 mm dam break. The time step is fixed, so the
projection is steps x time per step measured on the first steps after the gate starts to lift; later
steps differ in their rebuilds and CG iterations. Each line is printed and appended to
``--out``/summary.md (and the rows to summary.json) as soon as its case finishes, so a run stopped by a
time limit keeps what it measured. A case that fails (out of memory, say) is reported on its line and
the next one runs.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time
import traceback

import jax
import numpy as np

import jisph
from jisph.run import make_chunk

GPU_3D = (0.005,)
GPU_2D = (0.01, 0.005, 0.0025, 0.0015, 0.001)
END_TSTAR = {3: 3.0, 2: 7.0}  # the projected run's end, t* = t sqrt(g / H)


def chunk_memory(compiled):
    """XLA's memory analysis of the compiled chunk for this backend (arguments + outputs + temporaries
    - aliased), in bytes."""
    m = compiled.memory_analysis()
    return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes)


def device_peak():
    """The device's peak bytes in use so far in this process where the backend keeps the count (GPUs),
    else None. It is never reset, so after the largest case it is that case's."""
    return (jax.devices()[0].memory_stats() or {}).get("peak_bytes_in_use")


def run_case(dim, dx, warm, steps, repeat):
    """One case: build, warm up, time one chunk; returns its row."""
    height = 0.6 if dim == 3 else 0.3
    t0 = time.perf_counter()
    scene = jisph.scenes.lobovsky_dam_break(dim=dim, dx=dx, water_height=height)
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(h_over_dx_max=1.4), params)
    state = solver.init(params)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, hist = jisph.simulate(solver, state, params, warm, chunk=warm, speed_limit=None)
    warm_s = time.perf_counter() - t0
    run = make_chunk(solver.step, steps)
    t0 = time.perf_counter()
    compiled = run.lower(state, params).compile()
    compile_s = hist.compile_time + time.perf_counter() - t0
    best, cg = math.inf, 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        _, diag = jax.block_until_ready(run(state, params))
        best = min(best, (time.perf_counter() - t0) / steps)
        cg = float(np.mean(np.asarray(diag.cg_iterations)))
    mem, peak = chunk_memory(compiled), device_peak()
    n_to_end = math.ceil(END_TSTAR[dim] * scene.info["time_scale"] / solver.dt)
    return dict(case=f"{dim}-D H {int(1000 * height)} mm", dim=dim, dx=dx, device=str(jax.devices()[0]),
                n_fluid=scene.n_fluid, n_wall=len(solver.walls.x), dt=solver.dt, build_s=build_s, warm_s=warm_s,
                compile_s=compile_s, ms_per_step=1e3 * best, fluid_particle_steps_per_s=scene.n_fluid / best,
                cg_per_step=cg, memory_bytes=mem, device_peak_bytes=peak, bytes_per_particle=mem / (scene.n_fluid + len(solver.walls.x)),
                end_tstar=END_TSTAR[dim], steps_to_end=n_to_end, projected_s_to_end=n_to_end * best)


HEAD = ("| case | dx (mm) | fluid | wall | build s | compile s | ms / step | fluid particle-steps / s | CG it / step "
        "| chunk memory (MiB) | device peak so far (MiB) | bytes / particle | projected run |")


def line(r):
    if "error" in r:
        return f"| {r['case']} | {1000 * r['dx']:g} | failed: {r['error']} |"
    peak = "-" if r["device_peak_bytes"] is None else f"{r['device_peak_bytes'] / 2**20:.1f}"
    return (f"| {r['case']} | {1000 * r['dx']:g} | {r['n_fluid']} | {r['n_wall']} | {r['build_s']:.1f} | {r['compile_s']:.1f} "
            f"| {r['ms_per_step']:.1f} | {r['fluid_particle_steps_per_s']:.3g} | {r['cg_per_step']:.1f} "
            f"| {r['memory_bytes'] / 2**20:.1f} | {peak} | {r['bytes_per_particle']:.0f} "
            f"| t* {r['end_tstar']:g}: {r['steps_to_end']} steps, {r['projected_s_to_end'] / 60:.1f} min |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dx3", type=float, nargs="*", default=list(GPU_3D), metavar="DX", help="3-D H = 600 mm spacings (m)")
    ap.add_argument("--dx2", type=float, nargs="*", default=list(GPU_2D), metavar="DX", help="2-D H = 300 mm spacings (m)")
    ap.add_argument("--warm", type=int, default=10, help="steps of the warm-up chunk (it compiles)")
    ap.add_argument("--steps", type=int, default=20, help="steps in the timed chunk")
    ap.add_argument("--repeat", type=int, default=2, help="times the timed chunk runs (best kept)")
    ap.add_argument("--out", default="results/gpu_check")
    a = ap.parse_args(argv)
    if a.warm < 1 or a.steps < 1 or a.repeat < 1:
        ap.error("--warm, --steps and --repeat must be at least 1")
    os.makedirs(a.out, exist_ok=True)
    md, js = os.path.join(a.out, "summary.md"), os.path.join(a.out, "summary.json")
    head = f"jax {jax.__version__}, devices {jax.devices()}, float32"
    print(head + "\n" + HEAD, flush=True)
    with open(md, "w") as f:
        f.write(head + "\n\n" + HEAD + "\n" + "|---" * 13 + "|\n")
    rows = []
    for dim, dxs in ((3, a.dx3), (2, a.dx2)):
        for dx in dxs:
            try:
                r = run_case(dim, dx, a.warm, a.steps, a.repeat)
            except Exception as e:  # out of memory at the finest size must not lose the others
                traceback.print_exc()
                r = dict(case=f"{dim}-D", dim=dim, dx=dx, error=f"{type(e).__name__}: {str(e).splitlines()[0][:200]}")
            rows.append(r)
            print(line(r), flush=True)
            with open(md, "a") as f:
                f.write(line(r) + "\n")
            with open(js, "w") as f:
                json.dump(rows, f, indent=1)
    print(f"wrote {md}")
    return rows


if __name__ == "__main__":
    main()
