"""Jacobi-PCG against multigrid-PCG (jisph.multigrid) on SPH pressure matrices; prints a table.

    python experiments/multigrid_check.py                          # 2-D, 2k .. 128k particles
    python experiments/multigrid_check.py --sizes 2000 8000 --dam-break 0 600
    python experiments/multigrid_check.py --dim 3 --sizes 2000 8000 32000 100000
    python experiments/multigrid_check.py --variants --sizes 8000 128000   # cycle / theta / sweeps choices

The matrix is built like the step's PPE (jisph.ppe.assemble): fluid particles on a jittered lattice (+-0.1 dx)
filling a water column (width : height (: depth) = 2 : 1 (: 1)) at the bottom left of a Lobovsky-sized
box (2.7 x 3 times the column, so most grid cells are empty, as in the dam break), Wendland C2,
h = 1.3 dx, cutoff (= cell) 2.8 dx, a_ij = 2 V F_ij, the top lattice row Dirichlet, walls as under
``mvmrg`` (Neumann: no extra diagonal besides the 1e-6 shift; ``--walls wall_terms``: the missing
support as extra diagonal). ``--dam-break STEPS..`` also takes the real operators of the 2-D Lobovsky
dam break (dx = 5 mm, 7200 particles) after that many steps, captured from ``jisph.pressure.solve``
(both solves of the step, with the step's own right-hand sides and warm starts).

Right-hand side: a smooth source plus noise; tol 1e-5 relative, float32. Starts: zero, and a warm
start x* + 1e-2 max|x*| (smooth field + white noise) from the converged solution x*.
Times: per solve, compiled (jit), the preconditioner's build included; the fastest of --repeats runs.
"""
from __future__ import annotations

import argparse
import inspect
import itertools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jisph import multigrid, pressure
from jisph import operators as ops
from jisph.kernels import get_kernel

H_OVER_DX, CUTOFF_OVER_DX = 1.3, 2.8


def lattice_problem(counts, dx=0.005, jitter=0.1, box_factor=(2.7, 3.0, 1.0), walls="neumann", dirichlet_rows=1,
                    seed=0, dtype=jnp.float32):
    """SPH Laplacian on a jittered lattice column of ``counts`` (nx, ny[, nz]) particles (y up) in the box
    [0, box_factor * column].

    walls: "neumann" (mvmrg-like: diagonal = row sum + 1e-6 shift) or "wall_terms" (pseudo-Neumann-like:
    rows near the bottom/side walls get the missing part of a full support as extra diagonal).
    Returns dict(x, idx, a, diag, interior, lo, hi, cutoff).
    """
    dim = len(counts)
    rng = np.random.default_rng(seed)
    ijk = np.stack([g.ravel() for g in np.meshgrid(*[np.arange(c) for c in counts], indexing="ij")], -1)
    n = len(ijk)
    x = (ijk + 0.5) * dx + rng.uniform(-jitter, jitter, (n, dim)) * dx
    reach = CUTOFF_OVER_DX + 2 * jitter * math.sqrt(dim)
    r = int(math.ceil(reach))
    o = np.array([v for v in itertools.product(range(-r, r + 1), repeat=dim) if 0 < np.dot(v, v) <= reach**2])
    nb = ijk[:, None, :] + o[None, :, :]
    ok = np.all((nb >= 0) & (nb < np.asarray(counts)), axis=-1)
    idx = np.where(ok, np.ravel_multi_index(tuple(np.moveaxis(np.where(ok[..., None], nb, 0), -1, 0)), counts), n)
    kernel = get_kernel("wendland_c2", dim)
    h = H_OVER_DX * dx
    xj = jnp.asarray(x, dtype)
    pf = ops.pairs(xj, xj, jnp.asarray(idx), kernel, h)
    a = dx**dim * 2.0 * pf.f
    rowsum = jnp.sum(a, axis=1)
    deep = np.all((ijk > r) & (ijk < np.asarray(counts) - r - 1), axis=1)
    full = float(np.median(np.asarray(rowsum)[deep])) if deep.any() else float(jnp.max(rowsum))
    interior = ijk[:, 1] < counts[1] - dirichlet_rows
    if walls == "wall_terms":
        near = np.any(ijk < r, axis=1) | np.any((ijk >= np.asarray(counts) - r) & (np.arange(dim) != 1), axis=1)
        extra = jnp.where(jnp.asarray(near), jnp.maximum(full - rowsum, 0.0), 0.0)
    elif walls == "neumann":
        extra = 0.0
    else:
        raise ValueError(walls)
    diag = rowsum + extra + 1e-6 * (rowsum + extra)
    lo = np.zeros(dim)
    hi = np.asarray(counts) * dx * np.asarray(box_factor[:dim])
    return dict(x=xj, idx=jnp.asarray(idx, jnp.int32), a=a.astype(dtype), diag=diag.astype(dtype),
                interior=jnp.asarray(interior), lo=lo, hi=hi, cutoff=CUTOFF_OVER_DX * dx)


