"""Aggregation multigrid preconditioner for the pressure Poisson matrix, on a static background grid.

Coarse spaces are piecewise constant on the regular cells of the static box [lo, hi]: level 1 groups
the particles by cells of size ``cell`` (>= the pair reach, so a pair joins neighbouring cells only),
and each further level merges 2^dim cells into one, down to a small grid solved directly (Cholesky).
Dirichlet rows stay out of the coarse spaces (the smoother solves them exactly).

The particle matrix is written A = diag(e) + L(w): e >= 0 the excess of the diagonal over the interior
couplings and L(w) the graph Laplacian of the pair weights w_ij = a_ij. The Galerkin product P^T A P is
again of that form: the excesses add up per cell, a pair joining two cells adds its weight to their
coupling, a pair inside one cell drops out. So every level is a 3^dim stencil of couplings per cell
plus an excess (a diagonally dominant M-matrix, no cancellation in its diagonal), and all index maps
are static numpy arrays built once; only the values are assembled (``segment_sum``).

The cycle: ``sweeps`` weighted-Jacobi sweeps before and after the coarse correction, which is scaled by
``theta`` (piecewise-constant aggregation undercorrects); ``cycle="W"`` visits each coarse level twice.
With the same smoother before and after, the cycle is a fixed, symmetric positive definite operator:
a CG preconditioner.

    hierarchy = make_grid_hierarchy(lo, hi, cell, dim)               # build time (numpy)
    precond = multigrid_preconditioner(hierarchy, x, idx, a, diag, interior)   # inside jit, each step
    z = precond(r)

The grids' part can be assembled once and reused over the next steps (the step does this,
``config.ppe.multigrid_refresh``): ``kept = grid_operators(hierarchy, x, idx, a, diag, interior)``, then
``multigrid_preconditioner(..., operators=kept)`` with a later step's particle matrix.
"""
from __future__ import annotations

import itertools
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import operators as ops


class GridLevel(NamedTuple):
    """One grid of the hierarchy and its map to the next coarser one (empty arrays on the coarsest)."""

    shape: tuple  # cells per axis
    parent: np.ndarray  # (n,) flat index of the coarser cell containing each cell
    coarse_slot: np.ndarray  # (n, S) flat slot (cell * S + entry) in the coarser stencil; n_coarse * S: dropped


class GridHierarchy(NamedTuple):
    """Static description of the grids (numpy, settled when the step is built)."""

    lo: np.ndarray  # (dim,) box corner (m)
    cell: float  # finest cell size (m)
    dim: int
    offsets: np.ndarray  # (S, dim) stencil offsets in {-1, 0, 1}^dim, S = 3^dim
    levels: tuple  # GridLevel, finest first
    dense_rows: np.ndarray  # coarsest level: row, column and stencil slot of each coupling
    dense_cols: np.ndarray
    dense_slots: np.ndarray


# ---- static grid description --------------------------------------------------------------------

def stencil_offsets(dim: int) -> np.ndarray:
    """All offsets in {-1, 0, 1}^dim; entry s has offset sum_k (o_k + 1) 3^(dim-1-k) (centre: (S-1)/2)."""
    return np.array(list(itertools.product((-1, 0, 1), repeat=dim)), dtype=np.int64)


def _entry(offset: np.ndarray) -> np.ndarray:
    """Stencil entry index of offsets (..., dim)."""
    dim = offset.shape[-1]
    weights = 3 ** np.arange(dim - 1, -1, -1)
    return np.sum((offset + 1) * weights, axis=-1)


def _cell_coords(shape) -> np.ndarray:
    return np.stack(np.unravel_index(np.arange(int(np.prod(shape))), shape), axis=-1)


