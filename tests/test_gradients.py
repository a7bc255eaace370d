"""Gradients through a rollout (float64) against central finite differences: d(loss)/d(h/dx) and
d(loss)/d(marker distance), for a still tank and for the first steps of a dam break (moving gate)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jisph


@pytest.fixture
def x64():
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", False)


def _loss_fn(scene, n_steps, chunk=None, kick=0.0):
    cfg = jisph.Config(dtype="float64", ppe={"tol": 1e-13, "maxiter": 3000})
    p0 = jisph.default_params(scene)
    solver = jisph.make_solver(scene, cfg, p0)
    st0 = solver.reallocate(solver.init(p0), p0, extra_capacity=16)
    # a velocity field, so the window is not trivially at rest
    st0 = st0.replace(u=st0.u + kick * jnp.sin(10.0 * st0.x[:, ::-1]))
    scale = (scene.rho0 * 9.81 * 0.1) ** 2

    def loss(h, m):
        prm = p0.replace(h_over_dx=h, marker_scale=m)
        s, d = jisph.rollout(solver.step, st0, prm, n_steps, chunk)
        assert d.overflow.shape == (n_steps,)
        return jnp.mean(d.sensors**2) / scale + jnp.mean(s.p**2) / scale

    return jax.jit(loss)


def _check(loss, h=1.3, m=1.0, eps=1e-4, rtol=1e-4):
    h, m = jnp.asarray(h), jnp.asarray(m)
    gh, gm = jax.jit(jax.grad(loss, argnums=(0, 1)))(h, m)
    fdh = (loss(h + eps, m) - loss(h - eps, m)) / (2 * eps)
    fdm = (loss(h, m + eps) - loss(h, m - eps)) / (2 * eps)
    assert abs(float(fdh)) > 1e-8 and abs(float(fdm)) > 1e-8  # the loss depends on both
    np.testing.assert_allclose(float(gh), float(fdh), rtol=rtol)
    np.testing.assert_allclose(float(gm), float(fdm), rtol=rtol)
    return float(gh), float(gm)


def test_gradient_of_a_still_tank_window_matches_finite_differences(x64):
    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.12, width=0.2)
    _check(_loss_fn(scene, 20, kick=0.05))


def test_gradient_of_a_dam_break_window_with_moving_gate_matches_finite_differences(x64):
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=0.04, water_height=0.3)
    _check(_loss_fn(scene, 20))


def test_checkpointed_chunks_give_the_same_loss_and_gradient(x64):
    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.12, width=0.2)
    plain, chunked = _loss_fn(scene, 12, kick=0.05), _loss_fn(scene, 12, chunk=4, kick=0.05)
    h, m = jnp.asarray(1.3), jnp.asarray(1.0)
    (v1, g1), (v2, g2) = (jax.jit(jax.value_and_grad(f, argnums=(0, 1)))(h, m) for f in (plain, chunked))
    np.testing.assert_allclose(float(v1), float(v2), rtol=1e-12)
    np.testing.assert_allclose(np.array(g1), np.array(g2), rtol=1e-9)
    with pytest.raises(ValueError, match="does not divide"):
        jisph.rollout(lambda s, p: (s, None), None, None, 10, chunk=3)


def test_float32_gradient_is_finite_and_agrees_with_float64():
    """In float32 a floor of 1e-30 on the marker completeness squared to 0 in the derivative, and every
    gradient was NaN from the first step (dry markers: 0 / 0); calibration runs in float32."""
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=0.04, water_height=0.3)
    grads = {}
    for dtype in ("float32", "float64"):
        jax.config.update("jax_enable_x64", dtype == "float64")
        try:
            p0 = jisph.default_params(scene)
            solver = jisph.make_solver(scene, jisph.Config(dtype=dtype, ppe={"tol": 1e-6 if dtype == "float32" else 1e-12}), p0)
            st0 = solver.reallocate(solver.init(p0), p0, extra_capacity=16)

            def loss(h, m):
                s, d = jisph.rollout(solver.step, st0, p0.replace(h_over_dx=h, marker_scale=m), 3)
                return jnp.mean(s.p ** 2) / (scene.rho0 * 9.81 * 0.3) ** 2

            g = jax.jit(jax.grad(loss, argnums=(0, 1)))(jnp.asarray(1.3, dtype), jnp.asarray(1.0, dtype))
            grads[dtype] = np.array([float(v) for v in g])
        finally:
            jax.config.update("jax_enable_x64", False)
    assert np.all(np.isfinite(grads["float32"]))
    np.testing.assert_allclose(grads["float32"], grads["float64"], rtol=2e-2)
