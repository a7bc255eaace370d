import jax
import jax.numpy as jnp
import numpy as np
import pytest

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


def test_jax_scipy_cg_solves_and_differentiates_as_the_own_pcg():
    """``pressure.solve_jax_scipy`` against ``solve`` and the direct solve on an SPD system, with a
    warm start far from the solution (as a step's last pressure is for the adjoint): the same x and
    the same derivative (float64)."""
    from jisph.pressure import solve_jax_scipy

    jax.config.update("jax_enable_x64", True)
    try:
        a0 = jnp.asarray(_spd(30, 7))
        b = jnp.asarray(np.random.default_rng(8).normal(size=30))
        x0 = 1e3 * jnp.ones(30)

        def loss(s, fn):
            a = a0 * (1.0 + s * jnp.eye(30))
            x, _ = fn(lambda v: a @ v, b * s, x0, jnp.diag(a), tol=1e-13, maxiter=500)
            return jnp.sum(x**2)

        x_js, info = solve_jax_scipy(lambda v: a0 @ v, b, x0, jnp.diag(a0), tol=1e-13, maxiter=500)
        np.testing.assert_allclose(np.asarray(x_js), np.linalg.solve(np.asarray(a0), np.asarray(b)), rtol=1e-9)
        assert int(info.iterations) == -1 and float(info.residual) < 1e-10  # the true residual (from x0 = 1e3: 1.1e-11)
        g_own, g_js = (float(jax.grad(loss)(0.7, fn)) for fn in (solve, solve_jax_scipy))
        np.testing.assert_allclose(g_js, g_own, rtol=1e-9)
    finally:
        jax.config.update("jax_enable_x64", False)


@pytest.mark.slow  # two float64 dam-break windows compiled with their gradients: 39 s
def test_jax_scipy_cg_gives_the_own_pcg_pressure_and_gradient():
    """``ppe.solver="jax_scipy"`` (jax.scipy.sparse.linalg.cg) against the own PCG on the PPEs of a
    dam break's first steps (moving gate), float64: the same pressure and the same d(loss)/d(h/dx),
    both solves converged to 1e-12."""
    import jisph

    jax.config.update("jax_enable_x64", True)
    try:
        scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=0.04, water_height=0.3)
        p0 = jisph.default_params(scene)
        out = {}
        for name in ("pcg", "jax_scipy"):
            cfg = jisph.Config(dtype="float64", ppe={"tol": 1e-12, "maxiter": 3000, "preconditioner": "jacobi",
                                                     "solver": name})
            solver = jisph.make_solver(scene, cfg, p0)
            st0 = solver.reallocate(solver.init(p0), p0, extra_capacity=16)

            def loss(h, solver=solver, st0=st0):
                s, d = jisph.rollout(solver.step, st0, p0.replace(h_over_dx=h), 6)
                return jnp.mean(s.p**2) / (scene.rho0 * 9.81 * 0.1) ** 2, (s.p, d.cg_residual)

            (val, (p, res)), g = jax.jit(jax.value_and_grad(loss, has_aux=True))(jnp.asarray(1.3))
            assert float(jnp.max(res)) < 1e-11
            out[name] = (np.asarray(p), float(g))
        p_own, g_own = out["pcg"]
        p_js, g_js = out["jax_scipy"]
        assert np.max(np.abs(p_own)) > 100.0  # a real pressure field (Pa)
        np.testing.assert_allclose(p_js, p_own, rtol=0, atol=1e-8 * np.max(np.abs(p_own)))
        assert abs(g_own) > 1e-6
        np.testing.assert_allclose(g_js, g_own, rtol=1e-7)
    finally:
        jax.config.update("jax_enable_x64", False)
