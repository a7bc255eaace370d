"""Device memory of the step against particle count, and the largest case that fits a GPU.

    python experiments/memory.py                         # 3-D Lobovsky H = 600 mm at dx 40, 30, 20 mm
    python experiments/memory.py --dx 0.03 0.02 0.015 --budget-gb 80 141

For each dx it builds the solver (no run), compiles one chunk of steps and reads XLA's memory analysis
of the compiled chunk (arguments, outputs, temporaries: the state, the neighbour list, the pair tables
and the pressure solve's vectors), then fits bytes = a_f N_fluid + a_w N_wall and prints the memory at
dx 10 and 5 mm and the finest dx of this scene whose chunk fits each memory budget. The analysis is of the
program compiled for *this* machine's backend: on the CPU it estimates what a GPU compilation needs
(XLA's fusion and buffer reuse differ between backends; on a GPU run it there for the real figure).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

import jisph
from jisph.run import make_chunk


def measure(dx, chunk, dtype):
    scene = jisph.scenes.lobovsky_dam_break(dim=3, dx=dx, water_height=0.6)
    config = jisph.Config(h_over_dx_max=1.4, dtype=dtype)
    params = jisph.default_params(scene)
    t0 = time.perf_counter()
    solver = jisph.make_solver(scene, config, params)
    state = solver.init(params)
    compiled = make_chunk(solver.step, chunk).lower(state, params).compile()
    m = compiled.memory_analysis()
    total = m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes - m.alias_size_in_bytes
    n_f, n_w = scene.n_fluid, len(solver.walls.x)
    return dict(dx=dx, n_fluid=n_f, n_wall=n_w, n=n_f + n_w, neighbour_slots=int(np.prod(state.nbrs.idx.shape)),
                argument=m.argument_size_in_bytes, temp=m.temp_size_in_bytes, total=total,
                build_s=time.perf_counter() - t0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dx", type=float, nargs="+", default=[0.04, 0.03, 0.02])
    ap.add_argument("--chunk", type=int, default=10)
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--budget-gb", type=float, nargs="+", default=[78.0, 139.0], help="H100 80 GB, H200 141 GB (usable)")
    a = ap.parse_args(argv)
    if a.dtype == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    rows = []
    print(f"3-D Lobovsky H = 600 mm, {a.dtype}, one compiled chunk of {a.chunk} steps ({jisph.__name__} on "
          f"{__import__('jax').default_backend()})")
    for dx in a.dx:
        r = measure(dx, a.chunk, a.dtype)
        rows.append(r)
        print(f"dx {1000 * dx:5.1f} mm: N = {r['n_fluid']} fluid + {r['n_wall']} wall = {r['n']}, "
              f"{r['neighbour_slots']} neighbour slots; arguments {r['argument'] / 2**20:8.1f} MiB, "
              f"temporaries {r['temp'] / 2**20:8.1f} MiB, total {r['total'] / 2**20:8.1f} MiB "
              f"({r['total'] / r['n']:.0f} B per particle; built and compiled in {r['build_s']:.0f} s)", flush=True)
    nf = np.array([r["n_fluid"] for r in rows], float)
    nw = np.array([r["n_wall"] for r in rows], float)
    b = np.array([r["total"] for r in rows], float)
    # bytes = a_f N_fluid + a_w N_wall (the fluid rows carry the neighbour list and the pair tables)
    (a_f, a_w), *_ = np.linalg.lstsq(np.stack([nf, nw], 1), b, rcond=None)
    print(f"fit: bytes = {a_f:.0f} B x N_fluid + {a_w:.0f} B x N_wall "
          f"(worst misfit {100 * np.max(np.abs(a_f * nf + a_w * nw - b) / b):.1f} %)")
    # this scene: N_fluid ~ dx^-3, N_wall ~ dx^-2 (a fixed number of layers), scaled from the finest point
    f0, w0, d0 = rows[-1]["n_fluid"], rows[-1]["n_wall"], rows[-1]["dx"]
    need = lambda dx: a_f * f0 * (d0 / dx) ** 3 + a_w * w0 * (d0 / dx) ** 2
    for dx in (0.01, 0.005):
        print(f"  dx {1000 * dx:.0f} mm: about {f0 * (d0 / dx) ** 3:.3g} fluid + {w0 * (d0 / dx) ** 2:.3g} wall particles, "
              f"{need(dx) / 2**30:.1f} GiB")
    for gb in a.budget_gb:
        lo, hi = 1e-4, d0
        for _ in range(60):  # bisection on dx
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if need(mid) > gb * 2**30 else (lo, mid)
        print(f"  {gb:.0f} GiB: dx down to {1000 * hi:.1f} mm ({f0 * (d0 / hi) ** 3:.3g} fluid particles) for this scene")


if __name__ == "__main__":
    main()
