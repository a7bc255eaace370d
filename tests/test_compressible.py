"""Params.sound_speed: the slightly compressible pressure equation against its 1-D solution."""
import math

import jax
import numpy as np
import pytest

import jisph


@pytest.fixture(scope="module")
def tank():
    """A still 2-D tank and its jitted step (compiled once: sound_speed is a traced Params leaf)."""
    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=0.01, depth=0.2, width=0.4)
    solver = jisph.make_solver(scene, jisph.Config(), jisph.default_params(scene))
    return scene, solver, jax.jit(solver.step)


def _bottom_after_one_step_from_zero(solver, step, params):
    state = solver.init(params)
    state = state.replace(p=state.p * 0.0)  # still water, no pressure yet
    _, diag = step(state, params)
    return float(diag.sensors[0])


@pytest.mark.xdist_group("compressible_tank")  # shares the module fixture tank (pyproject: --dist loadgroup)
@pytest.mark.parametrize("screening", [0.05, 0.1])
def test_first_step_pressure_is_screened_over_c_dt(tank, screening):
    """From still water with p = 0, one step of -p'' + kappa p = kappa p^n (= 0), kappa = 1/(c dt)^2,
    with p = rho g dx/2 at the top particle centres (dx/2 below the surface) and dp/dz = rho g at the
    floor, gives at the floor p = (rho g / s) tanh(s L) + p_top / cosh(s L), s = sqrt(kappa), L the
    depth below the top centres: the hydrostatic pressure of a column about c dt deep instead of H.
    Chosen so c dt = ``screening`` m (a quarter and a half of the depth)."""
    scene, solver, step = tank
    H, dx, rho_g = scene.info["depth"], scene.dx, scene.rho0 * 9.81
    c = screening / solver.dt
    params = jisph.default_params(scene, sound_speed=c)
    s = 1.0 / (c * solver.dt)
    p_top, L = rho_g * dx / 2, H - dx / 2
    expected = rho_g / s * math.tanh(s * L) + p_top / math.cosh(s * L)
    got = _bottom_after_one_step_from_zero(solver, step, params)
    incompressible = _bottom_after_one_step_from_zero(solver, step, jisph.default_params(scene))
    assert abs(incompressible / (rho_g * H) - 1) < 0.03  # infinite c: the whole column at once
    assert abs(got / expected - 1) < 0.02, (got, expected, rho_g * H)
    assert got < 0.8 * incompressible


@pytest.mark.xdist_group("compressible_tank")
def test_still_water_stays_hydrostatic(tank):
    """A steady state of the incompressible equation is one of the compressible one (p = p^n): from
    the hydrostatic start, 40 steps with c = 20 m/s (c dt = 2.6 cm) keep rho g H at the floor within
    2 % and the water still."""
    scene, solver, step = tank
    params = jisph.default_params(scene, sound_speed=20.0)
    state = solver.init(params)
    bottom, speed = [], []
    for _ in range(40):
        state, diag = step(state, params)
        bottom.append(float(diag.sensors[0]))
        speed.append(float(diag.max_speed))
    H = scene.info["depth"]
    assert abs(np.mean(bottom[-10:]) / (scene.rho0 * 9.81 * H) - 1) < 0.02
    assert max(speed) < 0.01 * math.sqrt(9.81 * H)
    assert np.all(np.isfinite(np.asarray(state.p)))
