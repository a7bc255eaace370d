import jax.numpy as jnp
import numpy as np
import pytest

from jisph import operators as ops
from jisph.geometry import lattice
from jisph.kernels import get_kernel
from jisph.neighbors import make_neighbor_search

DX = 0.01


def _cloud(dim, jitter, seed=0):
    rng = np.random.default_rng(seed)
    n = 16 if dim == 2 else 9
    pts = lattice(np.zeros(dim), np.full(dim, n * DX), DX)
    pts = pts + rng.uniform(-jitter, jitter, pts.shape) * DX
    return pts


def _pairs(pts, h):
    k = get_kernel("wendland_c2", pts.shape[1])
    search = make_neighbor_search(pts.min(0), pts.max(0), 2 * h, 0.1 * DX)
    nbrs = search.allocate(jnp.asarray(pts))
    x = jnp.asarray(pts)
    return ops.pairs(x, x, nbrs.idx, k, h), k


def _interior(pts, h):
    lo, hi = pts.min(0) + 2.2 * h, pts.max(0) - 2.2 * h
    return np.all((pts > lo) & (pts < hi), axis=1)


@pytest.mark.parametrize("dim,jitter", [(2, 0.0), (2, 0.1), (3, 0.0)])
def test_renormalised_gradient_exact_for_linear(dim, jitter):
    pts = _cloud(dim, jitter)
    h = 1.3 * DX
    p, _ = _pairs(pts, h)
    v = jnp.where(p.mask, DX**dim, 0.0)
    c = np.arange(1, dim + 1) * 3.0
    f = jnp.asarray(pts @ c + 2.0)
    L = ops.renormalisation(p, v)
    g = np.asarray(ops.gradient(p, v, f, ops.gather(f, p.idx), L))
    inner = _interior(pts, h)
    np.testing.assert_allclose(g[inner], np.broadcast_to(c, g[inner].shape), rtol=1e-4)
    # even at the cloud's edge (one-sided support) the renormalised gradient stays exact
    np.testing.assert_allclose(g, np.broadcast_to(c, g.shape), rtol=1e-3)


