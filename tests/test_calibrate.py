"""The calibration loop (jisph.calibrate) on a stand-in solver whose step is cheap and known, so the
loop's own behaviour is tested: convergence to the known optimum, bounds, history, errors, stops.
The twin experiment with the real solver is experiments/calibrate_twin.py."""
import dataclasses
import functools
import types

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jisph
from jisph.calibrate import calibrate, check_bounds, get_param, set_param


@functools.partial(jax.tree_util.register_dataclass, data_fields=["sensors", "overflow"], meta_fields=[])
@dataclasses.dataclass
class Diag:
    sensors: object
    overflow: object = None


def toy_solver(fail_at=None):
    """x' = x + dt (a - b x): a = h_over_dx, b = marker_scale; its 'sensor' is x."""

    def step(s, prm):
        x = s["x"] + 0.1 * (prm.h_over_dx - prm.marker_scale * s["x"])
        if fail_at is not None:
            x = jnp.where(prm.h_over_dx > fail_at, jnp.nan, x)
        return {"x": x}, Diag(sensors=x[None], overflow=jnp.zeros((), bool))

    return types.SimpleNamespace(step=step, init=lambda prm: {"x": jnp.asarray(0.0)},
                                 reallocate=lambda s, prm, extra_capacity=0: s)


def params(a, b):
    return jisph.Params(h_over_dx=jnp.asarray(a), marker_scale=jnp.asarray(b), relaxation_time=jnp.asarray(0.01),
                        effects={"laminar_viscosity": {"nu": jnp.asarray(1e-6)}})


def target_loss(solver, truth, n):
    st = solver.init(truth)
    ref = []
    for _ in range(n):
        st, d = solver.step(st, truth)
        ref.append(float(d.sensors[0]))
    ref = jnp.asarray(ref)
    return lambda diag: jnp.mean((diag.sensors[:, 0] - ref) ** 2)


def test_recovers_the_parameters_that_made_the_data():
    solver = toy_solver()
    loss = target_loss(solver, params(1.3, 0.8), 40)
    res = calibrate(solver, params(1.55, 1.2), loss, {"h_over_dx": (1.0, 1.6), "marker_scale": (0.5, 1.5)}, n_steps=40,
                    optimizer=optax.adam(0.05), iterations=300)
    assert res.status == "done" and len(res.loss) == 301
    np.testing.assert_allclose([res.params[-1]["h_over_dx"], res.params[-1]["marker_scale"]], [1.3, 0.8], rtol=0.01)
    assert res.loss[-1] < 1e-3 * res.loss[0]
    # the recorded gradient is d loss / d theta in the parameters' units (finite differences)
    f = lambda a: float(loss(_sensors(solver, params(a, 1.2), 40)))
    fd = (f(1.55 + 1e-3) - f(1.55 - 1e-3)) / 2e-3
    np.testing.assert_allclose(res.grads[0]["h_over_dx"], fd, rtol=1e-2)


def _sensors(solver, prm, n):
    st = solver.init(prm)
    out = []
    for _ in range(n):
        st, d = solver.step(st, prm)
        out.append(d.sensors)
    return Diag(sensors=jnp.stack(out), overflow=None)


def test_bounds_hold_and_history_is_written(tmp_path):
    solver = toy_solver()
    loss = target_loss(solver, params(1.9, 1.0), 20)  # optimum outside the bounds below
    res = calibrate(solver, params(1.2, 1.0), loss, {"h_over_dx": (1.0, 1.5)}, 20, optax.adam(0.2), 30)
    assert max(p["h_over_dx"] for p in res.params) <= 1.5 + 1e-6
    np.testing.assert_allclose(res.final["h_over_dx"], 1.5, rtol=1e-6)  # pinned at the bound
    res.to_csv(tmp_path / "h.csv")
    rows = np.genfromtxt(tmp_path / "h.csv", delimiter=",", names=True)
    assert len(rows) == 31 and "dloss_d_h_over_dx" in rows.dtype.names
    np.testing.assert_allclose(rows["loss"], res.loss)


def test_a_non_finite_loss_stops_and_keeps_the_history():
    solver = toy_solver(fail_at=1.45)
    loss = target_loss(toy_solver(), params(1.9, 1.0), 20)
    res = calibrate(solver, params(1.2, 1.0), loss, {"h_over_dx": (1.0, 1.6)}, 20, optax.sgd(0.5), 50)
    assert res.status.startswith("stopped at iteration") and "not finite" in res.status
    assert np.isfinite(res.loss[0]) and not np.isfinite(res.loss[-1])


