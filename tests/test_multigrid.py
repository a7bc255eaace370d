"""The aggregation multigrid preconditioner (jisph.multigrid) on SPH pressure matrices built like the
step's: fluid on a jittered lattice, Wendland C2, a_ij = 2 V F_ij, the top row Dirichlet, extra diagonal
(the wall terms) on rows near the bottom and side walls."""
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jisph import multigrid, pressure
from jisph import operators as ops
from jisph.kernels import get_kernel

DX = 0.01
H = 1.3 * DX
CUTOFF = 2.8 * DX  # 2 h_max with h_max = 1.4 dx, as in the step




def _problem(counts, jitter=0.15, box_factor=2.0, seed=0, dtype=jnp.float32, max_coarse=256, walls=True):
    """A column of ``counts`` lattice particles (y up) at the corner of a box ``box_factor`` times larger
    (empty cells, as in a dam break). Neighbours from the lattice offsets within the jittered reach.
    ``walls``: rows near the bottom and side walls get the missing part of a full support as extra
    diagonal (the pseudo-Neumann wall terms); False: pure Neumann walls (as under mvmrg)."""
    dim = len(counts)
    rng = np.random.default_rng(seed)
    ijk = np.stack([g.ravel() for g in np.meshgrid(*[np.arange(c) for c in counts], indexing="ij")], -1)
    n = len(ijk)
    x = (ijk + 0.5) * DX + rng.uniform(-jitter, jitter, (n, dim)) * DX
    reach = CUTOFF / DX + 2 * jitter * math.sqrt(dim)
    r = int(math.ceil(reach))
    offs = np.array([o for o in itertools.product(range(-r, r + 1), repeat=dim) if 0 < np.dot(o, o) <= reach**2])
    nb = ijk[:, None, :] + offs[None]
    ok = np.all((nb >= 0) & (nb < np.asarray(counts)), axis=-1)
    idx = np.where(ok, np.ravel_multi_index(tuple(np.moveaxis(np.where(ok[..., None], nb, 0), -1, 0)), counts), n)
    xj = jnp.asarray(x, dtype)
    pf = ops.pairs(xj, xj, jnp.asarray(idx), get_kernel("wendland_c2", dim), H)
    a = (2.0 * DX**dim * pf.f).astype(dtype)
    rowsum = jnp.sum(a, axis=1)
    full = float(jnp.max(rowsum))
    near_wall = np.any(ijk < r, axis=1) | np.any((ijk >= np.asarray(counts) - r) & (np.arange(dim) != 1), axis=1)
    extra = jnp.where(jnp.asarray(near_wall & walls), jnp.maximum(full - rowsum, 0.0), 0.0)
    diag = (rowsum + extra) * (1.0 + 1e-6)
    interior = jnp.asarray(ijk[:, 1] < counts[1] - 1)
    hi = np.asarray(counts) * DX * box_factor
    hier = multigrid.make_grid_hierarchy(np.zeros(dim), hi, CUTOFF, dim, max_coarse=max_coarse)
    return dict(x=xj, idx=jnp.asarray(idx, jnp.int32), a=a, diag=diag.astype(dtype), interior=interior, hier=hier)


def _matvec(p):
    interior_j = ops.gather(p["interior"], p["idx"])

    def mv(v):
        off = jnp.sum(p["a"] * jnp.where(interior_j, ops.gather(v, p["idx"]), 0.0), axis=1)
        return jnp.where(p["interior"], p["diag"] * v - off, p["diag"] * v)

    return mv


def _precond(p, **kw):
    return multigrid.multigrid_preconditioner(p["hier"], p["x"], p["idx"], p["a"], p["diag"], p["interior"], **kw)


def _arrays(p):
    """The per-step arrays (jit arguments, not compile-time constants, as in the step)."""
    return {k: p[k] for k in ("x", "idx", "a", "diag", "interior")}


def _jit_solve(p, jacobi=False, **kw):
    """Jitted fn(b, x0, arrays) -> (x, SolveInfo), multigrid-PCG (or Jacobi-PCG) at tol 1e-5."""

    @jax.jit
    def solve(b, x0, arrays):
        q = dict(arrays, hier=p["hier"])
        pc = None if jacobi else _precond(q, **kw)
        return pressure.solve(_matvec(q), b, x0, q["diag"], tol=1e-5, maxiter=2000, precond=pc)

    return solve


def _rhs(p, seed=1):
    xs = np.asarray(p["x"])
    ext = xs.max(0)
    smooth = np.cos(1.3 * np.pi * xs[:, 0] / ext[0]) * np.sin(0.7 * np.pi * xs[:, 1] / ext[1]) + 0.3
    b = (smooth + 0.1 * np.random.default_rng(seed).normal(size=len(xs))) * float(jnp.mean(p["diag"])) * 100.0
    return jnp.where(p["interior"], jnp.asarray(b, p["x"].dtype), p["diag"] * 50.0)


