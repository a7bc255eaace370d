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


def test_the_dam_break_traces_turbulence_only_when_asked():
    off, on = (jisph.scenes.lobovsky_dam_break(dx=0.04, turbulence=c) for c in (0.0, 0.09))
    assert "sps_turbulence" not in [e.name for e in off.effects]
    eff = [e for e in on.effects if e.name == "sps_turbulence"]
    assert len(eff) == 1 and eff[0].defaults == {"smagorinsky": 0.09}
    assert "sps_turbulence" in _compiled_text(on)[0] and "sps_turbulence" not in _compiled_text(off)[0]


def _shear_energy_after(nu=0.0, extra_effects=(), rate=0.5, steps=20):
    """sum u_x^2 after ``steps`` of the shear u = (rate (y - y_mid), 0) in a closed tank without shifting,
    and at the start."""
    sc = _tank(nu=nu, shifting=0.0)
    y = sc.fluid_x[:, 1]
    u = np.zeros_like(sc.fluid_x)
    u[:, 0] = rate * (y - y.mean())
    sc = jisph.Scene(**{**sc.__dict__, "fluid_u": u, "effects": tuple(sc.effects) + tuple(extra_effects)})
    solver = jisph.make_solver(sc, jisph.Config())
    params = jisph.default_params(sc)
    st, _ = jisph.simulate(solver, solver.init(params), params, steps, chunk=steps, snapshot_every=0)
    return float(jnp.sum(st.u[:, 0] ** 2)), float(np.sum(u[:, 0] ** 2))


def test_viscosity_damps_a_shear_flow():
    """A horizontal shear u = (c (y - y_mid), 0) in a closed tank loses more kinetic energy with
    viscosity than without (the walls redirect part of it either way)."""
    e_visc, e0 = _shear_energy_after(nu=1e-2)
    e_none, _ = _shear_energy_after(nu=0.0)
    assert e_visc < 0.9 * e_none < 0.9 * e0


def test_sps_turbulence_damps_a_shear_flow_by_its_eddy_viscosity():
    """nu_t = (Cs dx)^2 |S|: for the shear u = (c (y - y_mid), 0), |S| = c, so Cs = 1 at dx 20 mm and
    c = 5 /s gives nu_t = 2e-3 m^2/s; it must take more kinetic energy than no model, and less than
    a laminar viscosity ten times larger."""
    e_none, _ = _shear_energy_after(rate=5.0)
    e_sps, _ = _shear_energy_after(rate=5.0, extra_effects=(fx.sps_turbulence(1.0),))
    e_lam, _ = _shear_energy_after(nu=2e-2, rate=5.0)
    assert e_lam < e_sps < 0.97 * e_none


def test_effects_registry_names_match():
    for name, make in fx.EFFECTS.items():
        assert make().name == name


def test_no_slip_walls_brake_a_flow_along_the_floor_more_than_slip_walls():
    """Fluid sliding along the floor: with viscosity, no-slip wall velocities (2U - u') take more
    momentum out than slip walls (normal part mirrored only)."""

    def momentum_after(wall_velocity):
        sc = _tank(nu=5e-3, shifting=0.0)
        u = np.zeros_like(sc.fluid_x)
        u[:, 0] = 0.2
        sc = jisph.Scene(**{**sc.__dict__, "fluid_u": u})
        solver = jisph.make_solver(sc, jisph.Config(walls={"velocity": wall_velocity}))
        params = jisph.default_params(sc)
        st, _ = jisph.simulate(solver, solver.init(params), params, 10, chunk=10, snapshot_every=0)
        low = sc.fluid_x[:, 1] < 0.03  # the layers next to the floor
        return float(jnp.mean(st.u[low, 0]))

    assert momentum_after("no_slip") < momentum_after("slip") - 0.005


def _collide(x, dx, min_distance=0.5):
    """Applies particle_collision's shift to positions x, every particle a neighbour of every other."""
    from types import SimpleNamespace

    n = len(x)
    idx = np.array([[j for j in range(n) if j != i] for i in range(n)])
    ctx = SimpleNamespace(dx=dx, idx_fluid_only=jnp.asarray(idx))
    eff = fx.particle_collision(min_distance)
    return np.asarray(eff.shift(ctx, eff.defaults, jnp.asarray(x)))


