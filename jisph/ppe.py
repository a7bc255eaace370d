"""The pressure Poisson equation (docs/method.md step 4): its source, the assembly of the system,
the preconditioner with its refresh policy, and the solve closure a wall treatment calls."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from . import multigrid, pressure
from . import operators as ops

PRECONDITIONERS = ("multigrid", "jacobi")


@dataclass(frozen=True)
class PressureOptions:
    """tol, maxiter: relative residual target and iteration cap of each CG solve.
    preconditioner: ``"multigrid"`` (aggregation W-cycle on background cells, ``jisph.multigrid``) or
    ``"jacobi"`` (the diagonal: one mat-vec an iteration, the benchmark's floor).
    multigrid_refresh: the multigrid's grid operators are assembled at most this many steps apart
    (and at the step after one whose CG iterations exceeded those of the assembling step by 20 %, at
    least 2) and kept in ``State.multigrid`` in between; the particle level always uses the step's
    own matrix, so the solve converges to the same tolerance and only the iteration count changes
    (1: every step; 2-D dam break at dx = 5 mm to t* 7: 10 took 191 s, 12.5 CG iterations per step,
    against 200-203 s, 11.9, with 1).
    solver: ``"pcg"`` (the own PCG loop, ``jisph.pressure.solve``: it counts its iterations) or
    ``"jax_scipy"`` (``jax.scipy.sparse.linalg.cg`` with the same tolerance and preconditioner; it
    reports -1 iterations, so the multigrid's operators are then re-assembled every
    ``multigrid_refresh`` steps only)."""

    tol: float = 1e-5
    maxiter: int = 500
    preconditioner: str = "multigrid"
    multigrid_refresh: int = 10
    solver: str = "pcg"

    def __post_init__(self):
        if self.preconditioner not in PRECONDITIONERS:
            raise ValueError(f"ppe.preconditioner = {self.preconditioner!r} is not one of {list(PRECONDITIONERS)}")
        if self.solver not in pressure.SOLVERS:
            raise ValueError(f"ppe.solver = {self.solver!r} is not one of {list(pressure.SOLVERS)}")
        if not (self.tol > 0 and self.tol < 1):
            raise ValueError(f"ppe.tol must be in (0, 1), got {self.tol}")
        # both are int32 inside the compiled step (3e9 overflowed there)
        if not (isinstance(self.maxiter, int) and 1 <= self.maxiter <= 100_000):
            raise ValueError(f"ppe.maxiter must be an integer in [1, 100000], got {self.maxiter!r}")
        if not (isinstance(self.multigrid_refresh, int) and 1 <= self.multigrid_refresh <= 1_000_000):
            raise ValueError(f"ppe.multigrid_refresh must be an integer in [1, 1000000], got {self.multigrid_refresh!r}")


class System(NamedTuple):
    """The step's PPE: interior rows solve diag p - sum_j a_ij p_j = rhs; Dirichlet rows diag p = diag p_surf."""

    interior: jnp.ndarray  # (n,) bool
    diag_f: jnp.ndarray  # sum of the fluid coefficients a_ij
    aw_sum: jnp.ndarray  # sum of the wall coefficients a_iw
    diag: jnp.ndarray
    a_int: jnp.ndarray  # (n, K) couplings of interior rows to interior neighbours
    rhs_fixed: jnp.ndarray  # the right-hand side without the walls' part
    p_surface: jnp.ndarray

    def matvec(self, idx_fluid, pv):
        return self.diag * pv - ops.row_sum(self.a_int * ops.gather(pv, idx_fluid))


def source(fp, u_star, ratio, rho0, dt, relaxation_time):
    """(rho0/dt) div u* + alpha rho0 (1 - rho/rho_lattice) / dt^2, alpha = (dt / tau)^2 (Asai et al. 2012)."""
    div_star = ops.divergence(fp.pairs, fp.v_fluid, u_star, ops.gather(u_star, fp.idx_fluid_only))
    alpha = (dt / relaxation_time) ** 2
    return (rho0 / dt) * div_star + alpha * rho0 * (1.0 - ratio) / dt**2


def assemble(fp, surf, a_all, a_f, aw_sum, wall_diagonal, src, p_prev, g, rho0, dx, dt, sound_speed) -> System:
    """The matrix and the fixed part of the right-hand side; ``wall_diagonal(aw_sum)`` is the wall
    treatment's part of the diagonal."""
    interior = ~surf.surface
    interior_j = ops.gather(interior, fp.idx_fluid_only) & fp.is_fluid_j
    surface_j = ops.gather(surf.surface, fp.idx_fluid_only) & fp.is_fluid_j
    p_surf_j = ops.gather(surf.p_surface, fp.idx_fluid_only)
    diag_f = ops.row_sum(a_f)
    diag = diag_f + wall_diagonal(aw_sum)
    diag = diag + 1e-6 * (diag_f + aw_sum)  # a tiny shift (1e-6 of sum_j a_ij): no row is exactly singular
    # a Dirichlet row is diag p = diag p_surf; a row without neighbours gets the scale 1/dx^2 (a floor
    # of 1e-30 overflowed the adjoint solve's derivative in float32)
    diag = jnp.where(interior, diag, jnp.maximum(diag, 1.0 / dx**2))
    rhs_fixed = -src + ops.row_sum(a_f * jnp.where(surface_j, p_surf_j, 0.0))
    # Hydrostatic consistency: the discrete Laplacian sum_j a_ij (p_i - p_j) of a linear field is
    # rho0 g . sum_j a_ij x_ij, zero only where the support (fluid and wall volumes) is symmetric.
    # Beside a wall off the grid it is not, and the hydrostatic field was not the solution of the
    # still water's PPE (2-D disc, dx 10 mm, first step: 450 Pa off against rho0 g dx = 98 Pa).
    # Adding the term back makes p = p_surf + rho0 g.(x - x_surface) an exact solution of the
    # discrete system for any arrangement of particles (docs/method.md step 4).
    m1 = ops.pair_sum(a_all, fp.pairs.xij)
    rhs_fixed = rhs_fixed + rho0 * jnp.sum(m1 * g, -1)
    # slight compressibility (Params.sound_speed; 0 when infinite): -lap p + p / (c dt)^2 = ... + p^n / (c dt)^2
    kappa = (1.0 / sound_speed / dt) ** 2  # written so that d/dc is 0, not 0 * inf, at c = inf
    diag = jnp.where(interior, diag + kappa, diag)
    rhs_fixed = rhs_fixed + jnp.where(interior, kappa * p_prev, 0.0)
    # the couplings of interior rows to interior neighbours, masked once (not in every mat-vec)
    a_int = jnp.where(interior[:, None] & interior_j, a_f, 0.0)
    return System(interior, diag_f, aw_sum, diag, a_int, rhs_fixed, surf.p_surface)


class Preconditioner(NamedTuple):
    apply: Callable | None  # None: Jacobi (inside pressure.solve)
    operators: object  # the grids' operators used this step (kept in the state), or None
    assembled: jnp.ndarray  # bool: assembled this step
    kept: bool  # the operators are kept between steps


def preconditioner(options: PressureOptions, grids, x, idx_fluid, system: System, state) -> Preconditioner:
    """The multigrid from this step's matrix (not differentiated): the grids' part at most
    ``multigrid_refresh`` steps apart and after a step that wore it, kept in the state between."""
    if grids is None:
        return Preconditioner(None, None, jnp.asarray(False), False)

    def assemble_grids():
        return multigrid.grid_operators(grids, x, idx_fluid, system.a_int, system.diag, system.interior)

    kept = options.multigrid_refresh > 1 and state.multigrid is not None  # (a state built without them: every step)
    if kept:
        m = state.multigrid
        due = (state.step % options.multigrid_refresh == 0) | m.is_empty() | m.worn
        grid_ops = jax.lax.cond(due, assemble_grids, lambda: m)
    else:
        grid_ops, due = assemble_grids(), jnp.asarray(True)
    apply = multigrid.multigrid_preconditioner(grids, x, idx_fluid, system.a_int, system.diag, system.interior,
                                               operators=grid_ops)
    return Preconditioner(apply, grid_ops, due, kept)


def solver(options: PressureOptions, system: System, idx_fluid, precond: Preconditioner, closed=False):
    """solve(rhs, p0) -> (p, SolveInfo): CG on the interior rows, the Dirichlet rows set. ``closed``
    (no free surface: the matrix is singular but for its 1e-6 shift, its null space the constants):
    the right-hand side's mean is removed, so that the pressure's level stays that of the warm start
    instead of mean(rhs) / (1e-6 diag)."""

    def matvec(pv):
        return system.matvec(idx_fluid, pv)

    def solve(rhs, p0):
        b = jnp.where(system.interior, rhs, system.diag * system.p_surface)
        if closed:
            b = b - jnp.mean(b)
        return pressure.SOLVERS[options.solver](matvec, b, p0, system.diag, tol=options.tol, maxiter=options.maxiter,
                              precond=precond.apply)

    return solve


def kept_operators(precond: Preconditioner, iterations, state):
    """What the state keeps of the preconditioner after the step."""
    return precond.operators.after_solve(iterations, precond.assembled) if precond.kept else state.multigrid
