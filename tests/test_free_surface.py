"""Free-surface detection: which fluid rows get the Dirichlet pressure."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

import jisph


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


def test_a_uniform_surface_pressure_moves_the_water_as_zero_does():
    """The Dirichlet value of the surface rows, rho0 |g| dx / 2 (Config.surface_pressure "half_layer"),
    is the same at every row, so by linearity of the pressure equation it shifts the pressure of the
    connected water by that constant and leaves its gradient, hence the motion, as with p = 0 at the
    surface. The value that follows the local normal ("half_layer_normal") varies along a ragged
    surface and pushes the water (it drove the 2-D still tank unstable at dx = 10 mm after 7 s)."""
    dx = 0.02
    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=dx)
    rng = np.random.default_rng(0)
    x = scene.fluid_x.copy()
    top = x[:, 1] > x[:, 1].max() - 0.5 * dx
    x[top] += rng.uniform(-0.25, 0.25, (int(top.sum()), 2)) * dx  # a ragged surface layer
    scene = dataclasses.replace(scene, fluid_x=x)
    params = jisph.default_params(scene)
    out = {}
    for sp in ("zero", "half_layer", "half_layer_normal"):
        solver = jisph.make_solver(scene, jisph.Config(surface_pressure=sp), params)
        new, _ = jax.jit(solver.step)(solver.init(params), params)
        out[sp] = (np.asarray(new.u, float), np.asarray(new.p, float))
    shift = scene.rho0 * 9.81 * dx / 2
    np.testing.assert_allclose(out["half_layer"][1], out["zero"][1] + shift, atol=1e-3 * shift)
    same = np.max(np.abs(out["half_layer"][0] - out["zero"][0]))
    pushed = np.max(np.abs(out["half_layer_normal"][0] - out["zero"][0]))
    assert same < 2e-5, same  # m/s (measured 4e-7: round-off and the solve's 1e-5 tolerance)
    assert pushed > 2e-4, pushed  # the normal-following value moves the ragged surface (measured 1.1e-3)