def test_collision_separates_coincident_particles_and_leaves_the_lattice_alone():
    """The kernel gradient is zero at r = 0, so pressure and Fickian shifting cannot part two
    particles at one point (the wall guard puts such pairs in concave corners); the collision does, by
    min_distance * dx, each moving half, with no net displacement."""
    dx = 0.01
    x = np.array([[0.1, 0.1], [0.1, 0.1], [0.1 + 2 * dx, 0.1]])
    d = _collide(x, dx)
    x1 = x + d
    assert abs(np.linalg.norm(x1[0] - x1[1]) - 0.5 * dx) < 1e-6 * dx
    np.testing.assert_allclose(d[2], 0.0, atol=1e-12)
    np.testing.assert_allclose(d.sum(0), 0.0, atol=1e-9)
    # a close but not coincident pair parts along its line
    x = np.array([[0.0, 0.0], [0.2 * dx, 0.1 * dx]])
    d = _collide(x, dx)
    e = (x[1] - x[0]) / np.linalg.norm(x[1] - x[0])
    assert np.dot(d[1], e) > 0 and abs(d[1][0] * e[1] - d[1][1] * e[0]) < 1e-6 * dx
    assert abs(np.linalg.norm((x + d)[1] - (x + d)[0]) - 0.5 * dx) < 1e-6 * dx
    # particles on the lattice (spacing dx > 0.5 dx) do not move
    g = np.stack(np.meshgrid(np.arange(4) * dx, np.arange(4) * dx), -1).reshape(-1, 2)
    np.testing.assert_array_equal(_collide(g, dx), 0.0)


def test_collision_parts_a_corner_clump():
    """Eleven particles within 0.2 dx of one point (as measured in a wedge's corner before the
    collision existed) end at least 0.3 dx apart after a few steps' worth of corrections."""
    dx = 0.01
    rng = np.random.default_rng(0)
    x = 0.5 + 0.2 * dx * rng.uniform(-1, 1, (11, 2))
    for _ in range(20):
        x = x + _collide(x, dx)
    r = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.eye(11)
    assert r.min() > 0.3 * dx


def _inelastic(x, u, dx, dt=1e-3, surface=None, **kw):
    """Velocity change from inelastic_collision over one step, every particle a neighbour of every
    other; ``surface``: which are free-surface rows (default all, as spray)."""
    from types import SimpleNamespace

    from jisph.operators import Pairs

    n = len(x)
    idx = np.array([[j for j in range(n) if j != i] for i in range(n)])
    xij = x[:, None, :] - x[idx]
    r = np.linalg.norm(xij, axis=-1)
    z = jnp.zeros(idx.shape)
    pf = Pairs(idx=jnp.asarray(idx), mask=jnp.ones(idx.shape, bool), xij=jnp.asarray(xij), r=jnp.asarray(r), w=z,
               gradw=jnp.zeros(xij.shape), f=z)
    surface = np.ones(n, bool) if surface is None else surface
    ctx = SimpleNamespace(dx=dx, dt=dt, u=jnp.asarray(u), pf=pf, idx_fluid_only=jnp.asarray(idx),
                          surface=jnp.asarray(surface))
    eff = fx.inelastic_collision(**kw)
    return np.asarray(eff.accelerate(ctx, eff.defaults)) * dt


def test_inelastic_collision_reverses_an_approaching_pair_by_the_restitution():
    """Two particles 0.6 dx apart meeting head-on at 1 m/s each leave at e = 0.2 m/s each (relative
    normal velocity times -e), total momentum unchanged; receding or farther (0.9 dx) pairs and a
    lattice at rest are untouched."""
    dx = 0.01
    x = np.array([[0.0, 0.0], [0.6 * dx, 0.0]])
    u = np.array([[1.0, 0.3], [-1.0, 0.3]])  # the tangential part stays
    u1 = u + _inelastic(x, u, dx)
    np.testing.assert_allclose(u1, [[-0.2, 0.3], [0.2, 0.3]], atol=1e-6)
    np.testing.assert_array_equal(_inelastic(x, -u, dx), 0.0)  # receding
    np.testing.assert_array_equal(_inelastic(np.array([[0.0, 0.0], [0.9 * dx, 0.0]]), u, dx), 0.0)
    g = np.stack(np.meshgrid(np.arange(4) * dx, np.arange(4) * dx), -1).reshape(-1, 2)
    np.testing.assert_array_equal(_inelastic(g, np.zeros_like(g), dx), 0.0)
    # two interior rows: the projection holds them (surface_only, the default); all pairs collide otherwise
    interior = np.zeros(2, bool)
    np.testing.assert_array_equal(_inelastic(x, u, dx, surface=interior), 0.0)
    np.testing.assert_allclose(u + _inelastic(x, u, dx, surface=interior, surface_only=False), u1, atol=1e-6)
    # one Dirichlet member is enough
    np.testing.assert_allclose(u + _inelastic(x, u, dx, surface=np.array([True, False])), u1, atol=1e-6)


def test_inelastic_collision_keeps_momentum_and_loses_energy_in_a_cloud():
    """Twelve particles within 1.5 dx with random velocities (a splash): momentum is unchanged and
    kinetic energy falls (the pair impulses are equal and opposite, each one dissipative)."""
    dx = 0.01
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 1.5 * dx, (12, 2))
    u = rng.normal(0, 1.0, (12, 2))
    du = _inelastic(x, u, dx)
    assert np.abs(du).max() > 0.1  # some pairs collide
    np.testing.assert_allclose(du.sum(0), 0.0, atol=1e-5)
    assert np.sum((u + du) ** 2) < np.sum(u**2)