def column_counts(n, dim):
    """Particle counts of a column of about n particles, width : height (: depth) = 2 : 1 (: 1)."""
    if dim == 2:
        ny = max(4, int(round(math.sqrt(n / 2))))
        return (2 * ny, ny)
    ny = max(4, int(round((n / 2) ** (1 / 3))))
    return (2 * ny, ny, ny)


def make_matvec(idx, a, diag, interior):
    """The PPE operator exactly as jisph.ppe.assemble builds it."""
    interior_j = ops.gather(interior, idx)

    def matvec(p):
        pj = ops.gather(p, idx)
        off = jnp.sum(a * jnp.where(interior_j, pj, 0.0), axis=1)
        return jnp.where(interior, diag * p - off, diag * p)

    return matvec


def rhs_for(x, interior, diag, seed=1):
    rng = np.random.default_rng(seed)
    xs = np.asarray(x)
    ext = xs.max(0) - xs.min(0)
    smooth = np.sin(2.3 * np.pi * xs[:, 0] / ext[0]) * np.cos(1.7 * np.pi * xs[:, 1] / ext[1]) + 0.5
    b = smooth + 0.1 * rng.normal(size=len(xs))
    b = jnp.asarray(b, x.dtype) * jnp.mean(diag) * 1e3
    return jnp.where(interior, b, diag * 10.0)  # Dirichlet rows: p = 10


def warm_start(xs, x_true, seed=2):
    rng = np.random.default_rng(seed)
    xs = np.asarray(xs)
    ext = xs.max(0) - xs.min(0)
    pert = np.cos(np.pi * xs[:, 0] / ext[0]) * np.sin(0.5 * np.pi * xs[:, 1] / ext[1]) + rng.normal(size=len(xs))
    scale = 1e-2 * float(jnp.max(jnp.abs(x_true)))
    return x_true + jnp.asarray(pert, x_true.dtype) * scale


def make_solvers(prob, mg_options, tol=1e-5, maxiter=5000):
    """Jitted Jacobi-PCG and multigrid-PCG solves, fn(b, x0, prob) -> (x, SolveInfo); every array is an
    argument (as in the step, nothing is a compile-time constant)."""
    hier = multigrid.make_grid_hierarchy(prob["lo"], prob["hi"], prob["cutoff"], prob["x"].shape[1])

    @jax.jit
    def jacobi(b, x0, arrays):
        mv = make_matvec(arrays["idx"], arrays["a"], arrays["diag"], arrays["interior"])
        return pressure.solve(mv, b, x0, arrays["diag"], tol=tol, maxiter=maxiter)

    @jax.jit
    def mg(b, x0, arrays):
        mv = make_matvec(arrays["idx"], arrays["a"], arrays["diag"], arrays["interior"])
        pc = multigrid.multigrid_preconditioner(hier, arrays["x"], arrays["idx"], arrays["a"], arrays["diag"],
                                                arrays["interior"], **mg_options)
        return pressure.solve(mv, b, x0, arrays["diag"], tol=tol, maxiter=maxiter, precond=pc)

    return jacobi, mg, hier


def device_arrays(prob):
    return {k: prob[k] for k in ("x", "idx", "a", "diag", "interior")}


def timed(fn, *args, repeats=3):
    """(result, seconds): the fastest of ``repeats`` runs after a warm-up (compile) run (the fastest,
    not the median: the machine may be shared)."""
    out = fn(*args)
    jax.block_until_ready(out)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t0)
    return out, float(np.min(ts))


