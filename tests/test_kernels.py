import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jisph.kernels import get_kernel


def lattice_sum(kernel, h, spacing):
    """sum_k W(|k| spacing) spacing^dim over a fine lattice ~ integral of W."""
    reach = int(np.ceil(kernel.support * h / spacing)) + 1
    k = np.arange(-reach, reach + 1)
    pts = np.stack(np.meshgrid(*([k] * kernel.dim), indexing="ij"), -1).reshape(-1, kernel.dim) * spacing
    r = jnp.asarray(np.linalg.norm(pts, axis=-1))
    return float(jnp.sum(kernel.w(r, h)) * spacing**kernel.dim)


@pytest.mark.parametrize("name", ["cubic_spline", "wendland_c2"])
@pytest.mark.parametrize("dim", [2, 3])
def test_normalised(name, dim):
    k = get_kernel(name, dim)
    h = 0.013
    assert abs(lattice_sum(k, h, h / (12 if dim == 2 else 7)) - 1.0) < 2e-3


@pytest.mark.parametrize("name", ["cubic_spline", "wendland_c2"])
@pytest.mark.parametrize("dim", [2, 3])
def test_gradient_matches_autodiff_and_support(name, dim):
    k = get_kernel(name, dim)
    h = 0.02
    r = jnp.linspace(0.001, 2.2 * h, 57)
    auto = jax.vmap(jax.grad(lambda rr: k.w(rr, h)))(r)
    np.testing.assert_allclose(np.asarray(k.dw(r, h)), np.asarray(auto), rtol=1e-5, atol=1e-6 * float(jnp.max(jnp.abs(auto))))
    outside = r >= 2 * h
    assert np.all(np.asarray(k.w(r, h))[np.asarray(outside)] == 0)
    assert np.all(np.asarray(k.dw(r, h)) <= 0)


def test_h_is_traced():
    """d/dh of a kernel sum exists and matches a finite difference: h is not baked in."""
    k = get_kernel("wendland_c2", 2)
    r = jnp.asarray([0.3, 0.9, 1.4, 2.3]) * 0.01

    def f(h):
        return jnp.sum(k.w(r, h))

    h = 0.013
    g = float(jax.grad(f)(h))
    fd = (float(f(h + 1e-6)) - float(f(h - 1e-6))) / 2e-6
    assert abs(g - fd) < 1e-3 * abs(fd)


def test_unknown_kernel():
    with pytest.raises(ValueError, match="unknown kernel 'gauss'"):
        get_kernel("gauss", 2)
