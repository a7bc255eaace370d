import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jisph.neighbors import brute_force_neighbors, make_neighbor_search, select_kept, sort_by_cell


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


def test_rows_for_the_first_points_only_and_points_outside_the_grid():
    """Rows for the first n_rows points against all points (fluid rows, wall candidates), complete
    against brute force, also for points that left the grid (clamped into its edge cells); the
    rebuild is deterministic."""
    rng = np.random.default_rng(2)
    pts = rng.uniform(0, 0.3, size=(500, 2))
    pts[:5] += np.array([0.0, 0.8])  # spray far above the box
    pts[5:8] = pts[:3] + 0.004  # next to them
    cutoff, skin = 0.03, 0.005
    search = make_neighbor_search([0, 0], [0.3, 0.3], cutoff, skin, n_rows=200)
    nbrs = search.allocate(jnp.asarray(pts))
    assert nbrs.idx.shape[0] == 200
    ref = brute_force_neighbors(pts, cutoff)[:200]
    got = _sets(nbrs.idx, len(pts))
    assert all(r <= g for r, g in zip(ref, got)) and all(len(r) for r in ref[:3])
    again = jax.jit(search.rebuild)(jnp.asarray(pts), nbrs)  # (op by op it took seconds)
    np.testing.assert_array_equal(np.asarray(again.idx), np.asarray(nbrs.idx))
    np.testing.assert_array_equal(np.asarray(again.wall_idx), np.asarray(nbrs.wall_idx))


def test_the_wall_table_lists_each_rows_walls():
    """Points beyond the rows are walls: the table's pieces belong to exactly the rows listing a wall,
    ascending, and a row's pieces hold its walls in the row's order; the rows themselves are unchanged
    (same sets as brute force); overflow of any capacity of the table is flagged."""
    rng = np.random.default_rng(3)
    n_rows = 300
    pts = rng.uniform(0, 0.3, size=(700, 2))
    pts[n_rows:, 1] *= 0.2  # walls: a band at the bottom, so some rows have none
    search = make_neighbor_search([0, 0], [0.3, 0.3], 0.03, 0.005, n_rows=n_rows)
    nbrs = search.allocate(jnp.asarray(pts))
    idx, n = np.asarray(nbrs.idx), len(pts)
    is_wall = (idx >= n_rows) & (idx < n)
    n_walls = is_wall.sum(1)
    assert n_walls.max() > 1 and (n_walls == 0).any()
    ref = brute_force_neighbors(pts, 0.03)[:n_rows]
    assert all(r <= g for r, g in zip(ref, _sets(idx, n)))
    rows, table = np.asarray(nbrs.wall_rows), np.asarray(nbrs.wall_idx)
    width = table.shape[1]
    assert width < n_walls.max()  # some rows take more than one piece
    used = rows < n_rows
    np.testing.assert_array_equal(np.unique(rows[used]), np.nonzero(n_walls)[0])
    assert np.all(np.diff(rows) >= 0) and np.all(rows[~used] == n_rows) and np.all(table[~used] == n)
    for r in np.nonzero(n_walls)[0]:
        pieces = table[rows == r]
        assert len(pieces) == -(-n_walls[r] // width)
        walls = pieces.reshape(-1)
        np.testing.assert_array_equal(walls[: n_walls[r]], idx[r][is_wall[r]])
        assert np.all(walls[n_walls[r]:] == n)
    # the allocated table does not overflow; one row short, one wall too narrow or one piece short
    # does (jitted: run op by op these rebuilds took 5 s each)
    assert not bool(nbrs.did_buffer_overflow)
    p = jnp.asarray(pts)
    rebuild = jax.jit(search.rebuild)
    listed, most = int((n_walls > 0).sum()), int(n_walls.max())
    n_pieces = int(used.sum())
    exact = nbrs.set(wall_rows=nbrs.wall_rows[:n_pieces], wall_idx=nbrs.wall_idx[:n_pieces], wall_rows_shape=(listed, most))
    assert not bool(rebuild(p, exact).did_buffer_overflow)
    assert bool(rebuild(p, exact.set(wall_rows_shape=(listed - 1, most))).did_buffer_overflow)
    assert bool(rebuild(p, exact.set(wall_rows_shape=(listed, most - 1))).did_buffer_overflow)
    assert bool(rebuild(p, exact.set(wall_rows=nbrs.wall_rows[:n_pieces - 1],
                                     wall_idx=nbrs.wall_idx[:n_pieces - 1])).did_buffer_overflow)


@pytest.mark.parametrize("groups, slots, capacity",
                         [(9, 19, 40), (125, 10, 161), (1, 31, 5), (2, 32, 64), (10, 3, 7), (9, 45, 100), (3, 70, 90)])
def test_select_kept_is_a_stable_compaction(groups, slots, capacity):
    """The k-th output holds the (group, slot) of the k-th True entry of its row in (group, slot)
    order (numpy's nonzero of the flattened row), for rows with none, few, exactly capacity and more
    than capacity entries; the 2-D (9 cells of 19 slots: the group by comparing running sums) and
    3-D (125 cells: by binary search) layouts, full 32-bit words, a single group and cells of more
    than 32 slots (several words per cell)."""
    rng = np.random.default_rng(groups * slots)
    n_cols = groups * slots
    rows = [np.zeros(n_cols, bool), np.ones(n_cols, bool)]
    for p in (0.02, 0.2, 0.5, 0.9):
        rows += list(rng.random((6, n_cols)) < p)
    exact = np.zeros(n_cols, bool)
    exact[rng.choice(n_cols, size=min(capacity, n_cols), replace=False)] = True
    rows.append(exact)
    keep = np.stack(rows)
    group, slot, filled, total = (np.asarray(v) for v in select_kept(jnp.asarray(keep.reshape(-1, groups, slots)), capacity))
    for i, row in enumerate(keep):
        cols = np.nonzero(row)[0]
        assert total[i] == len(cols)
        n = min(len(cols), capacity)
        assert filled[i].tolist() == [True] * n + [False] * (capacity - n)
        assert (group[i, :n] * slots + slot[i, :n]).tolist() == cols[:capacity].tolist()


@pytest.mark.parametrize("n, n_cells", [(1, 1), (2, 1), (9606, 3500), (1000, 7), (4096, 2**20), (70000, 2**16)])
def test_sort_by_cell_is_the_stable_sort(n, n_cells):
    """The same order as numpy's stable argsort of the cells (ties by index), by the packed key where
    cell and index fit in 32 bits (4096 points in 2^20 cells: all 32, the top bit included) and by
    argsort where they do not (70k points in 64k cells: 33), for few cells (many ties) and many."""
    rng = np.random.default_rng(n)
    lin = rng.integers(0, n_cells, n).astype(np.int32)
    lin[: n // 3] = np.sort(lin[: n // 3])  # partly sorted, as particles mostly keep their order
    got = np.asarray(jax.jit(sort_by_cell, static_argnums=1)(jnp.asarray(lin), n_cells))
    assert got.dtype == np.int32
    assert got.tolist() == np.argsort(lin, kind="stable").tolist()
