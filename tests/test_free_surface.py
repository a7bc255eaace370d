"""Free-surface detection: which fluid rows get the Dirichlet pressure."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jisph
from jisph.geometry import Box
from jisph.scene import Body


def test_a_tight_clump_of_spray_is_on_the_free_surface():
    """Four spray particles collided into a clump 0.3 dx across read a density above the lattice value,
    so the density test calls them interior; as an island of the PPE with no Dirichlet neighbour they
    took 260 kPa in a 10 mm dam break and kicked their neighbours to 13 m/s. div r (about 0.4 against
    the interior 2) puts them on the surface: atmospheric pressure, free fall of the clump (its
    members also collide inelastically with each other, impulses that cancel in the mean)."""
    dx = 0.04
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=dx, water_height=0.3)
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(), params)
    st = solver.init(params)
    clump = jnp.asarray([[1.0, 0.5], [1.0 + 0.3 * dx, 0.5], [1.0, 0.5 + 0.3 * dx], [1.0 + 0.3 * dx, 0.5 + 0.3 * dx]])
    ids = np.arange(4)
    x = st.x.at[ids].set(clump)
    u = st.u.at[ids].set(jnp.asarray([[0.2, 0.0], [-0.2, 0.0], [0.0, -0.2], [0.0, 0.2]]))  # converging
    st = solver.reallocate(st.replace(x=x, u=u), params, extra_capacity=8)
    new, diag = jax.jit(solver.step)(st, params)  # jitted: the eager step took ~30 s
    assert bool(jnp.all(new.surface[ids]))
    assert float(jnp.max(jnp.abs(new.p[ids]))) < scene.rho0 * 9.81 * dx  # atmospheric (half-layer value)
    du = np.asarray(new.u[ids] - u[ids])
    np.testing.assert_allclose(du.mean(0), [0.0, -9.81 * solver.dt], atol=0.05 * 9.81 * solver.dt)  # free fall
    assert np.all(np.isfinite(np.asarray(new.x)))


def test_spray_beside_a_vertical_wall_falls_freely():
    """A lone particle 0.5 dx from one vertical wall, a pair (one above the other) by the other wall,
    and the same two in the middle of the tank, 0.1 m above the water, thrown up at 2 m/s: gravity
    alone decelerates them all. The wall
    pressure seen by a spray particle had the hydrostatic offset rho0 g.(x_w - x_i) along the wall,
    as if a water column stood beside the wall: the wall below pushed it up (after 0.15 s the lone
    particle by the wall still rose at 1.13 m/s, the pair at 0.77 and 0.72, against 0.53 m/s of free
    fall), and in the 3-D bunny run sheets climbed the tank's walls to 2.3 m."""
    base = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02)
    dx, top = base.dx, float(base.fluid_x[:, 1].max())
    width = float(base.domain[1][0])
    spray = np.array([[dx / 2, top + 0.1], [width - dx / 2, top + 0.1], [width - dx / 2, top + 0.1 + dx],
                      [0.15, top + 0.1], [0.25, top + 0.1], [0.25, top + 0.1 + dx]])
    x = np.concatenate([base.fluid_x, spray])
    u = np.zeros_like(x)
    u[base.n_fluid:, 1] = 2.0
    scene = dataclasses.replace(base, fluid_x=x, fluid_u=u, fluid_p=np.concatenate([base.fluid_p, np.zeros(len(spray))]))
    solver = jisph.make_solver(scene, jisph.Config())
    params = jisph.default_params(scene)
    n = int(0.15 / solver.dt)
    state, _ = jisph.simulate(solver, solver.init(params), params, n, chunk=n, snapshot_every=0)
    t = float(state.t)
    k = base.n_fluid
    v = np.asarray(state.u[k:, 1])
    np.testing.assert_allclose(v, 2.0 - 9.81 * t, atol=2e-3)
    np.testing.assert_allclose(np.asarray(state.x[k:, 0]), spray[:, 0], atol=1e-3 * dx)  # not pushed off the wall


@pytest.mark.slow  # free fall is checked by default beside a wall (above)
def test_drops_under_a_lid_fall_freely():
    """Drops touching a lid (0.5 dx under it: a lone one, a pair side by side) and one 1.5 dx under it,
    at rest, 0.2 m above the water of a closed tank: all fall as in free fall. A ceiling's hydrostatic
    offset, -rho0 g d, sucked a surface particle against it with gravity's own force: when the
    ceiling held surface rows by it the touching drops still hung after 0.1 s (3e-9 m/s)."""
    base = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02)
    dx, top = base.dx, float(base.fluid_x[:, 1].max())
    width = float(base.domain[1][0])
    y_lid = top + 0.2
    lid = Body(Box((-4 * dx, y_lid), (width + 4 * dx, y_lid + 4 * dx)), "lid")
    drops = np.array([[0.1, y_lid - dx / 2], [0.2, y_lid - dx / 2], [0.2 + dx, y_lid - dx / 2], [0.3, y_lid - 1.5 * dx]])
    x = np.concatenate([base.fluid_x, drops])
    scene = dataclasses.replace(base, fluid_x=x, fluid_u=np.zeros_like(x), bodies=base.bodies + (lid,),
                                fluid_p=np.concatenate([base.fluid_p, np.zeros(len(drops))]),
                                domain=(base.domain[0], np.array([width, y_lid])))
    k = base.n_fluid
    solver = jisph.make_solver(scene, jisph.Config())
    params = jisph.default_params(scene)
    n = int(0.1 / solver.dt)
    state, _ = jisph.simulate(solver, solver.init(params), params, n, chunk=n, snapshot_every=0)
    t, v = float(state.t), np.asarray(state.u[k:, 1])
    np.testing.assert_allclose(v, -9.81 * t, atol=2e-3)  # 0.98 m/s down (measured within 1e-5)