def _dense_stencil(off, excess, shape):
    """Dense matrix of a stencil level (diagonal = excess + sum of the couplings; 0 on empty cells)."""
    off, excess = np.asarray(off), np.asarray(excess)
    n = len(excess)
    m = np.zeros((n, n))
    coords = np.stack(np.unravel_index(np.arange(n), shape), -1)
    for s, o in enumerate(multigrid.stencil_offsets(len(shape))):
        nb = coords + o
        ok = np.all((nb >= 0) & (nb < np.asarray(shape)), axis=1) & np.any(o != 0)
        cols = np.ravel_multi_index(tuple(np.where(ok[:, None], nb, 0).T), shape)
        m[np.arange(n)[ok], cols[ok]] -= off[ok, s]
        assert np.all(off[~ok, s] == 0)
    m[np.diag_indices(n)] += excess + off.sum(1)
    return m


def test_hierarchy_coarsens_to_a_small_grid():
    h2 = multigrid.make_grid_hierarchy((0.0, 0.0), (1.61, 0.9), 0.014, 2)
    shapes = [lv.shape for lv in h2.levels]
    assert shapes[0] == (115, 65) and shapes[1] == (58, 33) and np.prod(shapes[-1]) <= 256
    h3 = multigrid.make_grid_hierarchy((0.0, 0.0, 0.0), (1.61, 0.9, 0.15), 0.028, 3)
    assert h3.offsets.shape == (27, 3) and np.prod(h3.levels[-1].shape) <= 256
    with pytest.raises(ValueError):
        multigrid.make_grid_hierarchy((0.0, 0.0), (1.0, 1.0), 0.0, 2)


def test_coarse_operators_are_galerkin_products(x64):
    """Level 1 = P^T A P (P: piecewise constant on the cells, zero on Dirichlet rows), and every further
    level the Galerkin product of the previous one with the 2^dim -> 1 aggregation."""
    p = _problem((16, 9), box_factor=1.3, dtype=jnp.float64, max_coarse=2)
    n = p["x"].shape[0]
    A = np.asarray(jax.vmap(_matvec(p))(jnp.eye(n))).T
    hier = p["hier"]
    cid, _, off, excess = multigrid.assemble_cells(hier, p["x"], p["idx"], p["a"], p["diag"], p["interior"])
    n1 = int(np.prod(hier.levels[0].shape))
    P = np.zeros((n, n1))
    P[np.arange(n), np.asarray(cid)] = np.asarray(p["interior"], float)
    galerkin = P.T @ A @ P
    assert 0 < np.sum(np.diag(galerkin) > 0) < n1  # occupied and empty cells
    dense = _dense_stencil(off, excess, hier.levels[0].shape)
    np.testing.assert_allclose(dense, galerkin, rtol=0, atol=1e-10 * np.abs(galerkin).max())
    assert len(hier.levels) >= 3
    for k, lv in enumerate(hier.levels[:-1]):
        n_c = int(np.prod(hier.levels[k + 1].shape))
        P2 = np.zeros((len(lv.parent), n_c))
        P2[np.arange(len(lv.parent)), lv.parent] = 1.0
        fine = _dense_stencil(off, excess, lv.shape)
        off, excess = multigrid._galerkin(lv, n_c, off, excess)
        coarse = _dense_stencil(off, excess, hier.levels[k + 1].shape)
        np.testing.assert_allclose(coarse, P2.T @ fine @ P2, rtol=0, atol=1e-10 * np.abs(fine).max())


@pytest.mark.parametrize("dim,counts", [(2, (48, 24)), (3, (16, 8, 8))])
def test_preconditioner_is_symmetric_positive_definite(dim, counts):
    p = _problem(counts)
    apply = jax.jit(lambda r, arrays: _precond(dict(arrays, hier=p["hier"]))(r))

    def M(r):
        return apply(r, _arrays(p))

    rng = np.random.default_rng(3)
    for _ in range(3):
        u, v = (jnp.asarray(rng.normal(size=p["x"].shape[0]), jnp.float32) for _ in range(2))
        Mu, Mv = M(u), M(v)
        uMv, vMu = float(jnp.vdot(u, Mv)), float(jnp.vdot(v, Mu))
        uMu, vMv = float(jnp.vdot(u, Mu)), float(jnp.vdot(v, Mv))
        assert uMu > 0 and vMv > 0
        assert abs(uMv - vMu) <= 1e-5 * math.sqrt(uMu * vMv)
    # smooth vectors too (where the coarse correction acts)
    xs = np.asarray(p["x"])
    s = jnp.asarray(np.cos(np.pi * xs[:, 0] / xs[:, 0].max()) + 1.5, jnp.float32)
    assert float(jnp.vdot(s, M(s))) > 0


