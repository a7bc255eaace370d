"""The pressure solve: preconditioned conjugate gradients (Jacobi, or a given preconditioner such as
``jisph.multigrid``) with warm start.

``solve(matvec, b, x0, diag, ...)`` solves A x = b for a symmetric positive definite A given as a
matrix-free ``matvec``. It is our own PCG (a ``lax.while_loop``) rather than
``jax.scipy.sparse.linalg.cg`` so that it reports what that one does not: the iteration count and the
true relative residual |b - A x| / |b|, checked after the loop. It is wrapped in
``lax.custom_linear_solve``, so reverse- and forward-mode derivatives are obtained implicitly, by a
second CG solve with the same (symmetric) operator; they are right only if both solves converge.

Pass the positive operator (A = -Laplacian): CG needs p^T A p > 0 and would otherwise stall.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import jax.scipy.sparse.linalg  # noqa: F401 (solve_jax_scipy)
from jax import lax


class SolveInfo(NamedTuple):
    iterations: jnp.ndarray  # int32
    residual: jnp.ndarray  # relative residual |b - A x| / max(|b|, tiny)


def _pcg(matvec, b, x0, inv_diag, tol, atol, maxiter, precond=None):
    """PCG from x0; the preconditioner is ``precond`` (r -> z, symmetric positive definite) or, if None,
    Jacobi (z = inv_diag * r)."""
    if precond is None:
        def precond(r):
            return inv_diag * r

    bnorm = jnp.sqrt(jnp.vdot(b, b))
    thresh = jnp.maximum(tol * bnorm, atol)
    r0 = b - matvec(x0)
    z0 = precond(r0)
    rz0 = jnp.vdot(r0, z0)

    def cond(c):
        x, r, z, d, rz, k = c
        return (jnp.sqrt(jnp.vdot(r, r)) > thresh) & (k < maxiter)

    def body(c):
        x, r, z, d, rz, k = c
        ad = matvec(d)
        dad = jnp.vdot(d, ad)
        alpha = rz / jnp.where(dad > 0, dad, 1.0)
        alpha = jnp.where(dad > 0, alpha, 0.0)  # breakdown: stop moving (residual check reports it)
        x = x + alpha * d
        r = r - alpha * ad
        z = precond(r)
        rz_new = jnp.vdot(r, z)
        beta = rz_new / jnp.where(rz != 0, rz, 1.0)
        d = z + beta * d
        k = jnp.where(dad > 0, k + 1, maxiter)
        return x, r, z, d, rz_new, k

    x, r, *_, k = lax.while_loop(cond, body, (x0, r0, z0, z0, rz0, jnp.asarray(0, jnp.int32)))
    true_r = b - matvec(x)
    res = jnp.sqrt(jnp.vdot(true_r, true_r)) / jnp.maximum(bnorm, jnp.finfo(b.dtype).tiny)
    return x, SolveInfo(k, res)


def solve(matvec, b, x0, diag, tol=1e-6, atol=0.0, maxiter=1000, precond=None):
    """Solve A x = b (A symmetric positive definite, ``diag`` its diagonal for Jacobi).

    ``precond``: optional preconditioner r -> z (a fixed symmetric positive definite operator, e.g.
    ``jisph.multigrid.multigrid_preconditioner``), used by the forward and the transpose solve; None:
    Jacobi with ``diag``. It is not differentiated (build it from ``stop_gradient`` inputs).
    Returns (x, SolveInfo). Differentiable in b and in anything ``matvec`` closes over.
    """
    inv_diag = 1.0 / jnp.where(diag > 0, diag, 1.0)
    inv_diag = lax.stop_gradient(inv_diag)
    x0 = lax.stop_gradient(x0)

    def _solve(mv, rhs):
        return _pcg(mv, rhs, x0, inv_diag, tol, atol, maxiter, precond)

    def _solve_t(mv, rhs):  # the adjoint solve starts from zero
        return _pcg(mv, rhs, jnp.zeros_like(rhs), inv_diag, tol, atol, maxiter, precond)

    x, info = lax.custom_linear_solve(matvec, b, solve=_solve, transpose_solve=_solve_t, symmetric=True, has_aux=True)
    return x, info


def solve_jax_scipy(matvec, b, x0, diag, tol=1e-6, atol=0.0, maxiter=1000, precond=None):
    """The same solve by ``jax.scipy.sparse.linalg.cg`` (the project design's named solver), with the
    same stopping rule (|r| <= max(tol |b|, atol)), preconditioner (Jacobi with ``diag`` if None) and
    warm start. Its derivative is implicit as for ``solve``, the adjoint solve again by that cg but
    from zero: called plainly, that library's own derivative restarts the adjoint solve from the
    forward warm start (a pressure, Pa, against a cotangent), and on a dam break's first 6 steps its
    d(loss)/d(h/dx) was 6.5e-6 off the central difference against 5e-9 for ``solve`` (float64, tol
    1e-12). It does not count its iterations: SolveInfo.iterations is -1; the true relative residual
    is computed after the solve as for ``solve``. tests/test_pressure.py checks it against ``solve``."""
    inv_diag = lax.stop_gradient(1.0 / jnp.where(diag > 0, diag, 1.0))
    m = precond if precond is not None else (lambda r: inv_diag * r)
    x0 = lax.stop_gradient(x0)

    def cg(mv, rhs, start):
        x, _ = jax.scipy.sparse.linalg.cg(mv, rhs, x0=start, tol=tol, atol=atol, maxiter=maxiter, M=m)
        r = rhs - mv(x)
        res = jnp.sqrt(jnp.vdot(r, r)) / jnp.maximum(jnp.sqrt(jnp.vdot(rhs, rhs)), jnp.finfo(rhs.dtype).tiny)
        return x, SolveInfo(jnp.asarray(-1, jnp.int32), res)

    return lax.custom_linear_solve(matvec, b, solve=lambda mv, rhs: cg(mv, rhs, x0),
                                   transpose_solve=lambda mv, rhs: cg(mv, rhs, jnp.zeros_like(rhs)),
                                   symmetric=True, has_aux=True)


SOLVERS = {"pcg": solve, "jax_scipy": solve_jax_scipy}


__all__ = ["solve", "solve_jax_scipy", "SOLVERS", "SolveInfo"]
