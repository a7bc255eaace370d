"""The step traces only the effects a scene names."""
import jax
import jax.numpy as jnp
import numpy as np

import jisph
from jisph import effects as fx


def _compiled_text(scene):
    solver = jisph.make_solver(scene, jisph.Config())
    params = jisph.default_params(scene)
    state = solver.init(params)
    return jax.jit(solver.step).lower(state, params).as_text(debug_info=True), solver, state, params


def _tank(**kw):
    return jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.1, width=0.2, **kw)


def test_no_viscosity_code_without_the_effect():
    text, *_ = _compiled_text(_tank(nu=0.0))
    assert "laminar_viscosity" not in text and "wall_velocity" not in text
    assert "particle_shifting" in text and "gravity" in text
    text_v, *_ = _compiled_text(_tank(nu=1e-4))
    assert "laminar_viscosity" in text_v and "wall_velocity" in text_v
    text_n, *_ = _compiled_text(_tank(nu=0.0, shifting=0.0))
    assert "particle_shifting" not in text_n


def test_viscosity_damps_a_shear_flow():
    """A horizontal shear u = (c (y - y_mid), 0) in a closed tank loses more kinetic energy with
    viscosity than without (the walls redirect part of it either way)."""

    def energy_after(nu):
        sc = _tank(nu=nu, shifting=0.0)
        y = sc.fluid_x[:, 1]
        u = np.zeros_like(sc.fluid_x)
        u[:, 0] = 0.5 * (y - y.mean())
        sc = jisph.Scene(**{**sc.__dict__, "fluid_u": u})
        solver = jisph.make_solver(sc, jisph.Config())
        params = jisph.default_params(sc)
        st = solver.init(params)
        st, _ = jisph.simulate(solver, st, params, 20, chunk=20, snapshot_every=0)
        return float(jnp.sum(st.u[:, 0] ** 2)), float(np.sum(u[:, 0] ** 2))

    e_visc, e0 = energy_after(1e-2)
    e_none, _ = energy_after(0.0)
    assert e_visc < 0.9 * e_none < 0.9 * e0


def test_effects_registry_names_match():
    for name, make in fx.EFFECTS.items():
        assert make().name == name