@pytest.mark.parametrize("walls,counts", [(True, (96, 48)), (False, (64, 32))])
def test_pcg_with_multigrid_matches_jacobi_with_far_fewer_iterations(walls, counts):
    p = _problem(counts, walls=walls)  # in a box 4 x larger
    b, arrays = _rhs(p), _arrays(p)
    jacobi, mg = _jit_solve(p, jacobi=True), _jit_solve(p)
    zero = jnp.zeros_like(b)
    xj, ij = jacobi(b, zero, arrays)
    xm, im = mg(b, zero, arrays)
    assert int(ij.iterations) > 100
    assert int(im.iterations) <= int(ij.iterations) / 5
    # true residuals: float32 round-off keeps them above tol (Jacobi's more so)
    assert float(im.residual) < 3e-4 and float(ij.residual) < 3e-4
    assert float(jnp.linalg.norm(xm - xj) / jnp.linalg.norm(xj)) < 1e-4
    # warm start from a perturbed solution
    x0 = xm * (1.0 + 1e-2 * jnp.asarray(np.random.default_rng(5).normal(size=b.shape), jnp.float32))
    xj2, ij2 = jacobi(b, x0, arrays)
    xm2, im2 = mg(b, x0, arrays)
    assert int(im2.iterations) <= int(ij2.iterations) / 5
    assert float(jnp.linalg.norm(xm2 - xj) / jnp.linalg.norm(xj)) < 1e-4


def test_v_cycle_and_options():
    p = _problem((40, 20))
    b = _rhs(p)
    solve = _jit_solve(p, cycle="V", theta=1.9, sweeps=2, coarse_sweeps=1, omega=0.9)
    x, info = solve(b, jnp.zeros_like(b), _arrays(p))
    assert int(info.iterations) < 30 and float(info.residual) < 1e-4
    with pytest.raises(ValueError):
        _precond(p, theta=2.0)
    with pytest.raises(ValueError):
        _precond(p, cycle="F")


def test_gradient_through_multigrid_solve_matches_finite_difference(x64):
    p = _problem((24, 12), dtype=jnp.float64)
    a0 = p["a"]
    extra = p["diag"] - jnp.sum(a0, axis=1) * (1.0 + 1e-6)  # the wall terms stay fixed
    b = _rhs(p)
    c = jnp.asarray(np.random.default_rng(7).normal(size=b.shape))

    def loss(s):
        a = s * a0
        diag = jnp.sum(a, axis=1) * (1.0 + 1e-6) + extra
        q = dict(p, a=a, diag=diag)
        pc = _precond(q)
        sol, _ = pressure.solve(_matvec(q), b, jnp.zeros_like(b), diag, tol=1e-12, maxiter=500, precond=pc)
        return jnp.vdot(c, sol)

    s0, eps = 1.3, 1e-5
    g = float(jax.jit(jax.grad(loss))(s0))
    f = jax.jit(loss)
    fd = (float(f(s0 + eps)) - float(f(s0 - eps))) / (2 * eps)
    assert abs(g - fd) <= 1e-6 * abs(fd)


def _masked(p):
    """``p`` with the pair weights of Dirichlet rows and neighbours zeroed (as the step passes them)."""
    interior_j = ops.gather(p["interior"], p["idx"]) & (p["idx"] < p["x"].shape[0])
    return dict(p, a=jnp.where(p["interior"][:, None] & interior_j, p["a"], 0.0))