def test_parameter_paths_and_bad_bounds_are_named():
    p = params(1.3, 1.0)
    assert float(get_param(set_param(p, "effects.laminar_viscosity.nu", 2e-6), "effects.laminar_viscosity.nu")) == 2e-6
    with pytest.raises(ValueError, match="cannot fit 'dx'"):
        check_bounds(p, {"dx": (0.0, 1.0)})
    with pytest.raises(ValueError, match="no such effect parameter"):
        check_bounds(p, {"effects.sps.cs": (0.0, 1.0)})
    with pytest.raises(ValueError, match="outside its bounds"):
        check_bounds(p, {"h_over_dx": (1.4, 1.6)})
    with pytest.raises(ValueError, match="lo < hi"):
        check_bounds(p, {"h_over_dx": (1.6, 1.0)})
    with pytest.raises(ValueError, match="nothing to fit"):
        check_bounds(p, {})


def test_a_loss_blind_to_the_parameters_warns_at_the_start():
    """An impact window that holds no simulated impact gives a loss with a zero gradient: the fit
    would not move, and says so."""
    solver = toy_solver()
    blind = lambda diag: jnp.mean(diag.sensors[:5, 0] * 0.0 + 1.0)  # noqa: E731 (no dependence on the run)
    with pytest.warns(jisph.validate.JisphWarning, match="gradient is exactly 0"):
        calibrate(solver, params(1.2, 1.0), blind, {"h_over_dx": (1.0, 1.6)}, 20, optax.adam(0.1), 1)


def test_the_landscape_gradient_agrees_with_its_slope_on_a_smooth_model():
    """jisph.calibrate.landscape on the stand-in model: the loss along h_over_dx at 12 values in one
    batched call, its reverse-mode derivative against the exact one of the toy's closed form, and the
    landscape's central-difference slope within 5 % of it wherever the slope is not near a zero."""
    from jisph.calibrate import landscape

    solver, truth = toy_solver(), params(1.4, 1.2)
    loss = target_loss(solver, truth, 20)
    values = np.linspace(1.0, 1.8, 12)
    land = landscape(solver, params(1.3, 1.2), loss, "h_over_dx", values, 20)
    assert land.loss.shape == land.grad.shape == (12,) and not land.overflow.any()
    # the toy's x_n is linear in a = h_over_dx: the loss is a parabola with its minimum at the truth
    q = np.polyfit(values, land.loss, 2)
    np.testing.assert_allclose(land.grad, np.polyval(np.polyder(q), values), rtol=1e-4, atol=1e-9)
    away = np.abs(values - 1.4) > 0.15
    assert land.agrees(0.05)[away].all()
    one_by_one = landscape(solver, params(1.3, 1.2), loss, "h_over_dx", values, 20, batch=False)
    np.testing.assert_allclose(one_by_one.grad, land.grad, rtol=1e-6)
    assert "| h_over_dx |" in land.table()


def test_the_landscape_flags_a_gradient_the_loss_does_not_follow():
    """A loss with a fine ripple (1e-3 sin(2000 theta) on a parabola) has a derivative dominated by the
    ripple, which the landscape at a spacing of 0.07 does not see: most points disagree."""
    from jisph.calibrate import landscape_of

    f = lambda th: (th**2 + 1e-3 * jnp.sin(2000.0 * th), jnp.zeros((), bool))  # noqa: E731
    land = landscape_of(f, np.linspace(0.5, 1.5, 15), "theta")
    assert np.mean(land.agrees(0.2)) < 0.5
    smooth = landscape_of(lambda th: (th**2, jnp.zeros((), bool)), np.linspace(0.5, 1.5, 15))
    assert smooth.agrees(0.2).all()
    v = np.linspace(0.5, 1.5, 15)
    over = landscape_of(lambda th: (th**2, th > 1.2), v)
    np.testing.assert_array_equal(over.agrees(0.2), v <= 1.2)  # an overflowed run never counts
    with pytest.raises(ValueError, match="at least 3 ascending"):
        landscape_of(f, [1.0, 0.5, 2.0])


# ------------------------------------------------------------------ the smoothed derivative (Gradient)

