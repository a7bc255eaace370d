"""Trace losses (jisph.losses): how each responds to a spike, a time shift and a reshaped impact, and
their derivatives against finite differences. Times in units of T = 1 s, pressures of P = 1 Pa."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jisph.losses import make_trace_loss

T = np.arange(0.0, 4.0, 0.002)


def pulse(t, t0, height=1.0, width=0.08):
    return height * np.exp(-0.5 * ((t - t0) / width) ** 2)


def loss(kind, ref, **kw):
    return make_trace_loss(kind, T, {0: (T, ref)}, 1, time_scale=1.0, pressure_scale=1.0, **kw)


def val(f, sim):
    return float(f(jnp.asarray(sim)[:, None]))


def test_identical_traces_cost_nothing():
    ref = pulse(T, 2.0)
    for kind, kw in (("smoothed", {}), ("impact", {"windows": {0: [(1.5, 2.5)]}})):
        assert abs(val(loss(kind, ref, **kw), ref)) < 1e-6
    # the soft minimum over shifts also weighs the shifts next to zero a little
    assert val(loss("shift", ref), ref) < 1e-3 * val(loss("smoothed", ref), pulse(T, 2.4))


def test_smoothing_discounts_a_narrow_spike_but_not_a_level_change():
    ref = pulse(T, 2.0)
    spike = ref + pulse(T, 2.0, height=1.0, width=0.002)  # a 2 ms impact spike
    level = ref + 0.1  # a 0.1 offset everywhere
    raw, smooth = loss("smoothed", ref, width=0.0), loss("smoothed", ref, width=0.05)
    assert val(smooth, spike) < 0.1 * val(raw, spike)
    np.testing.assert_allclose(val(smooth, level), 0.01, rtol=0.02)  # a level difference passes through


def test_shift_loss_tolerates_a_small_time_shift_only():
    ref = pulse(T, 2.0)
    near, far = pulse(T, 2.05), pulse(T, 2.4)
    smooth, shift = loss("smoothed", ref), loss("shift", ref, max_shift=0.1)
    assert val(shift, near) < 0.05 * val(smooth, near)
    assert val(shift, far) > 0.5 * val(smooth, far)


def test_impact_loss_sees_timing_and_impulse_not_the_peak():
    ref = pulse(T, 2.0)
    windows = {0: [(1.5, 2.5)]}
    f = loss("impact", ref, windows=windows, sigma_t=0.05, sigma_impulse=0.1)
    taller = pulse(T, 2.0, height=2.0, width=0.04)  # same impulse and centroid, twice the peak
    assert val(f, taller) < 1e-3
    np.testing.assert_allclose(val(f, pulse(T, 2.05)), 1.0, rtol=0.02)  # 0.05 late = one sigma_t
    np.testing.assert_allclose(val(f, 1.1 * ref), 1.0, rtol=0.02)  # 10 % more impulse = one sigma


@pytest.mark.parametrize("kind", ["smoothed", "shift", "impact"])
def test_derivative_matches_finite_differences(kind):
    ref = pulse(T, 2.0)
    f = loss(kind, ref, windows={0: [(1.5, 2.5)]})

    def g(a):  # amplitude and delay of the simulated pulse
        tt = jnp.asarray(T)
        return f((a[0] * jnp.exp(-0.5 * ((tt - 2.0 - a[1]) / 0.08) ** 2))[:, None])

    a = jnp.asarray([1.2, 0.03])
    grad = np.asarray(jax.grad(g)(a))
    eps = 1e-4
    for k in range(2):
        e = np.zeros(2)
        e[k] = eps
        fd = (float(g(a + e)) - float(g(a - e))) / (2 * eps)
        np.testing.assert_allclose(grad[k], fd, rtol=2e-3, atol=1e-6)


def test_bad_input_is_named():
    ref = pulse(T, 2.0)
    with pytest.raises(ValueError, match="unknown loss"):
        loss("peak", ref)
    with pytest.raises(ValueError, match="needs windows"):
        loss("impact", ref)
    with pytest.raises(ValueError, match="not a sensor column"):
        make_trace_loss("smoothed", T, {3: (T, ref)}, 1, time_scale=1.0, pressure_scale=1.0)
    with pytest.raises(ValueError, match="uniformly spaced"):
        make_trace_loss("smoothed", T ** 2, {0: (T, ref)}, 1, time_scale=1.0, pressure_scale=1.0)
    with pytest.raises(ValueError, match="do not overlap"):
        loss("smoothed", ref, t_range=(10.0, 11.0))
