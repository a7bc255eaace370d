"""Free-surface detection: which fluid rows get the Dirichlet pressure."""
import jax
import jax.numpy as jnp
import numpy as np

import jisph


def test_a_tight_clump_of_spray_is_on_the_free_surface():
    """Four spray particles collided into a clump 0.3 dx across read a density above the lattice value,
    so the density test calls them interior; as an island of the PPE with no Dirichlet neighbour they
    took 260 kPa in a 10 mm dam break and kicked their neighbours to 13 m/s. div r (about 0.4 against
    the interior 2) puts them on the surface: atmospheric pressure, free fall."""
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
    np.testing.assert_allclose(du[:, 1], -9.81 * solver.dt, atol=0.05 * 9.81 * solver.dt)  # free fall
    assert np.all(np.isfinite(np.asarray(new.x)))