@pytest.mark.slow  # the step's refresh schedule is tested above
def test_operators_kept_from_an_earlier_matrix_precondition_a_later_one():
    """PressureOptions.multigrid_refresh: the grids' operators of one matrix reused for another (the particles
    moved: every lattice particle jittered anew, and all of them 0.6 dx along x) give a symmetric
    positive definite preconditioner that still solves in about the iterations of a fresh one. They
    restrict by the cells they were assembled with (in the 5 mm dam break, restricting by the
    particles' new cells took 19-21 CG iterations per step against 10)."""
    counts = (96, 48)
    before, after = _masked(_problem(counts, seed=0)), _masked(_problem(counts, seed=11))
    after["x"] = after["x"] + jnp.asarray([0.6 * DX, 0.0], jnp.float32)  # (a shift leaves the matrix alone)
    kept = multigrid.grid_operators(before["hier"], *(before[k] for k in ("x", "idx", "a", "diag", "interior")))
    _, now = multigrid._particle_cells(after["hier"], after["x"])
    assert np.mean(np.asarray(now) != np.asarray(kept.cell)) > 0.2  # a good share changed cells
    b, arrays = _rhs(after), _arrays(after)

    def pcg(operators):
        @jax.jit
        def solve(b, arrays, operators):
            q = dict(arrays, hier=after["hier"])
            pc = _precond(q, operators=operators)
            return pressure.solve(_matvec(q), b, jnp.zeros_like(b), q["diag"], tol=1e-5, maxiter=2000, precond=pc)

        return solve(b, arrays, operators)

    x_fresh, fresh = pcg(multigrid.grid_operators(after["hier"], *(after[k] for k in ("x", "idx", "a", "diag", "interior"))))
    x_kept, with_kept = pcg(kept)
    _, jacobi = _jit_solve(after, jacobi=True)(b, jnp.zeros_like(b), arrays)
    assert float(with_kept.residual) < 3e-4
    assert float(jnp.linalg.norm(x_kept - x_fresh) / jnp.linalg.norm(x_fresh)) < 1e-4
    assert int(with_kept.iterations) <= 1.25 * int(fresh.iterations)
    assert int(with_kept.iterations) <= int(jacobi.iterations) / 5
    # the free surface moved down since the assembly: the top 4 rows were Dirichlet then, so the cells
    # up there had no interior particle; they now receive interior ones and must not correct them
    # (14 iterations against the fresh 10; when those cells passed on the restricted residual
    # unscaled, 89)
    y_row = np.floor(np.asarray(before["x"][:, 1]) / DX)
    lower = _masked(dict(_problem(counts, seed=0), interior=jnp.asarray(y_row < counts[1] - 4)))
    kept_lower = multigrid.grid_operators(lower["hier"], *(lower[k] for k in ("x", "idx", "a", "diag", "interior")))
    _, with_lower = pcg(kept_lower)
    assert float(with_lower.residual) < 3e-4
    assert int(with_lower.iterations) <= 2 * int(fresh.iterations)
    # symmetric positive definite
    M = jax.jit(lambda r: _precond(dict(after), operators=kept)(r))
    rng = np.random.default_rng(3)
    u, v = (jnp.asarray(rng.normal(size=b.shape), jnp.float32) for _ in range(2))
    uMv, vMu, uMu = float(jnp.vdot(u, M(v))), float(jnp.vdot(v, M(u))), float(jnp.vdot(u, M(u)))
    assert uMu > 0 and abs(uMv - vMu) <= 1e-5 * math.sqrt(uMu * float(jnp.vdot(v, M(v))))
    # the placeholder a state starts with says it is one, and still preconditions (weakly)
    empty = multigrid.empty_grid_operators(after["hier"], b.shape[0])
    assert bool(empty.is_empty()) and not bool(kept.is_empty())
    _, with_empty = pcg(empty)
    assert float(with_empty.residual) < 3e-4


def test_the_step_assembles_the_grid_operators_every_refresh_steps_and_keeps_them_between():
    """PressureOptions.multigrid_refresh = 4 on a small dam break (the gate lifting): the state starts with the
    placeholder; the operators are assembled at steps 0, 4 and 8, and at the step after one that
    wore them (more CG iterations than at assembly), from that step's particles (their cells); kept
    unchanged in between. The flow is that of assembling every step to within the solve's tolerance."""
    import jisph

    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=0.04, water_height=0.3, gate_speed=4.53)
    params = jisph.default_params(scene)

    def run(refresh, n=9):
        solver = jisph.make_solver(scene, jisph.Config(ppe={"multigrid_refresh": refresh}), params)
        state = solver.init(params)
        assert bool(state.multigrid.is_empty())
        step = jax.jit(solver.step)
        steps = []
        for _ in range(n):
            new, diag = step(state, params)
            steps.append((state, new, diag))
            state = new
        return solver, steps

    def arrays(ops):
        return jax.tree_util.tree_leaves((ops.cell, ops.off, ops.excess, ops.chol, ops.scale))

    solver, steps = run(4)
    assembled = [bool(d.multigrid_assembled) for _, _, d in steps]
    assert assembled[0] and assembled[4] and assembled[8] and not all(assembled)
    for k, (before, after, _) in enumerate(steps):
        assert assembled[k] == (k % 4 == 0 or bool(before.multigrid.worn))
        if assembled[k]:  # from the particles at the start of the step
            _, cells = multigrid._particle_cells(solver.grids, before.x)
            np.testing.assert_array_equal(after.multigrid.cell, cells)
            assert int(after.multigrid.iterations) == int(steps[k][2].cg_iterations)
        else:
            assert all(np.array_equal(u, v) for u, v in zip(arrays(before.multigrid), arrays(after.multigrid)))
    _, every = run(1)
    assert all(bool(d.multigrid_assembled) for _, _, d in every)
    x4, x1 = steps[-1][1].x, every[-1][1].x
    p4, p1 = steps[-1][1].p, every[-1][1].p
    rho_g_h = 1000.0 * 9.81 * 0.3
    assert float(jnp.max(jnp.abs(x4 - x1))) < 1e-6
    assert float(jnp.max(jnp.abs(p4 - p1))) < 1e-3 * rho_g_h
