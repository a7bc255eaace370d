import jax.numpy as jnp
import numpy as np

from jisph.neighbors import brute_force_neighbors, make_neighbor_search


def _sets(idx, n):
    return [set(int(j) for j in row if j < n) for row in np.asarray(idx)]


def test_matches_brute_force_and_rebuilds_after_motion():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 0.3, size=(600, 2))
    cutoff, skin = 0.03, 0.005
    search = make_neighbor_search([0, 0], [0.3, 0.3], cutoff, skin)
    nbrs = search.allocate(jnp.asarray(pts))
    ref = brute_force_neighbors(pts, cutoff)
    got = _sets(nbrs.idx, len(pts))
    # the list holds everything within cutoff (plus possibly pairs within cutoff + skin)
    assert all(r <= g for r, g in zip(ref, got))
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    assert all(all(d[i, j] < cutoff + skin for j in g) for i, g in enumerate(got))
    # move every point by more than skin/2: update must rebuild and still be complete
    moved = pts + rng.normal(scale=0.004, size=pts.shape)
    nbrs2 = search.update(jnp.asarray(moved), nbrs)
    assert not bool(nbrs2.did_buffer_overflow)
    ref2 = brute_force_neighbors(moved, cutoff)
    assert all(r <= g for r, g in zip(ref2, _sets(nbrs2.idx, len(pts))))


def test_overflow_is_flagged():
    rng = np.random.default_rng(1)
    pts = rng.uniform(0, 0.3, size=(400, 2))
    search = make_neighbor_search([0, 0], [0.3, 0.3], 0.03, 0.005)
    nbrs = search.allocate(jnp.asarray(pts))
    crowded = pts.copy()
    crowded[:200] = 0.15 + 0.2 * (crowded[:200] - 0.15)  # squeeze half the points together
    assert bool(search.update(jnp.asarray(crowded), nbrs).did_buffer_overflow)