def test_the_smoothed_derivative_is_exact_on_a_quadratic_and_follows_the_trend_through_a_ripple(x64):
    """Gradient(smoothing=s): the least-squares slope through the loss at theta and at theta + s span e_i,
    e_i in opposite pairs. On a quadratic the pairs cancel the curvature, so the slope is the exact
    gradient; on a parabola with a fine ripple (the loss through an impact, in miniature) it is the
    parabola's within a few per cent where the reverse-mode derivative is the ripple's, and its
    residual RMS measures the ripple (amplitude a: RMS a / sqrt(2))."""
    from jisph.calibrate import Gradient, landscape_of, value_and_grad

    hess = jnp.asarray([[3.0, 1.0], [1.0, 2.0]])
    quad = lambda th: (0.5 * th @ hess @ th + jnp.asarray([1.0, -2.0]) @ th, jnp.zeros((), bool))  # noqa: E731
    th = jnp.asarray([0.3, -0.7])
    for samples in (4, 8):
        (val, over), g = value_and_grad(quad, Gradient(smoothing=0.2, samples=samples))(th)
        np.testing.assert_allclose(float(val), float(quad(th)[0]), rtol=1e-14)
        np.testing.assert_allclose(np.asarray(g), np.asarray(jax.grad(lambda t: quad(t)[0])(th)), rtol=1e-10)
    with pytest.raises(ValueError, match="samples \\(2\\) must be at least twice the number of fitted parameters \\(2\\)"):
        value_and_grad(quad, Gradient(smoothing=0.2, samples=2))(th)  # two moves along one direction span one

    a = 1e-3
    rough = lambda t: (t**2 + a * jnp.sin(2000.0 * t), {"overflow": t > 1.45, "spread": jnp.zeros(())})  # noqa: E731
    values = np.linspace(0.5, 1.5, 15)
    smoothed = landscape_of(rough, values, gradient=Gradient(smoothing=0.05, samples=32, seed=2))
    plain = landscape_of(rough, values)
    assert np.mean(plain.agrees(0.2)) < 0.5
    np.testing.assert_allclose(smoothed.grad, 2 * values, rtol=0.05)
    # a point whose own run or any of its moved runs overflowed (theta > 1.45) is flagged and never counted
    reach = 0.05 * np.abs(Gradient(smoothing=0.05, samples=32, seed=2).directions(1)).max()
    assert smoothed.overflow[values > 1.45].all() and not smoothed.overflow[values + reach < 1.45].any()
    assert smoothed.agrees(0.2)[~smoothed.overflow].all() and smoothed.overflow.sum() < 4
    # the residual is the ripple and the curvature over the moves; on a line, the ripple alone
    line = landscape_of(lambda t: (2 * t + a * jnp.sin(2000.0 * t), {"overflow": t > 9, "spread": jnp.zeros(())}), values,
                        gradient=Gradient(smoothing=0.05, samples=32, seed=2))
    np.testing.assert_allclose(line.spread, a / np.sqrt(2), rtol=0.3)
    assert np.all(smoothed.spread > line.spread)
    assert "loss noise" in smoothed.table()


def test_the_fit_follows_the_smoothed_derivative_through_a_ripple():
    """calibrate with Gradient(smoothing=...) on the stand-in model whose loss carries a ripple of
    1 % of its start value at 1/400 of the span: the smoothed fit reaches the truth's neighbourhood."""
    solver = toy_solver()
    base = target_loss(solver, params(1.3, 0.8), 40)
    l0 = float(base(_sensors(solver, params(1.55, 1.2), 40)))
    loss = lambda diag: base(diag) + 0.01 * l0 * jnp.sin(2500.0 * diag.sensors[-1, 0])  # noqa: E731
    fit = {"h_over_dx": (1.0, 1.6), "marker_scale": (0.5, 1.5)}
    res = calibrate(solver, params(1.55, 1.2), loss, fit, n_steps=40, optimizer=optax.adam(0.05), iterations=150,
                    gradient=jisph.calibrate.Gradient(smoothing=0.05, samples=8))
    assert res.status == "done"
    np.testing.assert_allclose([res.params[-1]["h_over_dx"], res.params[-1]["marker_scale"]], [1.3, 0.8], rtol=0.05)


def test_the_smoothing_options_are_checked():
    from jisph.calibrate import Gradient

    for bad, msg in ((dict(smoothing=0.0), "smoothing must be in"), (dict(smoothing=0.6), "smoothing must be in"),
                     (dict(smoothing=0.1, samples=3), "samples must be an even integer"),
                     (dict(smoothing=0.1, samples=0), "samples must be an even integer")):
        with pytest.raises(ValueError, match=msg):
            Gradient(**bad)
    assert Gradient().smoothing is None  # the default: reverse mode


def test_the_landscape_trend_is_the_slope_at_the_smoothing_scale():
    """Landscape.trend: the Gaussian-weighted least-squares slope of the landscape's own losses. On a
    parabola with a ripple sampled densely it is the parabola's slope where the central differences
    of neighbouring losses are the ripple's."""
    from jisph.calibrate import Gradient, landscape_of

    values = np.linspace(0.5, 1.5, 61)
    rough = lambda t: (t**2 + 2e-2 * jnp.sin(2000.0 * t), jnp.zeros((), bool))  # noqa: E731
    land = landscape_of(rough, values, gradient=Gradient(smoothing=0.05, samples=16))
    assert land.width == pytest.approx(0.05)
    inner = (values > 0.6) & (values < 1.4)  # the one-sided ends of a Gaussian window are biased by the curvature
    np.testing.assert_allclose(land.trend[inner], 2 * values[inner], rtol=0.05)
    assert np.mean(land.agrees(0.2)[inner]) < 0.5 and land.agrees(0.2, "trend")[inner].all()
    assert "landscape trend (width 0.05)" in land.table()
    assert landscape_of(rough, values).trend is None
