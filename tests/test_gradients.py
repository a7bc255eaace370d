"""Gradients through a rollout (float64) against central finite differences: d(loss)/d(h/dx) and
d(loss)/d(marker distance), for a still tank and for the first steps of a dam break (moving gate)."""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jisph


def _loss_fn(scene, n_steps, chunk=None, kick=0.0, boundary="mvmrg"):
    cfg = jisph.Config(dtype="float64", ppe={"tol": 1e-13, "maxiter": 3000}, boundary=boundary)
    p0 = jisph.default_params(scene, boundary=boundary)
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


def _check(loss, h=1.3, m=1.0, eps=1e-4, rtol=1e-4, marker=True):
    h, m = jnp.asarray(h), jnp.asarray(m)
    gh, gm = jax.jit(jax.grad(loss, argnums=(0, 1)))(h, m)
    fdh = (loss(h + eps, m) - loss(h - eps, m)) / (2 * eps)
    assert abs(float(fdh)) > 1e-8  # the loss depends on h
    np.testing.assert_allclose(float(gh), float(fdh), rtol=rtol)
    if marker:
        fdm = (loss(h, m + eps) - loss(h, m - eps)) / (2 * eps)
        assert abs(float(fdm)) > 1e-8  # and on the marker distance
        np.testing.assert_allclose(float(gm), float(fdm), rtol=rtol)
    return float(gh), float(gm)


# the other treatments differ from MVMRG in their wall stage only: their FD windows run under -m slow
@pytest.mark.parametrize("boundary", ["mvmrg", pytest.param("pseudo_neumann", marks=pytest.mark.slow),
                                      pytest.param("generalised_wall", marks=pytest.mark.slow)])
def test_gradient_of_a_still_tank_window_matches_finite_differences(x64, boundary):
    """Every treatment; the generalised wall's pressure has no marker (the marker distance moves only
    the wall velocity of the viscosity, a derivative near round-off), so its h/dx derivative alone.
    The rollout runs as checkpointed chunks of 4 steps (jax.checkpoint, as calibration runs it): the
    golden values were recorded with the plain rollout, so they also check that chunks change nothing."""
    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.12, width=0.2)
    m = jisph.boundary.get_boundary(boundary).default_marker_scale
    gh, gm = _check(_loss_fn(scene, 20, chunk=4, kick=0.05, boundary=boundary), m=m, marker=boundary != "generalised_wall")
    golden = os.path.join(os.path.dirname(__file__), "golden", f"gradient_still_tank_{boundary}.npz")
    if os.path.isfile(golden):  # and what the step computed before it was split into units, to 1e-9
        ref = np.load(golden)  # (recorded at bf03a87 with this loss, plain rollout; see tests/test_golden.py)
        np.testing.assert_allclose([gh, gm], [float(ref["d_h_over_dx"]), float(ref["d_marker_scale"])], rtol=1e-9)


DAM_BREAK = dict(dim=2, dx=0.04, water_height=0.3)


@pytest.fixture(scope="module")
def dam_break_gradient():
    """The float64 gradient of the dam-break window (moving gate), checked against central finite
    differences; (d/d h_over_dx, d/d marker_scale)."""
    jax.config.update("jax_enable_x64", True)
    try:
        return _check(_loss_fn(jisph.scenes.lobovsky_dam_break(**DAM_BREAK), 20))
    finally:
        jax.config.update("jax_enable_x64", False)


# both tests that use the float64 dam-break gradient on one worker (the pyproject's --dist loadgroup):
# split between two, each would compute it (59-78 s)
@pytest.mark.xdist_group("dam_break_gradient")
def test_gradient_of_a_dam_break_window_with_moving_gate_matches_finite_differences(dam_break_gradient):
    assert all(np.isfinite(dam_break_gradient))


def test_a_chunk_that_does_not_divide_the_run_is_refused():
    with pytest.raises(ValueError, match="does not divide"):
        jisph.rollout(lambda s, p: (s, None), None, None, 10, chunk=3)


@pytest.mark.xdist_group("dam_break_gradient")
def test_float32_gradient_is_finite_and_agrees_with_float64(dam_break_gradient):
    """In float32 a floor of 1e-30 on the marker completeness squared to 0 in the derivative, and every
    gradient was NaN from the first step (dry markers: 0 / 0); calibration runs in float32. The same
    window as the float64 check (measured: within 0.8 % of it)."""
    scene = jisph.scenes.lobovsky_dam_break(**DAM_BREAK)
    p0 = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(ppe={"tol": 1e-6, "maxiter": 3000}), p0)
    st0 = solver.reallocate(solver.init(p0), p0, extra_capacity=16)
    scale = (scene.rho0 * 9.81 * 0.1) ** 2

    def loss(h, m):
        s, d = jisph.rollout(solver.step, st0, p0.replace(h_over_dx=h, marker_scale=m), 20)
        return jnp.mean(d.sensors**2) / scale + jnp.mean(s.p**2) / scale

    g = jax.jit(jax.grad(loss, argnums=(0, 1)))(jnp.asarray(1.3, jnp.float32), jnp.asarray(1.0, jnp.float32))
    g32 = np.array([float(v) for v in g])
    assert np.all(np.isfinite(g32))
    np.testing.assert_allclose(g32, np.array(dam_break_gradient), rtol=2e-2)


@pytest.mark.slow  # the estimator itself is checked on a stand-in model in test_calibrate.py
def test_smoothed_derivative_of_a_still_tank_window_agrees_with_reverse_mode_where_the_loss_is_smooth(x64):
    """jisph.calibrate.Gradient(smoothing) on the solver: where the loss is smooth in h/dx (a still-tank
    window with a velocity field), the least-squares slope through 4 + 1 forward runs 0.01 apart is
    the reverse-mode derivative up to the curvature's third-order error."""
    from jisph.calibrate import Gradient, landscape

    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.12, width=0.2)
    cfg = jisph.Config(dtype="float64", ppe={"tol": 1e-13, "maxiter": 3000})
    p0 = jisph.default_params(scene)
    solver = jisph.make_solver(scene, cfg, p0)
    st0 = solver.reallocate(solver.init(p0), p0, extra_capacity=16)
    st0 = st0.replace(u=st0.u + 0.05 * jnp.sin(10.0 * st0.x[:, ::-1]))
    scale = (scene.rho0 * 9.81 * 0.1) ** 2
    loss = lambda d: jnp.mean(d.sensors**2) / scale  # noqa: E731
    values = np.asarray([1.25, 1.3, 1.35])
    smooth = landscape(solver, p0, loss, "h_over_dx", values, 20, chunk=5, state=st0,
                       gradient=Gradient(smoothing=0.1, samples=4))  # 0.01 in h/dx
    plain = landscape(solver, p0, loss, "h_over_dx", values, 20, chunk=5, state=st0)
    np.testing.assert_allclose(smooth.loss, plain.loss, rtol=1e-12)
    np.testing.assert_allclose(smooth.grad, plain.grad, rtol=1e-2)
    assert smooth.derivative == "smoothed" and np.all(smooth.spread < 1e-3 * np.abs(smooth.loss))