def test_renormalised_vector_gradient_exact_for_linear_velocity():
    pts = _cloud(2, 0.1, seed=3)  # jittered: the moment matrices are not symmetric
    h = 1.3 * DX
    p, _ = _pairs(pts, h)
    v = jnp.where(p.mask, DX**2, 0.0)
    A = np.array([[1.0, 2.0], [-3.0, 0.5]])
    u = jnp.asarray(pts @ A.T)
    g = np.asarray(ops.vector_gradient(p, v, u, ops.gather(u, p.idx), ops.renormalisation(p, v)))
    np.testing.assert_allclose(g, np.broadcast_to(A, g.shape), rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize("dim", [2, 3])
def test_divergence_and_laplacian_in_the_interior(dim):
    pts = _cloud(dim, 0.0)
    h = 1.3 * DX
    p, _ = _pairs(pts, h)
    v = jnp.where(p.mask, DX**dim, 0.0)
    inner = _interior(pts, h)
    A = np.arange(1, dim * dim + 1, dtype=float).reshape(dim, dim)
    u = jnp.asarray(pts @ A.T)
    div = np.asarray(ops.divergence(p, v, u, ops.gather(u, p.idx)))
    # plain SPH divergence carries the lattice moment error of the kernel (2.6 % at h = 1.3 dx)
    np.testing.assert_allclose(div[inner], np.trace(A), rtol=0.04)
    f = jnp.asarray(np.sum(pts**2, axis=1))
    a = 2.0 * v * p.f
    lap = np.asarray(ops.laplacian(a, f, ops.gather(f, p.idx)))
    np.testing.assert_allclose(lap[inner], 2.0 * dim, rtol=0.05)  # same lattice moment error (3.7 %)
    # constants: zero divergence, zero Laplacian, Shepard reproduces them, div r ~ dim
    one = jnp.ones_like(f)
    assert np.max(np.abs(np.asarray(ops.laplacian(a, one, ops.gather(one, p.idx))))) < 1e-6
    val, _ = ops.shepard(p, v, ops.gather(one * 7.0, p.idx))
    np.testing.assert_allclose(np.asarray(val), 7.0, rtol=1e-6)
    divr = np.asarray(ops.position_divergence(p, v))
    np.testing.assert_allclose(divr[inner], dim, rtol=0.04)


def test_linear_mls_exact_at_one_sided_points():
    pts = _cloud(2, 0.1)
    h = 1.3 * DX
    k = get_kernel("wendland_c2", 2)
    # probe points just outside the cloud's lower edge: support is one-sided
    probes = np.stack([np.linspace(0.05, 0.11, 5), np.full(5, -0.3 * DX)], -1)
    allp = np.concatenate([pts, probes])
    search = make_neighbor_search(allp.min(0), allp.max(0), 2 * h, 0.1 * DX)
    nbrs = search.allocate(jnp.asarray(allp))
    n = len(pts)
    idx = nbrs.idx[n:]
    p = ops.pairs(jnp.asarray(probes), jnp.asarray(allp), idx, k, h, valid=idx < n)
    v = jnp.where(p.mask, DX**2, 0.0)
    f = allp @ np.array([2.0, -5.0]) + 1.0
    fj = ops.gather(jnp.asarray(f), idx)
    val, compl = ops.mls_linear(p, v, fj)
    np.testing.assert_allclose(np.asarray(val), probes @ np.array([2.0, -5.0]) + 1.0, rtol=1e-4, atol=1e-4)
    shep, _ = ops.shepard(p, v, fj)
    # Shepard is biased at a one-sided support (the reason markers use corrected values)
    assert np.max(np.abs(np.asarray(shep) - (probes @ np.array([2.0, -5.0]) + 1.0))) > 1e-3
    assert np.all(np.asarray(compl) < 0.8)


def test_bounded_renormalisation_leaves_full_and_half_supports_exact_and_caps_sparse_ones():
    pts = _cloud(2, 0.1)
    h = 1.3 * DX
    p, _ = _pairs(pts, h)
    v = jnp.where(p.mask, DX**2, 0.0)
    c = np.array([3.0, -2.0])
    f = jnp.asarray(pts @ c)
    L_free = ops.renormalisation(p, v)
    L_cap = ops.renormalisation(p, v, max_gain=5.0)
    g = np.asarray(ops.gradient(p, v, f, ops.gather(f, p.idx), L_cap))
    # the interior, the edges and the corners (singular values ~1, ~1/2, ~1/4) stay exact
    np.testing.assert_allclose(g, np.broadcast_to(c, g.shape), rtol=1e-3)
    np.testing.assert_allclose(np.asarray(L_cap), np.asarray(L_free), rtol=1e-4, atol=1e-5)
    # a sparse support (one row keeps 2 of its neighbours): uncapped L amplifies a lot, capped <= 3
    keep = jnp.zeros_like(p.mask).at[:, :3].set(True) & p.mask
    v_sparse = jnp.where(keep, DX**2, 0.0)
    s_free = np.linalg.svd(np.asarray(ops.renormalisation(p, v_sparse)), compute_uv=False).max(-1)
    s_cap = np.linalg.svd(np.asarray(ops.renormalisation(p, v_sparse, max_gain=5.0)), compute_uv=False).max(-1)
    assert s_free.max() > 10.0
    assert s_cap.max() <= 5.0 + 1e-4


def test_bounded_renormalisation_is_differentiable_at_a_full_support():
    import jax

    pts = _cloud(2, 0.0)
    h = 1.3 * DX
    p, _ = _pairs(pts, h)

    def total(scale):
        v = jnp.where(p.mask, scale * DX**2, 0.0)
        return jnp.sum(ops.renormalisation(p, v, max_gain=3.0))

    g = float(jax.grad(total)(1.0))
    # L scales as 1/scale wherever the floor is inactive (most rows): d/ds sum(L) ~ -sum(L)
    assert np.isfinite(g) and g < 0


@pytest.mark.parametrize("dim", [2, 3])
def test_closed_form_eigenvalue_floor_and_inverse_match_lapack(dim):
    """The moment matrices' closed-form eigenvalues, eigenvalue floor and inverse against numpy's
    LAPACK (float64 reference), on random symmetric matrices with distinct, repeated (two equal) and
    isotropic spectra, in float32 as the step runs them."""
    rng = np.random.default_rng(dim)
    n = 3000
    q = np.linalg.qr(rng.normal(size=(n, dim, dim)))[0]
    lam = rng.uniform(0.0, 1.2, size=(n, dim))
    lam[: n // 3, 1] = lam[: n // 3, 0]
    lam[n // 3: 2 * n // 3] = lam[n // 3: 2 * n // 3, :1]
    b = np.einsum("nij,nj,nkj->nik", q, lam, q)
    b = 0.5 * (b + np.swapaxes(b, 1, 2))
    bj = jnp.asarray(b, jnp.float32)
    eig = np.asarray(ops.symmetric_eigenvalues(bj))
    # sqrt(eps) x spread where eigenvalues coincide (3-D cubic), round-off otherwise
    np.testing.assert_allclose(eig, np.linalg.eigvalsh(b)[:, ::-1], atol=1e-3 if dim == 3 else 1e-6)
    floored = np.einsum("nij,nj,nkj->nik", q, np.maximum(lam, 1 / 3), q)
    np.testing.assert_allclose(np.asarray(ops.floor_eigenvalues(bj, 1 / 3)), floored, atol=2e-5)
    np.testing.assert_allclose(np.asarray(ops.small_inv(jnp.asarray(floored, jnp.float32))),
                               np.linalg.inv(floored), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ops.small_det(bj)), np.linalg.det(b), atol=1e-6)


@pytest.mark.parametrize("k", [7, 32, 33, 40, 161])
def test_sliced_row_sum_and_pair_sum_equal_plain_sums(k):
    rng = np.random.default_rng(k)
    v = rng.normal(size=(50, k))
    vec = rng.normal(size=(50, k, 3))
    np.testing.assert_allclose(np.asarray(ops.row_sum(jnp.asarray(v))), v.sum(1), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(ops.pair_sum(jnp.asarray(v), jnp.asarray(vec))),
                               np.einsum("nk,nkd->nd", v, vec), rtol=1e-5, atol=1e-5)