def costs(prob, hier, mg_options, repeats=5, reps=10):
    """ms of one matvec, of building the preconditioner, of one application (loops of ``reps`` inside
    one jit call), and the bytes of what the preconditioner keeps (level-0 pair mask, cell ids,
    stencils and excesses of all grids, the coarsest Cholesky factor)."""
    arr = device_arrays(prob)
    b = jnp.ones(prob["x"].shape[0], prob["x"].dtype)

    @jax.jit
    def matvecs(b, arrays):
        mv = make_matvec(arrays["idx"], arrays["a"], arrays["diag"], arrays["interior"])
        return jax.lax.fori_loop(0, reps, lambda i, v: mv(v) * 1e-3, b)

    def build_and_apply(n):
        @jax.jit
        def f(b, arrays):
            pc = multigrid.multigrid_preconditioner(hier, arrays["x"], arrays["idx"], arrays["a"], arrays["diag"],
                                                    arrays["interior"], **mg_options)
            return jax.lax.fori_loop(0, n, lambda i, v: pc(v), b)

        return f

    _, t_mv = timed(matvecs, b, arr, repeats=repeats)
    _, t1 = timed(build_and_apply(1), b, arr, repeats=repeats)
    _, tn = timed(build_and_apply(1 + reps), b, arr, repeats=repeats)
    t_apply = max(tn - t1, 0.0) / reps
    n_f, K = prob["idx"].shape
    cells = sum(int(np.prod(lv.shape)) for lv in hier.levels)
    n_c = int(np.prod(hier.levels[-1].shape))
    item = np.dtype(prob["a"].dtype).itemsize
    mem = n_f * K + item * (cells * (len(hier.offsets) + 2) + n_c * n_c) + 4 * n_f
    return dict(matvec=t_mv / reps * 1e3, build=max(t1 - t_apply, 0.0) * 1e3, apply=t_apply * 1e3, mem=mem,
                matrix_mem=(item + 4) * n_f * K)


def check(prob, mg_options, label, repeats=3):
    """Solve with both preconditioners from zero and from the warm start; print one row."""
    jacobi, mg, hier = make_solvers(prob, mg_options)
    arr = device_arrays(prob)
    b = prob["b"] if "b" in prob else rhs_for(prob["x"], prob["interior"], prob["diag"])
    z = jnp.zeros_like(b)
    (xj, ij), tj = timed(jacobi, b, z, arr, repeats=repeats)
    (xm, im), tm = timed(mg, b, z, arr, repeats=repeats)
    x0 = prob["x0"] if "x0" in prob else warm_start(prob["x"], xj)
    (_, ij_w), tj_w = timed(jacobi, b, x0, arr, repeats=repeats)
    (_, im_w), tm_w = timed(mg, b, x0, arr, repeats=repeats)
    diff = float(jnp.linalg.norm(xm - xj) / jnp.linalg.norm(xj))
    c = costs(prob, hier, mg_options)
    grids = "x".join(str(s) for s in hier.levels[0].shape)
    print(f"{label:>14} {prob['x'].shape[0]:>7} {prob['idx'].shape[1]:>3} {grids:>11} {len(hier.levels):>3} | "
          f"{int(ij.iterations):>5} {int(im.iterations):>4} {tj * 1e3:>8.1f} {tm * 1e3:>8.1f} | "
          f"{int(ij_w.iterations):>5} {int(im_w.iterations):>4} {tj_w * 1e3:>8.1f} {tm_w * 1e3:>8.1f} | "
          f"{c['matvec']:>7.2f} {c['build']:>7.2f} {c['apply']:>7.2f} {c['mem'] / 2**20:>6.1f} "
          f"{c['matrix_mem'] / 2**20:>6.1f} | {float(ij.residual):.1e} {float(im.residual):.1e} {diff:.1e}",
          flush=True)


def dam_break_problems(dx=0.005, steps=0):
    """The PPE operators of one step of the 2-D Lobovsky dam break (after ``steps`` steps run with
    the solver as it is), captured from ``jisph.pressure.solve``: the first solve (warm start: the last
    pressure) and the MVMRG sweep's solve (warm start: the first solution)."""
    import jisph

    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=dx, water_height=0.3)
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(h_over_dx_max=1.4), params)
    state = solver.init(params)
    if steps:
        state, _ = jisph.simulate(solver, state, params, steps, chunk=min(steps, 100))
    captured = []
    original = pressure.solve

    def spy(matvec, b, x0, diag, **kw):
        closure = dict(zip(matvec.__code__.co_freevars, (c.cell_contents for c in matvec.__closure__)))
        captured.append(dict(x=state.x, idx=closure["idx_fluid_only"], a=closure["a_f"], diag=closure["diag"],
                             interior=closure["interior"], b=b, x0=x0))
        return original(matvec, b, x0, diag, **kw)

    pressure.solve = spy
    try:
        solver.step(state, params)  # eagerly: the closure holds the arrays
    finally:
        pressure.solve = original
    lo, hi = (np.asarray(v, float) for v in scene.domain)
    for c in captured:
        c.update(lo=lo, hi=hi, cutoff=solver.neighbor_search.cutoff)
    return captured, float(state.t) / scene.info["time_scale"]


