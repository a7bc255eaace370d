"""A coarse 2-D Lobovský dam break (H = 300 mm, dx = 20 mm) with the gate lifted at 4.53 m/s."""
import math

import jax
import numpy as np
import pytest

import jisph
from jisph.geometry import fluid_clearance
from jisph.scenes import gate_lift


def test_gate_kinematics():
    motion = gate_lift(4.53, 0.45, 2)
    off, vel, acc = (np.asarray(a) for a in motion(0.05))
    np.testing.assert_allclose(off, [0.0, 4.53 * 0.05], rtol=1e-6)
    np.testing.assert_allclose(vel, [0.0, 4.53]) and np.testing.assert_allclose(acc, [0.0, 0.0])
    off, vel, _ = (np.asarray(a) for a in motion(0.2))  # past the travel: parked
    np.testing.assert_allclose(off, [0.0, 0.45], rtol=1e-6) and np.testing.assert_allclose(vel, [0.0, 0.0])


@pytest.fixture(scope="module")
def coarse_run():
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=0.02, water_height=0.3)
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(), params)
    T = scene.info["time_scale"]
    n = int(math.ceil(3.6 * T / solver.dt))
    state, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=50, snapshot_every=1)
    return scene, solver, state, hist


def test_a_lid_closes_the_tank_at_its_top():
    """lid=True (the H = 600 mm case, whose run-up climbs over an open tank's 0.6 m walls): solid
    above 0.6 m over the whole tank, wall particles there facing down, the domain ending at 0.6 m."""
    dx = 0.02
    open_, closed = (jisph.scenes.lobovsky_dam_break(dx=dx, water_height=0.6, lid=lid) for lid in (False, True))
    above = np.array([[0.05, 0.61], [0.8, 0.61], [1.6, 0.61]])  # beside the walls and mid-tank
    assert np.all(fluid_clearance(open_.shapes, above) > 0) and np.all(fluid_clearance(closed.shapes, above) < 0)
    walls = jisph.make_solver(closed, jisph.Config(h_over_dx_max=1.4)).walls
    lid = walls.body == [b.name for b in closed.bodies].index("lid")
    inner = (walls.x[:, 1] < 0.6 + dx) & (np.abs(walls.x[:, 0] - 0.64) > 0.1) & (walls.x[:, 0] > dx) & (walls.x[:, 0] < 1.61 - dx)
    assert lid.any() and np.all(walls.x[lid, 1] > 0.6)
    np.testing.assert_allclose(walls.normal[lid & inner], [[0.0, -1.0]] * int(np.sum(lid & inner)))  # away from corners and gate
    assert float(closed.domain[1][1]) == 0.6 and float(open_.domain[1][1]) > 0.6


@pytest.mark.xdist_group("dam_break_coarse_run")  # shares the module fixture coarse_run (pyproject: --dist loadgroup)
def test_front_reaches_the_downstream_wall_about_when_measured(coarse_run):
    scene, solver, state, hist = coarse_run
    T = scene.info["time_scale"]
    t_star = hist.array("t") / T
    p_star = hist.array("sensors") / (scene.rho0 * 9.81 * 0.3)
    hit = np.nonzero(p_star[:, 0] > 0.3)[0]
    assert len(hit), "the flow never loaded sensor 1"
    arrival = t_star[hit[0]]
    # experiment (run 5): first impact near t* = 2.6 at the lowest sensors; the shallow-water (Ritter)
    # front, without gate or friction, would arrive at t* = 1.01 / (2 sqrt(gH)) / T = 1.68
    assert 1.68 < arrival < 3.2


@pytest.mark.xdist_group("dam_break_coarse_run")
def test_no_particle_lost(coarse_run):
    scene, solver, state, hist = coarse_run
    assert np.all(hist.array("finite"))
    assert state.x.shape[0] == scene.n_fluid


@pytest.mark.xdist_group("dam_break_coarse_run")
def test_no_particle_inside_a_wall(coarse_run):
    scene, solver, state, hist = coarse_run
    tank = scene.shapes[:1]  # the gate leaves the water; the tank must hold every particle
    for snap in hist.snapshots:
        assert np.all(fluid_clearance(tank, snap["x"]) > -1e-6)
    # (without the wall guard one run put a particle 1.7 mm into the wall at t* 3.81; whether the
    # guard fires in this run depends on rounding, so its count is tested on a made case below)


def test_wall_guard_moves_a_particle_out_of_the_floor_but_not_one_beside_a_convex_corner():
    import jax.numpy as jnp

    dx = 0.04
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=dx, water_height=0.3)
    params = jisph.default_params(scene)
    gate_top = 0.3 + 0.1
    moved = {}
    for guard in (True, False):
        solver = jisph.make_solver(scene, jisph.Config(guard={"enabled": guard}), params)
        st = solver.init(params)
        x = st.x.at[0].set(jnp.asarray([0.3, -0.25 * dx]))  # inside the floor
        x = x.at[1].set(jnp.asarray([0.6 - 0.3 * dx, gate_top + 0.3 * dx]))  # beside the gate's top corner
        st = solver.reallocate(st.replace(x=x), params, extra_capacity=8)
        new, diag = jax.jit(solver.step)(st, params)  # jitted: the eager step took ~30 s
        moved[guard] = np.asarray(new.x)
        if guard:
            assert int(diag.wall_corrections) >= 1
            assert float(diag.penetration) > 0.2 * dx  # the depth before the guard is reported
    assert moved[True][0, 1] >= -1e-6 and moved[False][0, 1] < -0.1 * dx
    np.testing.assert_allclose(moved[True][1], moved[False][1], atol=1e-7)  # fluid beside the corner stays


def test_wall_guard_reaches_a_surface_beyond_the_first_layer_cell():
    """An off-grid wall: at dx = 30 mm the downstream wall's first layer sits 0.83 dx behind the surface
    (x = 1.61 m), so the strip between the surface and that particle's cell face belongs to no cell. A
    particle put there must still go back onto the surface (a 20 mm run once left one 1.8 mm inside)."""
    import jax.numpy as jnp

    dx = 0.03
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=dx, water_height=0.3)
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(), params)
    first = (solver.walls.normal[:, 0] < -0.99) & (solver.walls.body == 0)
    assert np.min(solver.walls.depth[first]) > 0.6 * dx  # the case this test is about
    st = solver.init(params)
    x = st.x.at[0].set(jnp.asarray([1.61 + 0.15 * dx, 0.1]))
    st = solver.reallocate(st.replace(x=x, u=st.u.at[0].set(jnp.asarray([1.0, 0.0]))), params, extra_capacity=8)
    new, diag = jax.jit(solver.step)(st, params)  # jitted: the eager step took ~30 s
    assert int(diag.wall_corrections) >= 1
    assert float(new.x[0, 0]) <= 1.61 + 1e-6
    assert float(new.u[0, 0]) <= 1e-6  # the approach velocity is gone
