"""Pairwise SPH operators as small pure functions over a dense neighbour table.

Everything works on a ``Pairs`` table built once per step: for each row i (a particle or a marker
point) its neighbours j, padded to a fixed width K. Index ``n`` (= number of points) marks padding; a
padded entry has ``mask`` False and contributes nothing. Operators take per-point arrays (shape
``(n, ...)``), or already paired values (shape ``(n, K, ...)``) where a neighbour's value depends on the
pair (wall pressures seen by one fluid particle).

Conventions: x_ij = x_i - x_j, r = |x_ij|, grad W_ij = W'(r) x_ij / r (gradient with respect to x_i).
V_j is the volume of point j (m_j / rho_j, or dx^dim).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .kernels import Kernel
from .space import displacement


class Pairs(NamedTuple):
    idx: jnp.ndarray  # (n, K) neighbour indices, n = padding
    mask: jnp.ndarray  # (n, K) bool: real neighbour within the kernel support
    xij: jnp.ndarray  # (n, K, dim)
    r: jnp.ndarray  # (n, K)
    w: jnp.ndarray  # (n, K) W(r_ij, h)
    gradw: jnp.ndarray  # (n, K, dim) grad_i W_ij
    f: jnp.ndarray  # (n, K) F_ij = -x_ij . grad W_ij / (r^2 + eta^2) >= 0


def gather(values, idx):
    """values[j] for each neighbour slot, with zeros for padding (index n)."""
    pad = jnp.zeros((1,) + values.shape[1:], values.dtype)
    return jnp.concatenate([values, pad], axis=0)[idx]


def pairs(xi, points, idx, kernel: Kernel, h, valid=None, space=None):
    """Pair geometry between row points ``xi`` (n, dim) and their neighbours ``points[idx]``.

    ``idx`` (n, K) indexes ``points``; entries >= len(points) are padding. ``valid`` (n, K) optionally
    restricts which neighbours count (e.g. fluid only). ``space``: a periodic ``jisph.space.Space``
    (pair vectors by the minimum image), or None (free space).
    """
    xj = gather(points, idx)
    xij = displacement(space, xi[:, None, :], xj)
    real = idx < points.shape[0]
    valid = real if valid is None else (real & valid)
    r2 = jnp.sum(xij**2, axis=-1)
    r2 = jnp.where(valid, r2, 1.0)  # keep sqrt finite and differentiable on padding
    r = jnp.sqrt(jnp.maximum(r2, 1e-30))
    mask = valid & (r < kernel.support * h)
    w = jnp.where(mask, kernel.w(r, h), 0.0)
    dw = jnp.where(mask, kernel.dw(r, h), 0.0)
    gradw = (dw / r)[..., None] * xij
    eta2 = (0.1 * h) ** 2
    f = -dw * r / (r2 + eta2)
    return Pairs(idx, mask, xij, r, w, gradw, jnp.where(mask, f, 0.0))


def row_sum(values):
    """sum over the neighbour axis (axis 1) of paired scalars (n, K).

    Summed in slices of at most 32 slots: XLA:CPU rewrites a longer row reduction into a
    reduce-window that pads it to a multiple of 32 and is not fused with the product feeding it
    (K = 40: a mat-vec of the pressure operator took 0.71 ms at 14.7k rows, in two slices 0.45 ms).
    Paired vectors (n, K, dim) go through ``pair_sum`` (a contraction) instead: reducing the middle
    axis of those is slower still.
    """
    k = values.shape[1]
    if k <= 32:
        return jnp.sum(values, axis=1)
    parts = -(-k // 32)
    width = -(-k // parts)
    total = jnp.sum(values[:, :width], axis=1)
    for start in range(width, k, width):
        total = total + jnp.sum(values[:, start:start + width], axis=1)
    return total


def pair_sum(weights, vectors):
    """sum_j weights_ij vectors_ij for weights (n, K) and paired vectors (n, K, ...)."""
    return jnp.einsum("nk,nk...->n...", weights, vectors)


def density(p: Pairs, mass_j, self_mass, w0):
    """Summation density rho_i = m_i W(0) + sum_j m_j W_ij (kg/m^dim)."""
    return self_mass * w0 + row_sum(p.w * mass_j)


def shepard(p: Pairs, vj, fj, self_weight=None, fi=None):
    """Shepard (zeroth-order corrected) interpolation sum_j f_j W V / sum_j W V.

    ``fj`` are paired values (n, K, ...). Optionally include the row's own value with ``self_weight``.
    Returns (value, completeness) where completeness = sum_j W_ij V_j.
    """
    wv = p.w * vj
    num = pair_sum(wv, fj)
    den = row_sum(wv)
    if self_weight is not None:
        num = num + self_weight[..., None] * fi if fi.ndim > 1 else num + self_weight * fi
        den = den + self_weight
    safe = jnp.where(den > 0, den, 1.0)
    val = num / (safe[..., None] if num.ndim > 1 else safe)
    return val, den


def divergence(p: Pairs, vj, ui, uj):
    """div u_i = sum_j V_j (u_j - u_i) . grad W_ij (difference form: exact for constant fields)."""
    duij = uj - ui[:, None, :]
    return row_sum(vj * jnp.sum(duij * p.gradw, axis=-1))


def position_divergence(p: Pairs, vj):
    """div r = -sum_j V_j x_ij . grad W_ij: about dim inside the fluid, lower at a free surface."""
    return -row_sum(vj * jnp.sum(p.xij * p.gradw, axis=-1))


def small_det(b):
    """Determinants of a batch of 2x2 or 3x3 matrices (closed form: LAPACK's batched LU costs about
    1 us per 2x2 matrix on a CPU, 10-20 times the arithmetic)."""
    if b.shape[-1] == 2:
        return b[..., 0, 0] * b[..., 1, 1] - b[..., 0, 1] * b[..., 1, 0]
    return (b[..., 0, 0] * (b[..., 1, 1] * b[..., 2, 2] - b[..., 1, 2] * b[..., 2, 1])
            - b[..., 0, 1] * (b[..., 1, 0] * b[..., 2, 2] - b[..., 1, 2] * b[..., 2, 0])
            + b[..., 0, 2] * (b[..., 1, 0] * b[..., 2, 1] - b[..., 1, 1] * b[..., 2, 0]))


def small_inv(b):
    """Inverses of a batch of non-singular 2x2 or 3x3 matrices: adjugate / determinant."""
    det = small_det(b)
    if b.shape[-1] == 2:
        adj = jnp.stack([jnp.stack([b[..., 1, 1], -b[..., 0, 1]], -1),
                         jnp.stack([-b[..., 1, 0], b[..., 0, 0]], -1)], -2)
    else:
        c = lambda i, j: b[..., i, j]  # noqa: E731
        adj = jnp.stack([
            jnp.stack([c(1, 1) * c(2, 2) - c(1, 2) * c(2, 1), c(0, 2) * c(2, 1) - c(0, 1) * c(2, 2),
                       c(0, 1) * c(1, 2) - c(0, 2) * c(1, 1)], -1),
            jnp.stack([c(1, 2) * c(2, 0) - c(1, 0) * c(2, 2), c(0, 0) * c(2, 2) - c(0, 2) * c(2, 0),
                       c(0, 2) * c(1, 0) - c(0, 0) * c(1, 2)], -1),
            jnp.stack([c(1, 0) * c(2, 1) - c(1, 1) * c(2, 0), c(0, 1) * c(2, 0) - c(0, 0) * c(2, 1),
                       c(0, 0) * c(1, 1) - c(0, 1) * c(1, 0)], -1)], -2)
    return adj / det[..., None, None]


def symmetric_eigenvalues(b):
    """Eigenvalues, descending, of a batch of symmetric 2x2 or 3x3 matrices (closed form; in 3-D the
    trigonometric solution of the characteristic cubic, Smith 1961). Accurate to about sqrt(eps)
    times the eigenvalues' spread where two of them nearly coincide."""
    dim = b.shape[-1]
    if dim == 2:
        m = 0.5 * (b[..., 0, 0] + b[..., 1, 1])
        d = jnp.sqrt((0.5 * (b[..., 0, 0] - b[..., 1, 1])) ** 2 + b[..., 0, 1] ** 2)
        return jnp.stack([m + d, m - d], -1)
    q = jnp.trace(b, axis1=-2, axis2=-1) / 3.0
    off = b[..., 0, 1] ** 2 + b[..., 0, 2] ** 2 + b[..., 1, 2] ** 2
    diag = (b[..., 0, 0] - q) ** 2 + (b[..., 1, 1] - q) ** 2 + (b[..., 2, 2] - q) ** 2
    p = jnp.sqrt((diag + 2.0 * off) / 6.0)
    p_safe = jnp.where(p > 0, p, 1.0)  # an isotropic matrix: all three equal q
    bb = (b - q[..., None, None] * jnp.eye(3, dtype=b.dtype)) / p_safe[..., None, None]
    r = jnp.clip(0.5 * small_det(bb), -1.0, 1.0)
    phi = jnp.arccos(r) / 3.0
    l1 = q + 2.0 * p * jnp.cos(phi)
    l3 = q + 2.0 * p * jnp.cos(phi + 2.0 * math.pi / 3.0)
    return jnp.stack([l1, 3.0 * q - l1 - l3, l3], -1)