VARIANTS = [  # (label, options) for --variants: the choices measured for the defaults
    ("V theta=1", dict(cycle="V", theta=1.0)),
    ("V theta=1.9", dict(cycle="V", theta=1.9)),
    ("V theta=1.9 cs=2", dict(cycle="V", theta=1.9, coarse_sweeps=2)),
    ("W theta=1", dict(cycle="W", theta=1.0)),
    ("W theta=1.5", dict(cycle="W", theta=1.5)),
    ("W theta=1.8", dict(cycle="W", theta=1.8)),
    ("W theta=1.8 s=2", dict(cycle="W", theta=1.8, sweeps=2)),
    ("W omega=0.8", dict(cycle="W", theta=1.8, omega=0.8)),
]


def variants(prob, label, repeats=3):
    """Multigrid-PCG iterations (zero start) and ms per solve for each of VARIANTS."""
    b = prob["b"] if "b" in prob else rhs_for(prob["x"], prob["interior"], prob["diag"])
    cells = []
    for name, opts in VARIANTS:
        _, mg, _ = make_solvers(prob, opts)
        (_, info), t = timed(mg, b, jnp.zeros_like(b), device_arrays(prob), repeats=repeats)
        cells.append(f"{int(info.iterations):>3} {t * 1e3:>7.1f}".rjust(max(len(name), 11)))
    print(f"{label:>14} {prob['x'].shape[0]:>7} | " + " | ".join(cells), flush=True)


HEADER = (f"{'case':>14} {'N':>7} {'K':>3} {'grid1':>11} {'lev':>3} | {'jac':>5} {'mg':>4} {'jac ms':>8} "
          f"{'mg ms':>8} | {'jac_w':>5} {'mg_w':>4} {'jac_w ms':>8} {'mg_w ms':>8} | {'matvec':>7} {'build':>7} "
          f"{'apply':>7} {'MiB':>6} {'A MiB':>6} | res_jac res_mg  |dx|/|x|")
LEGEND = """N fluid particles, K neighbour slots, grid1 finest cells, lev grid levels; iterations and ms per solve
(Jacobi, multigrid) from zero and from the warm start (_w), the multigrid build included; matvec / build /
apply: ms of one matvec, of building the preconditioner (assembly, Galerkin levels, Cholesky), of one
application; MiB: what the preconditioner keeps (A MiB: the matrix's a and idx, for scale); true
relative residuals |b - Ax| / |b| (float32); relative difference of the two solutions."""


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="*", default=[2000, 8000, 32000, 128000])
    ap.add_argument("--dim", type=int, default=2, choices=[2, 3])
    ap.add_argument("--walls", default="neumann", choices=["neumann", "wall_terms"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dam-break", type=int, nargs="*", default=None,
                    help="also the dam-break operators after these numbers of steps (e.g. 0 600)")
    ap.add_argument("--variants", action="store_true",
                    help="instead: multigrid iterations and ms per solve for the VARIANTS of the options")
    # preconditioner options (default: the library's defaults)
    ap.add_argument("--sweeps", type=int)
    ap.add_argument("--coarse-sweeps", type=int)
    ap.add_argument("--omega", type=float)
    ap.add_argument("--coarse-omega", type=float)
    ap.add_argument("--theta", type=float)
    ap.add_argument("--cycle", choices=["V", "W"])
    args = ap.parse_args()
    names = ("sweeps", "coarse_sweeps", "omega", "coarse_omega", "theta", "cycle")
    opts = {k: getattr(args, k) for k in names if getattr(args, k) is not None}
    defaults = inspect.signature(multigrid.multigrid_preconditioner).parameters
    shown = {k: opts.get(k, defaults[k].default) for k in names}
    device = f"jax {jax.__version__} on {jax.devices()[0].device_kind}"
    if args.variants:
        print(f"multigrid variants (iterations from zero, ms per solve); tol 1e-5, float32; {device}")
        print(f"{'case':>14} {'N':>7} | " + " | ".join(name.rjust(11) for name, _ in VARIANTS))
        run = variants
    else:
        print(f"multigrid: {shown}; tol 1e-5, float32; {device}")
        print(LEGEND)
        print(HEADER)

        def run(prob, label, repeats):
            check(prob, opts, label, repeats=repeats)

    for n in args.sizes:
        prob = lattice_problem(column_counts(n, args.dim), walls=args.walls)
        run(prob, f"{args.dim}D/{args.walls}", repeats=args.repeats)
    for steps in args.dam_break or []:
        probs, t_star = dam_break_problems(steps=steps)
        for k, prob in enumerate(probs):
            run(prob, f"dam t*={t_star:.2f}/{k}", repeats=args.repeats)


if __name__ == "__main__":
    main()
