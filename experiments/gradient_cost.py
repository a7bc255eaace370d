"""Peak memory and wall time of one gradient of a 1000-step rollout against one forward run of it.

    python experiments/gradient_cost.py                    # 2-D Lobovsky dx = 20 mm, 1000 steps
    python experiments/gradient_cost.py --steps 400 --dx 0.01

Each measurement runs in its own process (peak resident memory, ru_maxrss, is per process): the
forward rollout (jit, no derivative), the gradient of a sensor loss with respect to h/dx and the marker
scale with checkpointed chunks (``jisph.rollout(chunk=c)``, c near sqrt(steps)), and the gradient
without checkpoints. Wall times are of a second call (compilation excluded; the first call's time is
printed too). Memory: the process's peak resident size (compilation included) and XLA's count of the
compiled program's buffers (arguments, outputs, temporaries: for the gradient, the stored tape). Ratios are of numbers measured on this machine in this run. Writes
results/gradient_cost/summary.json.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time


def child(mode, dx, steps, chunk):
    import jax
    import jax.numpy as jnp

    import jisph

    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=dx, water_height=0.3)
    p0 = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(h_over_dx_max=1.4), p0)
    st = solver.reallocate(solver.init(p0), p0, extra_capacity=32)
    P = scene.rho0 * 9.81 * 0.3

    def loss(h, m):
        s, d = jisph.rollout(solver.step, st, p0.replace(h_over_dx=h, marker_scale=m), steps, chunk or None)
        return jnp.mean((d.sensors / P) ** 2), d.overflow

    if mode == "forward":
        fn = jax.jit(loss)
    else:
        fn = jax.jit(jax.value_and_grad(loss, argnums=(0, 1), has_aux=True))
    args = (jnp.asarray(1.3), jnp.asarray(1.0))
    try:  # XLA's own account of the buffers the compiled program needs (temporaries: the tape)
        ma = fn.lower(*args).compile().memory_analysis()
        xla_mb = (ma.temp_size_in_bytes + ma.argument_size_in_bytes + ma.output_size_in_bytes) / 2**20
    except Exception:  # not every backend reports it
        xla_mb = float("nan")
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    second = time.perf_counter() - t0
    overflow = bool(jnp.any(out[1] if mode == "forward" else out[0][1]))
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps(dict(mode=mode, chunk=chunk, first_call_s=first, wall_s=second, peak_rss_mb=rss / 1024, xla_buffers_mb=xla_mb,
                          rss_before_mb=rss0 / 1024, overflow=overflow, n_fluid=scene.n_fluid, n_wall=len(solver.walls.x),
                          dt=solver.dt)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dx", type=float, default=0.02)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--no-plain", action="store_true", help="skip the gradient without checkpoints")
    ap.add_argument("--out", default="results/gradient_cost")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        child(a.child[0], a.dx, a.steps, int(a.child[1]))
        return
    from jisph.calibrate import checkpoint_chunk

    c = checkpoint_chunk(a.steps)
    runs = [("forward", 0), ("gradient", c)] + ([] if a.no_plain else [("gradient", 0)])
    rows = []
    for mode, chunk in runs:
        r = subprocess.run([sys.executable, __file__, "--dx", str(a.dx), "--steps", str(a.steps), "--child", mode, str(chunk)],
                           capture_output=True, text=True)
        if r.returncode != 0:
            print(f"{mode} (chunk {chunk}) failed: {r.stderr.strip().splitlines()[-1] if r.stderr else r.returncode}")
            rows.append(dict(mode=mode, chunk=chunk, failed=True))
            continue
        rows.append(json.loads(r.stdout.strip().splitlines()[-1]))
        q = rows[-1]
        print(f"{mode:8s} chunk {chunk or '-':>4}: {q['wall_s']:7.2f} s (first call {q['first_call_s']:.1f} s), "
              f"peak memory {q['peak_rss_mb']:7.0f} MB (process at start {q['rss_before_mb']:.0f} MB), "
              f"XLA buffers {q['xla_buffers_mb']:.0f} MB"
              + ("  NEIGHBOUR OVERFLOW" if q["overflow"] else ""), flush=True)
    f = rows[0]
    print(f"2-D Lobovsky dx = {a.dx} m ({f.get('n_fluid')} fluid + {f.get('n_wall')} wall particles), {a.steps} steps:")
    for q in rows[1:]:
        if q.get("failed") or f.get("failed"):
            continue
        print(f"  gradient (chunk {q['chunk'] or 'none'}) / forward: time x {q['wall_s'] / f['wall_s']:.2f}, "
              f"peak memory x {q['peak_rss_mb'] / f['peak_rss_mb']:.2f}, XLA buffers x "
              f"{q['xla_buffers_mb'] / f['xla_buffers_mb']:.1f}")
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "summary.json"), "w") as fh:
        json.dump(dict(dx=a.dx, steps=a.steps, runs=rows), fh, indent=1)


if __name__ == "__main__":
    main()
