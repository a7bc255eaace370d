"""Still water against rho g (H - y) (paper §3.1) in the cases that need more than the per-treatment
tank of tests/test_boundary.py: MVMRG lagged off the grid, a disc off the grid."""
import math

import jax
import numpy as np
import pytest

import jisph
from jisph.geometry import fluid_clearance
from jisph.sensors import wall_surface_pressure


def test_lagged_mvmrg_correction_holds_an_off_grid_tank():
    """MVMRG.lagged (the deferred correction from the last step's pressure, one solve per
    step) on a tank 0.3 dx off the wall grid, where the correction matters: rho g H at the floor within
    3 % at this coarse dx (10 layers) and the water at rest (the default treatment off the grid:
    tests/test_packing.py)."""
    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.2, width=0.4, offset=0.3)
    config = jisph.Config(boundary=jisph.boundary.MVMRG(lagged=True, sweeps=0))
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, config, params)
    n = int(math.ceil(0.6 / solver.dt / 50)) * 50
    state, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=50)
    t = hist.array("t")
    last = t >= t[-1] - 0.2
    bottom = hist.array("sensors")[last, 0].mean()
    assert abs(bottom / (scene.rho0 * 9.81 * scene.info["depth"]) - 1) < 0.03
    assert hist.array("max_speed")[last].max() < 0.05


def _disc_in_still_water(dx, config):
    """Still water 0.22 m deep in a 0.5 m tank around a fixed disc of radius 60 mm centred 90 mm
    above the floor: every wall of the disc is off the grid and curved. Returns (scene, solver,
    params, top) with top the physical surface (dx/2 above the top particle centres)."""
    import dataclasses

    from jisph.geometry import Sphere
    from jisph.scene import Body
    from jisph.scenes import fill

    base = jisph.scenes.hydrostatic_tank(dim=2, dx=dx, depth=0.22, width=0.5)
    bodies = base.bodies + (Body(Sphere((0.25, 0.09), 0.06), "disc"),)
    x = fill([b.shape for b in bodies], np.zeros(2), np.array([0.5, 0.22]), dx)
    top = x[:, 1].max() + 0.5 * dx
    scene = dataclasses.replace(base, bodies=bodies, fluid_x=x, fluid_u=np.zeros_like(x),
                                fluid_p=base.rho0 * 9.81 * (top - x[:, 1]), sensors=())
    params = jisph.default_params(scene)
    return scene, jisph.make_solver(scene, config, params), params, top


def _still_water_around_a_disc(dx, config):
    scene, solver, params, top = _disc_in_still_water(dx, config)
    n = int(math.ceil(1.0 / solver.dt / 50)) * 50
    state, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=50, snapshot_every=1)
    return scene, solver, state, hist, top


@pytest.mark.parametrize("dx", [0.01, pytest.param(0.02, marks=pytest.mark.slow)])
def test_first_step_around_a_curved_off_grid_body_keeps_the_hydrostatic_pressure(dx):
    """From the hydrostatic state the first step's PPE (divergence source only) returns it: within
    3 % of rho0 g dx at every particle. Without the hydrostatic-consistency term the 10 mm case was 450 Pa off (rho0 g dx = 98
    Pa) next to the disc; without the wall-gap test of the free surface, particles next to the disc
    took the Dirichlet value under water and the tank's pressure was 1.7 kPa low far from it."""
    scene, solver, params, top = _disc_in_still_water(dx, jisph.Config())
    # without the density-invariance term: the lattice's gaps at the disc are a real density deficit,
    # which that term is there to close (it moves the particles, the long run below)
    params = params.replace(relaxation_time=float("inf"))
    state, _ = jax.jit(solver.step)(solver.init(params), params)
    # the fill the solver starts from (packed against the disc, its surface lowered by the gaps' water)
    x = np.asarray(solver.scene.fluid_x)
    top = top + (solver.packing or {}).get("surface_moved_dx", 0.0) * dx
    err = np.asarray(state.p) - scene.rho0 * 9.81 * (top - x[:, 1])
    assert np.max(np.abs(err)) < 0.03 * scene.rho0 * 9.81 * dx  # the plain tank: 0.02 rho0 g dx (CG tolerance)
    near = np.linalg.norm(x - np.array([0.25, 0.09]), axis=1) < 0.06 + 1.6 * dx
    assert not np.any(np.asarray(state.surface)[near])  # no particle next to the disc is "free surface"


@pytest.mark.slow  # 1 s of still water (the first step above runs by default)
def test_still_water_around_a_curved_off_grid_body_stays_at_rest():
    """The pressure on the disc's surface (its first-layer wall values carried to their surface points)
    against rho g (depth below the water's surface at the end: the top particle + dx/2; the lattice
    settles 2 mm in the first second), and the speed. Measured: median +0.06 %, 90th percentile
    0.4 %. Before the wall-gap, hydrostatic-consistency and marker-velocity fixes (docs/method.md
    steps 2 and 4) this water reached 2 m/s within 1 s and the disc read 50-70 % below rho g depth;
    the values as stored (at the wall particles, inside the disc) against the initial surface read
    -1.9 % and 3.6 %."""
    dx = 0.01
    scene, solver, state, hist, _ = _still_water_around_a_disc(dx, jisph.Config())
    t = hist.array("t")
    assert hist.array("max_speed")[t > 0.5].max() < 0.05
    w = solver.walls
    sel = (w.body == 1) & (w.depth < 0.75 * dx)
    surf = w.x[sel] + w.depth[sel][:, None] * w.normal[sel]
    top = float(np.asarray(state.x)[:, 1].max()) + 0.5 * dx
    depth = top - surf[:, 1]
    p = wall_surface_pressure(np.asarray(state.p_wall)[sel], w.depth[sel], w.normal[sel], scene.rho0, scene.gravity)
    rel = (p - scene.rho0 * 9.81 * depth) / (scene.rho0 * 9.81 * depth)
    assert abs(np.median(rel)) < 0.01 and np.percentile(np.abs(rel), 90) < 0.015
    for snap in hist.snapshots:
        assert np.all(fluid_clearance(scene.shapes, snap["x"]) > -1e-6)
