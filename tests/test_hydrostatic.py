"""A short 2-D still tank against rho g (H - y) (paper §3.1), at the thresholds of the issue."""
import math

import numpy as np
import pytest

import jisph
from jisph.geometry import fluid_clearance


@pytest.fixture(scope="module")
def tank_run():
    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=0.01, depth=0.2, width=0.4)
    config = jisph.Config(boundary="mvmrg")
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, config, params)
    state = solver.init(params)
    n = int(math.ceil(0.5 / solver.dt))
    state, hist = jisph.simulate(solver, state, params, n, chunk=50)
    return scene, solver, state, hist


def test_bottom_pressure_and_profile(tank_run):
    scene, solver, state, hist = tank_run
    H = scene.info["depth"]
    rho_g_h = scene.rho0 * 9.81 * H
    t = hist.array("t")
    last = t >= t[-1] - 0.2
    bottom = hist.array("sensors")[last, 0].mean()
    assert abs(bottom / rho_g_h - 1) < 0.02
    x, p = np.asarray(state.x), np.asarray(state.p)
    ref = scene.rho0 * 9.81 * (scene.info["surface_y"] - x[:, 1])
    assert np.sqrt(np.mean((p - ref) ** 2)) / rho_g_h < 0.03


def test_at_rest_and_outside_the_walls(tank_run):
    scene, solver, state, hist = tank_run
    t = hist.array("t")
    last = t >= t[-1] - 0.2
    assert hist.array("max_speed")[last].max() < 0.01 * math.sqrt(9.81 * scene.info["depth"])
    for snap in hist.snapshots:
        assert np.all(fluid_clearance(scene.shapes, snap["x"]) > 0)
    assert state.x.shape[0] == scene.n_fluid
    assert np.all(hist.array("cg_residual") < 1e-3)


def test_lagged_mvmrg_correction_holds_an_off_grid_tank():
    """Config.mvmrg_lagged (the deferred correction from the last step's pressure, one solve per
    step) on a tank 0.3 dx off the wall grid, where the correction matters: rho g H at the floor within
    3 % at this coarse dx (10 layers; the default treatment reads -2.4 % here, -1.1 % at dx = 10 mm)
    and the water at rest."""
    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.2, width=0.4, offset=0.3)
    config = jisph.Config(boundary="mvmrg", mvmrg_lagged=True, mvmrg_sweeps=0)
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, config, params)
    n = int(math.ceil(0.6 / solver.dt / 50)) * 50
    state, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=50)
    t = hist.array("t")
    last = t >= t[-1] - 0.2
    bottom = hist.array("sensors")[last, 0].mean()
    assert abs(bottom / (scene.rho0 * 9.81 * scene.info["depth"]) - 1) < 0.03
    assert hist.array("max_speed")[last].max() < 0.05