def _floor_friction(u_profile, dx=0.01, h_over_dx=1.3, wall_speed=0.0, nu=1e-6, width=40, height=8, layers=4,
                    context_only=False):
    """wall_friction's acceleration on a lattice of fluid over a flat floor at y = 0 (wall particles
    below it, moving along x at ``wall_speed``), u_x = u_profile(y); returns (a, x, the force per
    wall length per unit density over the middle half, m^2/s^2); ``context_only``: (context, effect)."""
    from types import SimpleNamespace

    from jisph import operators as ops
    from jisph.kernels import get_kernel

    xs = (np.arange(width) + 0.5) * dx
    xf = np.array([(a, b) for a in xs for b in (np.arange(height) + 0.5) * dx])
    xw = np.array([(a, b) for a in xs for b in -(np.arange(layers) + 0.5) * dx])
    pts = np.concatenate([xf, xw])
    nf, nw = len(xf), len(xw)
    idx = np.argsort(np.linalg.norm(xf[:, None] - pts[None], axis=-1), 1)[:, 1:81]
    is_wall = idx >= nf
    pf = ops.pairs(jnp.asarray(xf), jnp.asarray(pts), jnp.asarray(idx), get_kernel("wendland_c2", 2), h_over_dx * dx)
    u = np.zeros_like(xf)
    u[:, 0] = u_profile(xf[:, 1])
    ctx = SimpleNamespace(dx=dx, dt=1e-4, u=jnp.asarray(u), pf=pf, is_wall_j=jnp.asarray(is_wall),
                          idx_wall_local=jnp.asarray(np.where(is_wall, idx - nf, nw)),
                          v_all=jnp.where(pf.mask, dx * dx, 0.0), wall_n=jnp.asarray(np.tile([0.0, 1.0], (nw, 1))),
                          wall_depth=jnp.asarray(-xw[:, 1]), wall_u=jnp.asarray(np.tile([wall_speed, 0.0], (nw, 1))))
    eff = fx.wall_friction(nu=nu)
    if context_only:
        return ctx, eff
    a = np.asarray(eff.accelerate(ctx, eff.defaults))
    mid = np.abs(xf[:, 0] - xs.mean()) < width * dx / 4
    return a, xf, a[mid, 0].sum() * dx * dx / (width / 2 * dx)


def test_wall_friction_takes_the_log_law_stress_out_of_a_log_profile():
    """Over a flat floor, a log-law profile u = (u_tau / kappa) ln(E y u_tau / nu) has the same
    friction velocity at every height: the force per wall area must be -rho u_tau^2, less the
    laminar nu u_t / y the viscosity carries (1e-9 m^2/s here: negligible), whatever the resolution;
    the surface delta's midpoint sum on the lattice reaches 0.974 of it at h = 1.3 dx."""
    u_tau = 0.1
    profile = lambda y: u_tau / 0.41 * np.log(9.8 * y * u_tau / 1e-9)  # noqa: E731
    for dx in (0.005, 0.02):
        a, x, force = _floor_friction(profile, dx=dx, nu=1e-9)
        assert abs(force / -(u_tau**2) - 1.0) < 0.03, (dx, force)
        assert np.all(a[:, 0] <= 0) and np.allclose(a[:, 1], 0.0, atol=1e-6)
        assert np.all(a[x[:, 1] > 3 * dx] == 0.0)  # beyond the kernel's reach of the wall


def test_wall_friction_sees_only_the_slip_against_the_wall():
    """Fluid moving with its wall feels nothing; the same slip over a moving wall, the same force."""
    _, _, still = _floor_friction(lambda y: 0.0 * y + 1.5, wall_speed=1.5)
    assert still == 0.0
    _, _, at_rest = _floor_friction(lambda y: 0.0 * y + 1.0)
    _, _, moving = _floor_friction(lambda y: 0.0 * y + 3.0, wall_speed=2.0)
    assert at_rest < 0 and abs(moving / at_rest - 1.0) < 1e-4


def test_wall_friction_has_a_finite_derivative_beyond_the_walls_reach(x64):
    """Rows beyond the kernel's reach of a wall have no wall gradient; the derivative of its norm there
    was 0/0 and made every reverse-mode gradient of a run with wall friction NaN (through h: the
    kernel gradients). The derivative of the floor's force in h/dx against central differences."""

    def force(h):
        ctx, eff = _floor_friction(lambda y: 0.0 * y + 1.0, h_over_dx=h, context_only=True)
        return jnp.sum(eff.accelerate(ctx, eff.defaults)[:, 0])

    g = float(jax.grad(force)(jnp.asarray(1.3)))
    fd = float(force(1.3 + 1e-6) - force(1.3 - 1e-6)) / 2e-6
    assert np.isfinite(g) and g != 0.0
    np.testing.assert_allclose(g, fd, rtol=1e-5)