def floor_eigenvalues(b, floor):
    """The symmetric matrices ``b`` (batch of 2x2 or 3x3) with every eigenvalue below ``floor``
    raised to it, eigenvectors kept: sum_i max(lambda_i, floor) P_i, the projectors P_i from
    Sylvester's formula (no eigenvectors needed; in every case used the eigenvalues in a projector's
    denominator differ, one being >= floor and the other < floor)."""
    lam = symmetric_eigenvalues(b)
    dim = b.shape[-1]
    eye = jnp.eye(dim, dtype=b.dtype)
    shift = lambda k: b - lam[..., k, None, None] * eye  # noqa: E731
    c = jnp.asarray(floor, b.dtype)

    def ratio(num, den):  # den is 0 only in branches not taken
        return num / jnp.where(den != 0, den, 1.0)

    if dim == 2:
        # lambda_1 >= floor > lambda_2: raise the second; both below: floor * I
        p2 = ratio(1.0, lam[..., 1] - lam[..., 0])[..., None, None] * shift(0)
        one = b + (c - lam[..., 1])[..., None, None] * p2
        out = jnp.where((lam[..., 1] >= c)[..., None, None], b, one)
        return jnp.where((lam[..., 0] < c)[..., None, None], c * eye, out)
    # 3-D: the smallest below floor, two below floor, or all three
    p3 = ratio(1.0, (lam[..., 2] - lam[..., 0]) * (lam[..., 2] - lam[..., 1]))[..., None, None] * (shift(0) @ shift(1))
    p1 = ratio(1.0, (lam[..., 0] - lam[..., 1]) * (lam[..., 0] - lam[..., 2]))[..., None, None] * (shift(1) @ shift(2))
    one = b + (c - lam[..., 2])[..., None, None] * p3
    two = c * eye + (lam[..., 0] - c)[..., None, None] * p1
    out = jnp.where((lam[..., 2] >= c)[..., None, None], b, one)
    out = jnp.where((lam[..., 1] < c)[..., None, None], two, out)
    return jnp.where((lam[..., 0] < c)[..., None, None], c * eye, out)


