"""Periodic domains (jisph.space, the periodic neighbour search, Scene.periodic): pair vectors by
the minimum image across every face, positions wrapped back into the box, and neighbour lists equal
to the brute-force minimum-image sets."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jisph
from jisph.neighbors import brute_force_neighbors, make_neighbor_search
from jisph.space import make_space


def _sets(idx, n):
    return [set(int(j) for j in row if j < n) for row in np.asarray(idx)]


@pytest.mark.parametrize("periodic", [(True, True), (True, False, True), (True, True, True)])
def test_displacement_and_wrap_across_every_face(periodic):
    dim = len(periodic)
    lo, hi = np.full(dim, -0.1), np.linspace(0.4, 0.6, dim)
    sp = make_space((lo, hi), periodic)
    side = hi - lo
    for a in range(dim):
        for sign in (-1.0, 1.0):
            # a point just inside the face and one just inside the opposite face
            p = (lo + hi) / 2
            q = p.copy()
            p[a] = (hi[a] - 0.01) if sign > 0 else (lo[a] + 0.01)
            q[a] = (lo[a] + 0.02) if sign > 0 else (hi[a] - 0.02)
            d = np.asarray(sp.displacement(jnp.asarray(p), jnp.asarray(q)))
            want = p - q
            if periodic[a]:
                want[a] = -sign * 0.03  # across the face: 0.01 + 0.02 apart
            np.testing.assert_allclose(d, want, atol=1e-6)
            # a point pushed out through the face comes back in on the other side
            out = p.copy()
            out[a] += sign * 0.05
            w = np.asarray(sp.wrap(jnp.asarray(out)))
            if periodic[a]:
                assert lo[a] <= w[a] < hi[a]
                np.testing.assert_allclose(w[a], out[a] - sign * side[a], atol=1e-6)
            else:
                assert w[a] == pytest.approx(out[a])
    # inside the box the pair vector is the plain difference, and its derivative is 1
    a, b = jnp.asarray(lo + 0.3 * side), jnp.asarray(lo + 0.5 * side)
    np.testing.assert_array_equal(np.asarray(sp.displacement(a, b)), np.asarray(a - b))
    jac = jax.jacobian(lambda v: sp.displacement(v, b))(a + jnp.asarray(0.45 * side))
    np.testing.assert_allclose(np.asarray(jac), np.eye(dim))
    assert make_space((lo, hi), (False,) * dim) is None and make_space((lo, hi), ()) is None


@pytest.mark.parametrize("periodic", [(True, True), (True, False, True)])
def test_periodic_neighbour_lists_are_the_minimum_image_sets(periodic):
    dim = len(periodic)
    rng = np.random.default_rng(3)
    lo, hi = np.zeros(dim), np.array([0.3, 0.25, 0.2][:dim])
    sp = make_space((lo, hi), periodic)
    pts = rng.uniform(lo, hi, size=(500 if dim == 2 else 900, dim))
    cutoff, skin = 0.03, 0.006
    search = make_neighbor_search(lo, hi, cutoff, skin, space=sp)
    nbrs = search.allocate(jnp.asarray(pts))
    ref = brute_force_neighbors(pts, cutoff, sp)
    wide = brute_force_neighbors(pts, cutoff + skin, sp)
    got = _sets(nbrs.idx, len(pts))
    assert all(r <= g <= w for r, g, w in zip(ref, got, wide))
    assert sum(len(r) for r in ref) > 0 and any(  # pairs across the faces are there
        np.any(np.abs(pts[i] - pts[j]) > 0.5 * (hi - lo)) for i, r in enumerate(ref) for j in r)
    # every point moved, some out through a face and wrapped back: the update rebuilds, complete
    moved = np.asarray(sp.wrap(jnp.asarray(pts + rng.normal(scale=0.004, size=pts.shape))))
    nbrs2 = search.update(jnp.asarray(moved), nbrs)
    assert not bool(nbrs2.did_buffer_overflow)
    ref2 = brute_force_neighbors(moved, cutoff, sp)
    assert all(r <= g for r, g in zip(ref2, _sets(nbrs2.idx, len(pts))))
    # a point carried across a face by less than skin/2 (wrapped) is not a move: no rebuild
    across = pts.copy()
    k = int(np.argmax(pts[:, 0]))
    across[k, 0] = np.asarray(sp.wrap(jnp.asarray(pts[k] + np.eye(dim)[0] * (hi[0] - pts[k, 0] + 1e-3))))[0]
    assert across[k, 0] < 0.01
    again = search.update(jnp.asarray(across), nbrs)
    np.testing.assert_array_equal(np.asarray(again.reference_position), np.asarray(nbrs.reference_position))


def test_a_box_smaller_than_three_cells_is_refused():
    sp = make_space(((0.0, 0.0), (0.05, 1.0)), (True, False))
    with pytest.raises(ValueError, match="periodic box's side along axis 0"):
        make_neighbor_search((0.0, 0.0), (0.05, 1.0), 0.03, 0.005, space=sp)


def test_scene_periodic_axes_are_checked_and_the_fluid_wrapped():
    sc = jisph.scenes.taylor_green(n=8)
    x = sc.fluid_x.copy()
    x[0, 0] += 1.0  # one box length out along x
    kw = dict(name="t", dim=2, dx=sc.dx, rho0=1000.0, fluid_u=sc.fluid_u, fluid_p=sc.fluid_p, bodies=(), effects=(),
              domain=sc.domain, velocity_scale=1.0, periodic=(True, True), free_surface=False)
    wrapped = jisph.Scene(fluid_x=x, **kw)
    np.testing.assert_allclose(wrapped.fluid_x[0], sc.fluid_x[0])
    with pytest.raises(ValueError, match="whole number of spacings"):
        jisph.Scene(fluid_x=sc.fluid_x, **{**kw, "domain": (np.zeros(2), np.array([1.0 + 0.3 * sc.dx, 1.0]))})
    with pytest.raises(ValueError, match="Scene.periodic must be"):
        jisph.Scene(fluid_x=sc.fluid_x, **{**kw, "periodic": (True,)})
    with pytest.raises(ValueError, match="jacobi"):
        jisph.make_solver(sc)  # the multigrid's grids do not wrap


@pytest.mark.parametrize("name", ["taylor_green_2d.toml", "poiseuille_2d.toml", "cavity_2d.toml"])
def test_the_closed_domain_scene_files_build(name):
    """The shipped scene files of the exact-solution cases load and build a solver (jisph run's path,
    without running): closed domains, periodic but for the cavity."""
    import os

    from jisph.driver import prepare
    from jisph.scenefile import load_scene_file

    path = os.path.join(os.path.dirname(__file__), "..", "scenes", name)
    spec = load_scene_file(path)
    assert not spec.scene.free_surface
    solver, params, _, _ = prepare(spec)
    assert (solver.neighbor_search.space is not None) == (name != "cavity_2d.toml")
