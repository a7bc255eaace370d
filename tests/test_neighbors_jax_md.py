"""The jax-md neighbour backend (Config(neighbors="jax_md"), jisph.neighbors_jax_md) against the own
search: the same pair sets per row and the same wall table on a dam-break state and on periodic
states, and (under -m slow) the same 40-step dam break to round-off."""
import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

import jisph


def _rows(idx, n_points):
    return [set(int(j) for j in row if j < n_points) for row in np.asarray(idx)]


def _wall_table(nbrs, n_rows, n_points):
    """Each row's walls, over its pieces of the table."""
    out = {}
    for r, row in zip(np.asarray(nbrs.wall_rows), np.asarray(nbrs.wall_idx)):
        if r < n_rows:
            out.setdefault(int(r), set()).update(int(j) for j in row if j < n_points)
    return out


def _solvers(scene, **cfg):
    p0 = jisph.default_params(scene)
    return p0, [jisph.make_solver(scene, jisph.Config(neighbors=nb, **cfg), p0) for nb in ("own", "jax_md")]


def test_the_same_pairs_on_a_dam_break_state():
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=0.02, water_height=0.3)
    p0, solvers = _solvers(scene)
    a, b = (s.init(p0).nbrs for s in solvers)
    n_pts = scene.n_fluid + len(solvers[0].walls.x)
    assert _rows(a.idx, n_pts) == _rows(b.idx, n_pts)
    assert _wall_table(a, scene.n_fluid, n_pts) == _wall_table(b, scene.n_fluid, n_pts)


@pytest.mark.slow  # two dam-break steps compiled: 33 s
def test_the_same_dam_break_after_40_steps():
    """After 40 steps (the lists moved and rebuilt) the same pairs, and the same state to round-off."""
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=0.02, water_height=0.3)
    p0, solvers = _solvers(scene)
    ends = [jisph.simulate(solver, solver.init(p0), p0, 40, chunk=40)[0] for solver in solvers]
    n_pts = scene.n_fluid + len(solvers[0].walls.x)
    a, b = (e.nbrs for e in ends)
    assert _rows(a.idx, n_pts) == _rows(b.idx, n_pts)
    assert _wall_table(a, scene.n_fluid, n_pts) == _wall_table(b, scene.n_fluid, n_pts)
    sa, sb = ends
    assert float(jnp.max(jnp.abs(sa.x - sb.x))) < 1e-6  # m (measured 6e-8: sums in another order)
    assert float(jnp.max(jnp.abs(sa.p - sb.p))) < 1e-4 * float(jnp.max(jnp.abs(sa.p)))


@pytest.mark.parametrize("case", ["taylor_green", "poiseuille"])
def test_the_same_pairs_in_periodic_boxes(case):
    if case == "taylor_green":
        scene = jisph.scenes.taylor_green(n=20)
    else:
        scene = jisph.scenes.poiseuille(n=16, length=12)
    rng = np.random.default_rng(0)
    x = scene.fluid_x + 0.3 * scene.dx * rng.normal(size=scene.fluid_x.shape)  # not a lattice
    if case == "poiseuille":
        x[:, 1] = np.clip(x[:, 1], 0.3 * scene.dx, scene.info["width"] - 0.3 * scene.dx)
    scene = dataclasses.replace(scene, fluid_x=x)
    p0, solvers = _solvers(scene, ppe={"preconditioner": "jacobi"})
    n_pts = scene.n_fluid + len(solvers[0].walls.x)
    a, b = (s.init(p0).nbrs for s in solvers)
    ra, rb = _rows(a.idx, n_pts), _rows(b.idx, n_pts)
    assert ra == rb
    pts = np.vstack([scene.fluid_x, solvers[0].walls.x])
    side = scene.domain[1][0] - scene.domain[0][0]
    assert any(abs(pts[i, 0] - pts[j, 0]) > 0.5 * side for i, r in enumerate(ra) for j in r)  # across the x faces
    assert _wall_table(a, scene.n_fluid, n_pts) == _wall_table(b, scene.n_fluid, n_pts)


@pytest.mark.parametrize("dim", [2, 3])
def test_the_own_space_agrees_with_jax_md_periodic(dim):
    """jisph.space (the minimum image d - side round(d / side), exact for pairs inside the box) against
    jax_md.space.periodic, which the design names: the same displacements to the box's round-off
    (jax-md wraps with a mod at the box's scale) and the same wrapped positions, random points in and
    around a fully periodic box with its corner at the origin (jax-md's convention)."""
    from jax_md import space as jspace

    from jisph.space import make_space

    side = np.array([0.7, 1.3, 0.9][:dim])
    own = make_space((np.zeros(dim), side), (True,) * dim)
    disp, shift = jspace.periodic(jnp.asarray(side))
    rng = np.random.default_rng(3)
    a = jnp.asarray(rng.uniform(0, 1, (200, dim)) * side)
    b = jnp.asarray(rng.uniform(0, 1, (200, dim)) * side)
    d_own = own.displacement(a, b)
    d_md = jnp.stack([disp(ai, bi) for ai, bi in zip(a[:50], b[:50])])
    np.testing.assert_allclose(np.asarray(d_own[:50]), np.asarray(d_md), atol=4 * float(np.finfo(np.float32).eps) * side.max())
    assert float(jnp.max(jnp.abs(d_own / side))) <= 0.5 + 1e-6
    step = jnp.asarray(rng.uniform(-0.6, 0.6, (200, dim)) * side)
    np.testing.assert_allclose(np.asarray(own.wrap(a + step)), np.asarray(shift(a, step)),
                               atol=4 * float(np.finfo(np.float32).eps) * side.max())