def renormalisation(p: Pairs, vj, det_min=1e-3, max_gain=None):
    """Gradient correction matrices L_i = [sum_j V_j (x_j - x_i) (x) grad W_ij]^-1.

    With L_i, ``gradient`` is exact for linear fields wherever the support is not degenerate. Where the
    moment matrix is nearly singular (|det| < det_min, isolated particles) the identity is used.
    ``max_gain``: if given, the eigenvalues of the moment matrix (symmetric and positive
    semi-definite for a radial kernel) are floored at 1 / max_gain before inverting, so L_i amplifies
    no direction more than max_gain times (a full support has eigenvalues 1, a flat free surface
    about 1/2); sparse supports are then only partly corrected.
    """
    b = jnp.einsum("nk,nkd,nke->nde", vj, -p.xij, p.gradw)
    b = 0.5 * (b + jnp.swapaxes(b, -1, -2))  # symmetric to round-off already
    dim = b.shape[-1]
    eye = jnp.eye(dim, dtype=b.dtype)
    if max_gain is not None:
        # the lift to the floor from a constant copy (not differentiated: the eigenvalues'
        # derivative is undefined at equal eigenvalues, as in every full support), added to b itself:
        # exact, and differentiable, where it is not active
        b0 = jax.lax.stop_gradient(b)
        return small_inv(b + jax.lax.stop_gradient(floor_eigenvalues(b0, 1.0 / max_gain) - b0))
    det = small_det(b)
    ok = jnp.abs(det) > det_min
    b_safe = jnp.where(ok[:, None, None], b, eye)
    return jnp.where(ok[:, None, None], small_inv(b_safe), eye)


