import jax
import jax.numpy as jnp
import numpy as np

from jisph.pressure import solve


def _spd(n, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, n))
    return a @ a.T + n * np.eye(n)


def test_pcg_matches_direct_solve_and_reports_iterations():
    jax.config.update("jax_enable_x64", True)
    try:
        a = jnp.asarray(_spd(40))
        b = jnp.asarray(np.random.default_rng(1).normal(size=40))
        x, info = solve(lambda v: a @ v, b, jnp.zeros(40), jnp.diag(a), tol=1e-12, maxiter=200)
        np.testing.assert_allclose(np.asarray(x), np.linalg.solve(np.asarray(a), np.asarray(b)), rtol=1e-9)
        assert 0 < int(info.iterations) <= 40 + 5
        assert float(info.residual) < 1e-11
        # warm start from the solution: no iteration needed
        _, info2 = solve(lambda v: a @ v, b, x, jnp.diag(a), tol=1e-10)
        assert int(info2.iterations) == 0
    finally:
        jax.config.update("jax_enable_x64", False)


def test_implicit_gradient_matches_direct():
    jax.config.update("jax_enable_x64", True)
    try:
        a0 = jnp.asarray(_spd(12, 3))
        b = jnp.asarray(np.random.default_rng(4).normal(size=12))

        def loss_cg(s):
            a = a0 * (1.0 + s * jnp.eye(12))
            x, _ = solve(lambda v: a @ v, b * s, jnp.zeros(12), jnp.diag(a), tol=1e-13, maxiter=500)
            return jnp.sum(x**2)

        def loss_direct(s):
            a = a0 * (1.0 + s * jnp.eye(12))
            return jnp.sum(jnp.linalg.solve(a, b * s) ** 2)

        np.testing.assert_allclose(float(jax.grad(loss_cg)(0.7)), float(jax.grad(loss_direct)(0.7)), rtol=1e-8)
    finally:
        jax.config.update("jax_enable_x64", False)


def test_iteration_cap_is_visible_in_the_residual():
    a = jnp.asarray(_spd(60, 5), jnp.float32)
    b = jnp.ones(60, jnp.float32)
    _, info = solve(lambda v: a @ v, b, jnp.zeros(60), jnp.ones(60), tol=1e-12, maxiter=2)
    assert int(info.iterations) == 2 and float(info.residual) > 1e-6
