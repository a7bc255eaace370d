"""Coarse hard cases (the full suite: experiments/stability.py): an isolated particle falls freely and
the splash stays bounded; the smallest and largest stable h/dx keep a still tank still; above it a
warning."""
import dataclasses
import math

import numpy as np
import pytest

import jisph

G = 9.81


def test_an_isolated_particle_falls_freely_and_lands_without_a_kick():
    base = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.1, width=0.2)
    top = float(base.fluid_x[:, 1].max())
    x = np.concatenate([base.fluid_x, [[0.1, top + 0.1]]])
    sc = dataclasses.replace(base, fluid_x=x, fluid_u=np.zeros_like(x), fluid_p=np.append(base.fluid_p, 0.0),
                             domain=(base.domain[0], base.domain[1] + np.array([0.0, 0.1])))
    solver = jisph.make_solver(sc)
    params = jisph.default_params(sc)
    n = int(0.3 / solver.dt)
    state, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=5, snapshot_every=1)
    t_near = math.sqrt(2 * (0.1 - 2 * sc.dx) / G)  # it is 2 dx above the water
    for s in hist.snapshots:
        if s["t"] < t_near:  # free fall: no force from the water or the walls
            assert abs(s["x"][-1, 1] - (top + 0.1 - 0.5 * G * s["t"] ** 2)) < 1e-3 * sc.dx
    # after it has landed the largest speed stays below the impact speed sqrt(2 g 0.1)
    late = hist.array("t") > t_near + 0.05
    assert hist.array("max_speed")[late].max() < math.sqrt(2 * G * 0.1)
    assert np.all(hist.array("finite"))


@pytest.mark.parametrize("h_over_dx, h_max", [pytest.param(1.0, 1.6, marks=pytest.mark.slow), (1.6, 1.6)])
def test_the_smallest_and_largest_supported_h_keep_a_tank_still(h_over_dx, h_max):
    """h/dx 1.0 and 1.6, the ends of the supported range (h/dx 2.0 let the 10 mm tank drift to 0.08
    m/s within 2 s: experiments/stability.py --full)."""
    sc = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.2, width=0.4)
    params = jisph.default_params(sc, h_over_dx=h_over_dx)
    solver = jisph.make_solver(sc, jisph.Config(h_over_dx_max=h_max), params)
    state, hist = jisph.simulate(solver, solver.init(params), params, int(0.6 / solver.dt), chunk=50, snapshot_every=0)
    H = sc.info["depth"]
    assert hist.array("max_speed")[-20:].max() < 0.05 * math.sqrt(G * H)
    bottom = hist.array("sensors")[-20:, 0].mean() / (sc.rho0 * G * H)
    assert abs(bottom - 1) < 0.05


def test_h_above_the_supported_range_is_rejected_naming_the_range():
    sc = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.12, width=0.2)
    with pytest.raises(ValueError, match=r"h_over_dx.* 1\.7|1\.7.*h_over_dx"):  # default_params or make_solver
        jisph.make_solver(sc, jisph.Config(), jisph.default_params(sc, h_over_dx=1.7))
    with pytest.raises(ValueError, match=r"h_over_dx = 1\.7.* supported range \[1\.0, 1\.6\]"):
        jisph.make_solver(sc, jisph.Config(), dataclasses.replace(jisph.default_params(sc), h_over_dx=np.float32(1.7)))
    with pytest.raises(ValueError, match=r"Config\.h_over_dx_max = 2\.0 outside the supported range \[1\.0, 1\.6\]"):
        jisph.Config(h_over_dx_max=2.0)


@pytest.mark.slow  # seconds of still water (experiments/stability.py has the suite)
def test_a_10_mm_tank_with_h_1_dx_stays_still_at_its_waterline():
    """Still water (dx 10 mm, h/dx 1.0) for 2 s: the largest speed over the last 20 % stays below 1e-3
    m/s (measured 7.4e-6). The dry wall particles above the waterline must carry the hydrostatic
    offset for slow rows of the water body: with the Neumann part alone there (the spray rule applied
    to every dry marker) it drifted to 0.09 m/s."""
    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=0.01)
    params = jisph.default_params(scene, h_over_dx=1.0)
    solver = jisph.make_solver(scene, jisph.Config(), params)
    n = int(math.ceil(2.0 / solver.dt / 25)) * 25
    _, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=25, snapshot_every=0)
    t, speed = hist.array("t"), hist.array("max_speed")
    assert float(speed[t >= 0.8 * t[-1]].max()) < 1e-3


@pytest.mark.slow  # seconds of still water (experiments/stability.py has the suite)
def test_a_3d_still_tank_does_not_drift_with_the_row_velocity_in_the_wall_flux_at_flat_walls():
    """The 3-D tank (dx 40 mm, 125 particles) for 4 s: the largest speed over the last second stays
    below 3e-3 m/s (measured 1.1e-3, flat from 0.5 s). With the marker velocity in N_iw on the flat
    walls too (a rule tried and removed: docs/method.md, "Choices tried and removed") it grew from 2.3e-3 at
    0.5-1 s to 1.6e-2 m/s, and the 10 s tank at dx 20 mm to 0.52 m/s."""
    scene = jisph.scenes.hydrostatic_tank(dim=3, dx=0.04, width=0.2, breadth=0.2)
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(h_over_dx_max=1.4), params)
    n = int(math.ceil(4.0 / solver.dt / 25)) * 25
    _, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=25, snapshot_every=0)
    t, speed = hist.array("t"), hist.array("max_speed")
    assert float(speed[t >= t[-1] - 1.0].max()) < 3e-3