def gradient(p: Pairs, vj, fi, fj, L=None):
    """grad f_i = [L_i] sum_j V_j (f_j - f_i) grad W_ij for scalar f (paired fj of shape (n, K))."""
    g = jnp.einsum("nk,nkd->nd", vj * (fj - fi[:, None]), p.gradw)
    return g if L is None else renormalised(L, g)


def renormalised(L, g):
    """L g per row: the renormalisation (``renormalisation``) applied to a gradient sum (n, dim)."""
    return jnp.einsum("nde,ne->nd", L, g)


def vector_gradient(p: Pairs, vj, ui, uj, L=None):
    """grad u_i (n, dim, dim), entry [a, b] = d u_a / d x_b, same form as ``gradient`` per component."""
    g = jnp.einsum("nk,nka,nkb->nab", vj, uj - ui[:, None, :], p.gradw)
    if L is not None:
        g = jnp.einsum("nbc,nac->nab", L, g)
    return g


def concentration_gradient(p: Pairs, vj):
    """grad C_i = sum_j V_j grad W_ij (points towards higher particle concentration)."""
    return jnp.einsum("nk,nkd->nd", vj, p.gradw)


def laplacian(a, fi, fj):
    """lap f_i = sum_j a_ij (f_j - f_i) for scalar (n,) or vector (n, dim) fields."""
    if fi.ndim == 1:
        return row_sum(a * (fj - fi[:, None]))
    return jnp.einsum("nk,nkd->nd", a, fj - fi[:, None, :])


def mls_linear(p: Pairs, vj, fj, ridge=1e-6):
    """Linear moving-least-squares value of f at each row point (exact for linear fields).

    Solves the weighted least-squares fit f(x) ~ c0 + c.(x - x_i) with weights W_ij V_j and returns c0.
    Returns (value, completeness).
    """
    dim = p.xij.shape[-1]
    # the linear basis scaled by the support radius, so the moment matrix is well conditioned
    scale = jnp.maximum(jnp.max(jnp.where(p.mask, p.r, 0.0)), 1e-30)
    basis = jnp.concatenate([jnp.ones(p.r.shape + (1,), p.xij.dtype), -p.xij / scale], axis=-1)  # (n,K,1+dim)
    wv = p.w * vj
    m = jnp.einsum("nk,nka,nkb->nab", wv, basis, basis)
    m = m + ridge * jnp.eye(dim + 1, dtype=m.dtype) * jnp.maximum(jnp.trace(m, axis1=1, axis2=2), 1e-30)[:, None, None] / (dim + 1)
    rhs = jnp.einsum("nk,nka,nk->na", wv, basis, fj)
    c = jnp.linalg.solve(m, rhs[..., None])[..., 0]
    return c[:, 0], row_sum(wv)


def max_over_neighbors(p: Pairs, flag_j):
    """True where any real neighbour has the flag (e.g. 'next to the free surface')."""
    return jnp.any(p.mask & flag_j, axis=1)


__all__ = [
    "Pairs",
    "gather",
    "pairs",
    "row_sum",
    "pair_sum",
    "density",
    "shepard",
    "divergence",
    "position_divergence",
    "renormalisation",
    "renormalised",
    "small_det",
    "small_inv",
    "symmetric_eigenvalues",
    "floor_eigenvalues",
    "gradient",
    "vector_gradient",
    "concentration_gradient",
    "laplacian",
    "mls_linear",
    "max_over_neighbors",
]