def _coarsen(shape, offsets):
    """Map from the grid ``shape`` to the grid with 2^dim cells merged: (coarse shape, parent, slots)."""
    shape = np.asarray(shape)
    cshape = (shape + 1) // 2
    c = _cell_coords(tuple(shape))  # (n, dim)
    parent = np.ravel_multi_index(tuple((c // 2).T), tuple(cshape))
    nb = c[:, None, :] + offsets[None, :, :]  # (n, S, dim)
    inside = np.all((nb >= 0) & (nb < shape), axis=-1)
    co = nb // 2 - (c // 2)[:, None, :]  # coarse offset in {-1, 0, 1}^dim
    keep = inside & np.any(co != 0, axis=-1)  # a coupling inside one coarse cell drops out
    n_coarse, S = int(np.prod(cshape)), len(offsets)
    slot = np.where(keep, parent[:, None] * S + _entry(co), n_coarse * S)
    return tuple(int(v) for v in cshape), parent.astype(np.int32), slot.astype(np.int32)


def make_grid_hierarchy(lo, hi, cell: float, dim: int, max_coarse: int = 256) -> GridHierarchy:
    """Grids on the box [lo, hi]: cells of size ``cell`` (must be >= the pair reach, i.e. the kernel
    support: a pair further apart is counted as a neighbouring-cell pair, which keeps the preconditioner
    symmetric positive definite but weakens it), merged 2^dim -> 1 until at most ``max_coarse`` cells."""
    lo = np.asarray(lo, float).reshape(dim)
    hi = np.asarray(hi, float).reshape(dim)
    if cell <= 0 or np.any(hi <= lo):
        raise ValueError(f"make_grid_hierarchy: need cell > 0 and hi > lo (got cell={cell}, lo={lo}, hi={hi})")
    offsets = stencil_offsets(dim)
    shape = tuple(int(v) for v in np.maximum(np.ceil((hi - lo) / cell - 1e-9), 1))
    if max(shape) >= 2 ** _bits(dim) or np.prod(shape) * len(offsets) >= 2**31:
        raise ValueError(f"make_grid_hierarchy: {shape} cells is too many (at most {2 ** _bits(dim) - 1} per axis, "
                         f"2^31 / {len(offsets)} in all)")
    levels = []
    while int(np.prod(shape)) > max_coarse and max(shape) > 1:
        cshape, parent, slot = _coarsen(shape, offsets)
        levels.append(GridLevel(shape, parent, slot))
        shape = cshape
    empty = np.zeros((0,), np.int32)
    levels.append(GridLevel(shape, empty, empty.reshape(0, len(offsets))))
    c = _cell_coords(shape)
    nb = c[:, None, :] + offsets[None, :, :]
    inside = np.all((nb >= 0) & (nb < np.asarray(shape)), axis=-1)
    inside[:, _entry(np.zeros(dim, np.int64))] = False
    rows, slots = np.nonzero(inside)
    cols = np.ravel_multi_index(tuple(nb[rows, slots].T), shape)
    S = len(offsets)
    return GridHierarchy(lo, float(cell), dim, offsets, tuple(levels), rows.astype(np.int32), cols.astype(np.int32),
                         (rows * S + slots).astype(np.int32))


# ---- stencil operations (values: couplings ``off`` (n, S) >= 0 and excess (n,) >= 0) ----------------

def _shift(u, shape, offset):
    """u at cell c + offset for every cell c (0 outside the grid); u is flat (n,)."""
    dim = len(shape)
    g = jnp.pad(u.reshape(shape), [(1, 1)] * dim)
    start = tuple(1 + int(o) for o in offset)
    return lax.slice(g, start, tuple(s + n for s, n in zip(start, shape))).reshape(-1)


def _couple(off, u, shape, offsets):
    """sum_s off[c, s] u[c + o_s]."""
    acc = jnp.zeros_like(u)
    for s, o in enumerate(offsets):
        if np.any(o != 0):
            acc = acc + off[:, s] * _shift(u, shape, o)
    return acc


def _symmetrize(off, shape, offsets):
    """(W + W^T) / 2: entry s of cell c averaged with entry -s of cell c + o_s."""
    cols = []
    for s, o in enumerate(offsets):
        opposite = _entry(-o)
        cols.append(0.5 * (off[:, s] + _shift(off[:, opposite], shape, o)))
    return jnp.stack(cols, axis=1)


def _galerkin(level: GridLevel, n_coarse: int, off, excess):
    """P^T A P for 2^dim -> 1 aggregation (see the module docstring)."""
    S = off.shape[1]  # (slots out of range, n_coarse * S, are dropped by segment_sum)
    off_c = jax.ops.segment_sum(off.reshape(-1), level.coarse_slot.reshape(-1), num_segments=n_coarse * S)
    excess_c = jax.ops.segment_sum(excess, level.parent, num_segments=n_coarse)
    return off_c.reshape(n_coarse, S), excess_c


def _bits(dim: int) -> int:
    """Bits per axis when a cell's coordinates are packed into one int32 (see ``assemble_cells``)."""
    return 30 // dim


def _particle_cells(hierarchy: GridHierarchy, x):
    """The finest grid's cell of each particle: coordinates (n, dim) and flat index (n,)."""
    shape = hierarchy.levels[0].shape
    coords = jnp.floor((x - jnp.asarray(hierarchy.lo, x.dtype)) / hierarchy.cell).astype(jnp.int32)
    coords = jnp.clip(coords, 0, jnp.asarray(shape, jnp.int32) - 1)  # (a particle outside the box: nearest cell)
    strides = np.cumprod((1,) + shape[:0:-1])[::-1]  # row-major strides of the grid
    return coords, jnp.sum(coords * jnp.asarray(strides, jnp.int32), axis=1, dtype=jnp.int32)


def assemble_cells(hierarchy: GridHierarchy, x, idx, a, diag, interior):
    """The level-1 operator P^T A P from the particle pairs.

    Returns (cell of each particle (n_f,), the interior-interior pair weights (n_f, K): ``a`` where
    row and neighbour are interior, else 0, couplings (n1, S), excess (n1,)). Dirichlet rows and the
    sentinel neighbour (index n_f) are left out.
    """
    dim = x.shape[1]
    shape = hierarchy.levels[0].shape
    n1, S, bits = int(np.prod(shape)), len(hierarchy.offsets), _bits(dim)
    coords, cid = _particle_cells(hierarchy, x)
    # one gather per pair: the neighbour's packed cell coordinates, -1 for a Dirichlet neighbour or an empty slot
    packed = jnp.sum(coords << jnp.asarray(bits * np.arange(dim - 1, -1, -1), jnp.int32), axis=1)
    code_j = jnp.concatenate([jnp.where(interior, packed, -1), jnp.full((1,), -1, jnp.int32)])[idx]
    coupled = interior[:, None] & (code_j >= 0)
    w = jnp.where(coupled, a, 0.0)  # interior-interior pair weights
    excess = jnp.where(interior, jnp.maximum(diag - ops.row_sum(w), 0.0), 0.0)
    entry = jnp.zeros(idx.shape, jnp.int32)
    for d in range(dim):  # stencil entry of the pair from the cell offset (clipped to the 3^dim stencil)
        c_j = (code_j >> (bits * (dim - 1 - d))) & ((1 << bits) - 1)
        entry = entry + (jnp.clip(c_j - coords[:, d:d + 1], -1, 1) + 1) * 3 ** (dim - 1 - d)
    # pairs inside a cell (centre entry) and pairs with zero weight drop out (segment id out of range)
    seg = jnp.where((entry == (S - 1) // 2) | (w == 0), n1 * S, cid[:, None] * S + entry)
    off = jax.ops.segment_sum(w.reshape(-1), seg.reshape(-1), num_segments=n1 * S).reshape(n1, S)
    off = _symmetrize(off, shape, hierarchy.offsets)
    excess1 = jax.ops.segment_sum(excess, cid, num_segments=n1)
    return cid, w, off, excess1


def _coarse_factor(hierarchy: GridHierarchy, off, excess, reg=1e-5):
    """The coarsest grid's Cholesky factor of the unit-diagonal scaling of A, shifted by ``reg`` (a row
    without excess, e.g. a region without Dirichlet rows, stays solvable), and the scaling; the
    identity if the factorisation is not finite (then the coarse solve is a Jacobi step)."""
    diag = excess + jnp.sum(off, axis=1)
    empty = diag <= 0  # (as on the other grids: decoupled, no correction; the scaling 0 does both)
    diag = jnp.where(empty, 1.0, diag)
    n = diag.shape[0]
    dense = jnp.zeros((n, n), diag.dtype).at[hierarchy.dense_rows, hierarchy.dense_cols].add(
        -off.reshape(-1)[hierarchy.dense_slots])
    s = jnp.where(empty, 0.0, 1.0 / jnp.sqrt(diag))
    scaled = s[:, None] * dense * s[None, :] + (1.0 + reg) * jnp.eye(n, dtype=diag.dtype)
    chol = jnp.linalg.cholesky(scaled)
    ok = jnp.all(jnp.isfinite(chol))
    return jnp.where(ok, chol, jnp.eye(n, dtype=diag.dtype)), s


def _coarse_solver(chol, s):
    """r -> A^-1 r on the coarsest grid (small) from its factor."""
    def solve(r):  # (explicit inverses were no faster: docs/history.md, pressure solve and multigrid)
        return s * jax.scipy.linalg.cho_solve((chol, True), s * r)

    return solve


class GridOperators(NamedTuple):
    """The grids' Galerkin operators of one pressure matrix (a pytree: it can be kept in the state and
    reused over the next steps, see ``grid_operators``): each particle's cell at assembly, the
    couplings (n_k, S) and excess (n_k,) of every grid level, finest first, and the coarsest grid's
    factor. Reused, they restrict by the cells they were assembled with, not by the particles' cells
    now: a particle that has since moved into the next cell stays in its old aggregate, so the coarse
    operator is still P^T A P for the current P and a matrix A only a few steps old (2-D dam break at
    dx = 5 mm, operators kept for 10 steps: 10.0 CG iterations per step, as when assembled every step;
    with the particles' current cells 19-21)."""

    cell: jnp.ndarray  # (n_f,) the finest grid's cell of each particle when they were assembled
    off: tuple
    excess: tuple
    chol: jnp.ndarray
    scale: jnp.ndarray
    iterations: jnp.ndarray = None  # () int32: CG iterations of the step that assembled them (-1: not known)
    worn: jnp.ndarray = None  # () bool: a later step needed clearly more iterations (``after_solve``)

    def is_empty(self):
        """True (traced) for ``empty_grid_operators``' placeholder."""
        return self.cell[0] < 0

    def after_solve(self, iterations, assembled):
        """These operators after a step that used them and took ``iterations`` CG iterations
        (``assembled``: they were assembled in that step): worn once a step takes more than 20 % (at
        least 2) more iterations than the one that assembled them."""
        base = jnp.where(assembled, iterations, self.iterations).astype(jnp.int32)
        worn = iterations > base + jnp.maximum(2, base // 5)
        return self._replace(iterations=base, worn=worn)


def grid_operators(hierarchy: GridHierarchy, x, idx, a, diag, interior) -> GridOperators:
    """Assemble every grid level's operator from the particle matrix (arguments as for
    ``multigrid_preconditioner``; not differentiated)."""
    x, a, diag, interior = (lax.stop_gradient(v) for v in (x, a, diag, interior))
    cid, _, off, excess = assemble_cells(hierarchy, x, idx, a, diag, interior)
    return _operators_below(hierarchy, cid, off, excess)


def _operators_below(hierarchy: GridHierarchy, cid, off, excess) -> GridOperators:
    """The operators of every grid level from the finest grid's (Galerkin, then the coarse factor)."""
    offs, excesses = [off], [excess]
    grids = hierarchy.levels
    for k, g in enumerate(grids[:-1]):
        off, excess = _galerkin(g, int(np.prod(grids[k + 1].shape)), off, excess)
        offs.append(off), excesses.append(excess)
    chol, scale = _coarse_factor(hierarchy, off, excess)
    return GridOperators(cid, tuple(offs), tuple(excesses), chol, scale, jnp.asarray(-1, jnp.int32), jnp.asarray(False))


def empty_grid_operators(hierarchy: GridHierarchy, n_particles: int, dtype=jnp.float32) -> GridOperators:
    """Placeholder operators of the right shapes for a state whose first step assembles its own: no
    couplings (no coarse correction: the particles' smoothing alone), and every cell -1 (``is_empty``
    says so)."""
    S = len(hierarchy.offsets)
    sizes = [int(np.prod(g.shape)) for g in hierarchy.levels]
    return GridOperators(jnp.full((n_particles,), -1, jnp.int32), tuple(jnp.zeros((n, S), dtype) for n in sizes),
                         tuple(jnp.zeros((n,), dtype) for n in sizes), jnp.eye(sizes[-1], dtype=dtype),
                         jnp.zeros((sizes[-1],), dtype), jnp.asarray(-1, jnp.int32), jnp.asarray(True))


# ---- the cycle -----------------------------------------------------------------------------------

class _Level(NamedTuple):
    """What the cycle needs on one level: its operator, Jacobi weights and the transfer to the next."""

    matvec: Callable
    winv: jnp.ndarray  # omega / diag (1 / diag on rows outside the coarse problem)
    restrict: Callable  # residual here -> right-hand side on the next coarser level
    prolong: Callable  # correction on the next coarser level -> here


def _grid_level(off, excess, shape, offsets, omega, restrict, prolong):
    diag = excess + jnp.sum(off, axis=1)
    # cells without interior particles: identity rows, decoupled, and no correction from them (with
    # operators kept from an earlier step, a particle that has since become interior may restrict
    # into such a cell: a correction of r_c there, unscaled, took the first steps of the 3.5 mm dam
    # break from 12 to 84 CG iterations)
    empty = diag <= 0
    diag = jnp.where(empty, 1.0, diag)

    def matvec(u):
        return diag * u - _couple(off, u, shape, offsets)

    return _Level(matvec, jnp.where(empty, 0.0, omega) / diag, restrict, prolong)


def _cycle(levels, coarse_solve, k, r, sweeps, theta, gamma):
    """One cycle on level k for the right-hand side r (zero initial guess); ``sweeps[k]`` smoothing
    sweeps before and after the coarse correction."""
    if k == len(levels):
        return coarse_solve(r)
    lv = levels[k]
    z = lv.winv * r
    for _ in range(sweeps[k] - 1):
        z = z + lv.winv * (r - lv.matvec(z))
    rc = lv.restrict(r - lv.matvec(z))
    zc = _cycle(levels, coarse_solve, k + 1, rc, sweeps, theta, gamma)
    if k + 1 < len(levels):  # W-cycle: the coarse cycle again on its own residual (stays symmetric)
        for _ in range(gamma - 1):
            zc = zc + _cycle(levels, coarse_solve, k + 1, rc - levels[k + 1].matvec(zc), sweeps, theta, gamma)
    z = z + theta * lv.prolong(zc)
    for _ in range(sweeps[k]):
        z = z + lv.winv * (r - lv.matvec(z))
    return z


def multigrid_preconditioner(hierarchy: GridHierarchy, x, idx, a, diag, interior, sweeps: int = 1,
                             omega: float = 1.0, theta: float = 1.8, cycle: str = "W", coarse_sweeps=None,
                             coarse_omega: float = 0.8, operators: GridOperators | None = None):
    """The preconditioner r -> z ~ A^-1 r for the pressure matrix of this step (see the module docstring).

    ``x`` (n_f, dim) positions, ``idx`` (n_f, K) neighbours (n_f = empty slot), ``a`` (n_f, K) >= 0
    symmetric pair coefficients, ``diag`` (n_f,) > 0, ``interior`` (n_f,) bool (False: Dirichlet row).
    ``sweeps`` Jacobi sweeps (weight ``omega``) before and after each coarse correction on the
    particles, ``coarse_sweeps`` (default ``sweeps``) with weight ``coarse_omega`` on the grids;
    ``theta`` in (0, 2) scales the coarse corrections; ``cycle`` "V" or "W". The result is symmetric
    positive definite when the Jacobi sweeps contract (omega < 2 / lambda_max(D^-1 A): about 1.3 for
    the SPH matrix, 1 for the grids, where lambda_max < 2) and theta < 2 (the W-cycle needs it).
    The defaults are the measured best (experiments/multigrid_check.py). The inputs are not
    differentiated (``stop_gradient``). ``operators``: the grids' operators (``grid_operators``) to
    use instead of assembling them from this matrix, e.g. those of an earlier step; the particle
    level always uses this matrix, so any operators (SPD) give a symmetric positive definite
    preconditioner, only a weaker one the more the matrix has changed. With ``operators`` given,
    ``a`` must already be zero for every pair of a Dirichlet row or with a Dirichlet neighbour (the
    step passes it so masked).
    """
    if cycle not in ("V", "W"):
        raise ValueError(f"cycle must be 'V' or 'W', got {cycle!r}")
    if not 0.0 < theta < 2.0:
        raise ValueError(f"theta must be in (0, 2), got {theta}")
    coarse_sweeps = sweeps if coarse_sweeps is None else coarse_sweeps
    if sweeps < 1 or coarse_sweeps < 1:
        raise ValueError(f"sweeps and coarse_sweeps must be >= 1, got {sweeps}, {coarse_sweeps}")
    x, a, diag, interior = (lax.stop_gradient(v) for v in (x, a, diag, interior))
    gamma = 2 if cycle == "W" else 1
    offsets = hierarchy.offsets
    n1 = int(np.prod(hierarchy.levels[0].shape))
    if operators is None:
        cid, w, off, excess = assemble_cells(hierarchy, x, idx, a, diag, interior)
        operators = _operators_below(hierarchy, cid, off, excess)
    else:  # the grids' operators given (e.g. kept from an earlier step), with the cells they were made for
        cid, w = operators.cell, a  # (already masked: see above)
        operators = jax.tree_util.tree_map(lax.stop_gradient, operators)

    # level 0: the particles (the matrix exactly as the solve sees it; a Dirichlet row has no weights)
    def matvec0(p):
        pj = jnp.concatenate([p, jnp.zeros((1,), p.dtype)])[idx]
        return diag * p - ops.row_sum(w * pj)

    levels = [_Level(
        matvec0,
        jnp.where(interior, omega, 1.0) / diag,  # a Dirichlet row is decoupled: solved exactly
        lambda r: jax.ops.segment_sum(jnp.where(interior, r, 0.0), cid, num_segments=n1),
        lambda zc: jnp.where(interior, zc[cid], 0.0),
    )]

    # grid levels: Galerkin 2^dim -> 1 down to the coarsest grid
    grids = hierarchy.levels
    for k, g in enumerate(grids[:-1]):
        n_c = int(np.prod(grids[k + 1].shape))
        parent = jnp.asarray(g.parent)
        restrict = (lambda par, n: lambda r: jax.ops.segment_sum(r, par, num_segments=n))(parent, n_c)
        prolong = (lambda par: lambda zc: zc[par])(parent)
        levels.append(_grid_level(operators.off[k], operators.excess[k], g.shape, offsets, coarse_omega, restrict, prolong))
    coarse_solve = _coarse_solver(operators.chol, operators.scale)
    per_level = (sweeps,) + (coarse_sweeps,) * (len(levels) - 1)

    def precond(r):
        return _cycle(levels, coarse_solve, 0, r, per_level, theta, gamma)

    return precond


__all__ = ["GridHierarchy", "GridLevel", "GridOperators", "make_grid_hierarchy", "multigrid_preconditioner", "grid_operators",
           "empty_grid_operators", "assemble_cells", "stencil_offsets"]
