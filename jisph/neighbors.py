"""Fixed-capacity neighbour lists on a cell grid, with a skin.

``allocate`` runs outside jit (it sizes the buffers from the current positions); ``update`` runs inside
the jitted step and rebuilds the list only when some point moved more than half the skin. If a
capacity is exceeded (neighbours of a row, or points in a cell), ``did_buffer_overflow`` becomes True;
the run loop (``jisph.run``) then re-allocates outside jit and redoes the chunk, so no neighbour is
ever silently dropped.

Only the first ``n_rows`` points get rows (the fluid particles: wall particles need no list of their
own); every point is a candidate neighbour. The build sorts the points by cell (cell size = cutoff +
skin, so a row's neighbours lie in its 3^dim surrounding cells), reads each row's candidates from the
sorted order, keeps those within cutoff + skin and packs them into ``capacity`` slots in a fixed order
(cell by cell, by index within a cell; ``select_kept``), so a rebuild is deterministic. The points
beyond the rows are walls: the build also lists the rows that have a wall neighbour and those walls
(``wall_rows``, ``wall_idx``), so that the step runs its wall-pair work over them only. Points outside
the grid are clamped into its edge cells: still found, only less efficiently. This replaced jax-md's cell list
(which built rows for every point, walls included): a forced rebuild took 46 ms (2-D dam break, 9.6k
points) and 638 ms (3-D tank, 7.2k points) there, see docs/history.md, neighbour search and throughput.
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .space import displacement


@dataclasses.dataclass(frozen=True)
class NeighborList:
    """``idx`` (n_rows, capacity): neighbour indices into the points, padded with n_points. With
    ``n_rows`` set, the points beyond the rows are walls, and the wall table lists them again in
    pieces of a fixed width: ``wall_rows`` (P,) the row of each piece, ascending, padded with n_rows,
    and ``wall_idx`` (P, width) its walls (in ``idx``'s order: a row with more walls than the width
    has consecutive pieces), padded with n_points (both empty without ``n_rows``). So the table's
    slots follow the real wall pairs, not the most walls any row lists (``split_wall_rows``).
    ``reference_position``: the points at the last build; ``overflow``: a capacity was exceeded at the
    last build; ``cell_capacity``: points a cell may hold; ``wall_rows_shape``: (rows, walls) of the
    per-row table the pieces are cut from (both static)."""

    idx: jnp.ndarray
    reference_position: jnp.ndarray
    overflow: jnp.ndarray
    cell_capacity: int
    wall_rows: jnp.ndarray = None
    wall_idx: jnp.ndarray = None
    backend: object = None  # the jax-md backend's own list (jisph.neighbors_jax_md); None here
    wall_rows_shape: tuple = (0, 0)

    @property
    def did_buffer_overflow(self):
        return self.overflow

    @property
    def max_occupancy(self) -> int:
        return int(self.idx.shape[1])

    def set(self, **kw) -> "NeighborList":
        return dataclasses.replace(self, **kw)


jax.tree_util.register_dataclass(NeighborList, data_fields=["idx", "reference_position", "overflow", "wall_rows", "wall_idx",
                                                                "backend"],
                                 meta_fields=["cell_capacity", "wall_rows_shape"])


def split_wall_rows(wall_rows, wall_idx, n_pieces: int, width: int, n_rows: int, n_points: int):
    """Cut a per-row wall table (``wall_rows`` (R,), ``wall_idx`` (R, K), each row's walls first,
    padded with n_rows / n_points) into ``n_pieces`` pieces of ``width`` walls: a row with c walls
    takes ceil(c / width) consecutive pieces. Returns (rows (n_pieces,), idx (n_pieces, width), over:
    more pieces were needed). A 3-D dam break's rows list 34 walls on average and a corner row 113:
    by rows, 157 247 wall pairs took 6300 x 125 slots."""
    R, K = wall_idx.shape
    count = jnp.sum(wall_idx < n_points, axis=1)
    pieces = -(-count // width)
    end = jnp.cumsum(pieces)
    j = jnp.arange(n_pieces, dtype=end.dtype)
    r = jnp.minimum(jnp.searchsorted(end, j, side="right"), R - 1)  # the row of piece j
    valid = j < end[-1]
    first = (j - (end[r] - pieces[r])) * width  # the piece's first slot in its row
    k_pad = -(-K // width) * width
    padded = jnp.pad(wall_idx, ((0, 0), (0, k_pad - K)), constant_values=n_points)
    slot = jnp.minimum(first[:, None] + jnp.arange(width), k_pad - 1)
    idx = jnp.where(valid[:, None], padded[r[:, None], slot], n_points)
    return jnp.where(valid, wall_rows[r], n_rows).astype(jnp.int32), idx.astype(jnp.int32), end[-1] > n_pieces


WALL_PIECE_WIDTH = 8  # walls per piece of the wall table (docs/results.md, throughput: 4, 8, 16 and 40 timed)


def wall_table_shape(n_walls: np.ndarray, n_rows: int, row_capacity: int, multiplier: float, extra_capacity: int):
    """(rows, walls, pieces, width) of the wall table for the walls per row ``n_walls`` now: the per-row
    table with room for twice the rows that now list a wall plus 16 ``extra_capacity``, each row for
    ``multiplier`` x the most walls plus ``extra_capacity``; its pieces of WALL_PIECE_WIDTH walls (at most
    the row's width) with room for twice the pieces now plus 16 ``extra_capacity``, at most what the
    per-row table can fill."""
    n_walls = np.asarray(n_walls)
    listed = n_walls[n_walls > 0]
    rows = min(n_rows, 2 * len(listed) + 16 * extra_capacity + 8)
    walls = min(row_capacity, max(1, int(math.ceil(int(n_walls.max(initial=0)) * multiplier)) + extra_capacity))
    width = max(1, min(walls, WALL_PIECE_WIDTH))
    now = int(np.sum(-(-listed // width)))
    return rows, walls, min(rows * -(-walls // width), 2 * now + 16 * extra_capacity + 8), width


class NeighborSearch(NamedTuple):
    """How to build and update the list; settled when the step is built."""

    lo: tuple  # grid origin (floats: the search is hashable, a static argument of the jitted build)
    cell: tuple  # cell size per axis ((cutoff + skin) / reach; along a periodic axis the box's side / cells)
    shape: tuple  # cells per axis
    reach: int  # a row's candidates lie within this many cells per axis
    cutoff: float
    skin: float
    n_rows: int | None  # rows for the first n_rows points (None: all)
    capacity_multiplier: float
    space: object = None  # a periodic jisph.space.Space: cells wrap along its periodic axes (None: free)

    def _periodic(self):
        return np.asarray(self.space.periodic if self.space is not None else (False,) * len(self.shape))

    def _cells(self, points, xp=jnp):
        """Each point's cell per axis: clamped into the grid, wrapped along periodic axes."""
        shape = np.asarray(self.shape)
        c = xp.floor((points - xp.asarray(self.lo, points.dtype)) / xp.asarray(self.cell, points.dtype)).astype(xp.int32)
        if self.space is not None:
            c = xp.where(self._periodic(), xp.mod(c, shape), c)
        return xp.clip(c, 0, shape - 1)

    def _rows(self, n_points):
        return n_points if self.n_rows is None else self.n_rows

    def _candidates(self, points, cell_capacity):
        """(sorting order of the points by cell, start of each row's candidate cells in that order
        (n_rows, C), which slots of those cells hold a point within cutoff + skin of the row
        (n_rows, C, cell_capacity), cell overflow). A row's candidates are the C = 3^dim (5^3 in 3-D)
        cells around it, each cell's points contiguous in the sorted order, so the kept ones come out
        cell by cell and by index within a cell."""
        n, dim = points.shape
        shape = jnp.asarray(self.shape, jnp.int32)
        c = self._cells(points)
        strides = np.cumprod((1,) + tuple(self.shape[:0:-1]))[::-1].astype(np.int32)
        lin = jnp.sum(c * jnp.asarray(strides), axis=1)
        n_cells = int(np.prod(self.shape))
        order = sort_by_cell(lin, n_cells)
        rank = jnp.zeros(n, jnp.int32).at[order].set(jnp.arange(n, dtype=jnp.int32))  # sorted position of each point
        counts = jax.ops.segment_sum(jnp.ones(n, jnp.int32), lin, num_segments=n_cells)
        starts = jnp.cumsum(counts) - counts
        cell_over = jnp.max(counts) > cell_capacity
        m = self._rows(n)
        k = self.reach
        offs = np.stack(np.meshgrid(*([np.arange(-k, k + 1)] * dim), indexing="ij"), -1).reshape(-1, dim).astype(np.int32)
        cn = c[:m, None, :] + jnp.asarray(offs)[None]  # (m, C, dim)
        if self.space is not None:  # the cells across a periodic face (shape >= 2 reach + 1: none twice)
            cn = jnp.where(self._periodic(), jnp.mod(cn, shape), cn)
        inside = jnp.all((cn >= 0) & (cn < shape), axis=-1)
        lin_n = jnp.sum(jnp.clip(cn, 0, shape - 1) * jnp.asarray(strides), axis=-1)
        st = starts[lin_n]
        cnt = jnp.where(inside, counts[lin_n], 0)
        slot = jnp.arange(cell_capacity, dtype=jnp.int32)
        at = jnp.clip(st[..., None] + slot, 0, n - 1)  # (m, C, cell_capacity)
        d = displacement(self.space, points[order][at], points[:m, None, None, :])
        keep = ((slot < jnp.minimum(cnt, cell_capacity)[..., None]) & (jnp.sum(d * d, -1) < (self.cutoff + self.skin) ** 2)
                & (at != rank[:m, None, None]))
        # a cell's points are sorted by index (stable sort), so its first slots hold the row points
        # (index < m) and the rest walls: the walls of a candidate cell are its slots >= rows_in
        rows_in = None
        if self.n_rows is not None:
            rows_in = jax.ops.segment_sum(jnp.ones(m, jnp.int32), lin[:m], num_segments=n_cells)[lin_n]  # (m, C)
        return order, st, keep, cell_over, rows_in

    def _build(self, points, capacity, cell_capacity, wall_shape=(0, 0, 0, 0)):
        n = points.shape[0]
        m = self._rows(n)
        order, st, keep, cell_over, rows_in = self._candidates(points, cell_capacity)
        words, per_group = pack_words(keep)
        cell, slot, filled, total = select_words(words, capacity, per_group)
        idx = jnp.where(filled, order[jnp.clip(jnp.take_along_axis(st, cell, axis=1) + slot, 0, n - 1)], n)
        if rows_in is None:
            empty = jnp.zeros((0,), jnp.int32)
            return NeighborList(idx, points, jnp.any(total > capacity) | cell_over, cell_capacity, empty, empty.reshape(0, 0))
        n_wall_rows, wall_capacity, n_pieces, width = wall_shape
        # the wall table: each cell's word less its row bits, compacted for the rows that list a wall
        first_bit = 32 * jnp.arange(per_group, dtype=jnp.int32)  # slot of each word's bit 0
        n_low = jnp.clip(jnp.repeat(rows_in, per_group, axis=1) - jnp.tile(first_bit, rows_in.shape[1]), 0, 32)
        low = jnp.where(n_low >= 32, jnp.uint32(0xFFFFFFFF), (jnp.uint32(1) << n_low.astype(jnp.uint32)) - jnp.uint32(1))
        wall_words = words & ~low
        n_walls = jnp.sum(lax.population_count(wall_words).astype(jnp.int32), axis=1)
        has = n_walls > 0
        wall_rows = jnp.nonzero(has, size=n_wall_rows, fill_value=m)[0].astype(jnp.int32)
        pick = lambda v: jnp.concatenate([v, jnp.zeros((1,) + v.shape[1:], v.dtype)])[wall_rows]  # padding row: no walls
        w_cell, w_slot, w_filled, _ = select_words(pick(wall_words), wall_capacity, per_group)
        wall_idx = jnp.where(w_filled, order[jnp.clip(jnp.take_along_axis(pick(st), w_cell, axis=1) + w_slot, 0, n - 1)], n)
        wall_rows, wall_idx, pieces_over = split_wall_rows(wall_rows, wall_idx, n_pieces, width, m, n)
        over = (jnp.any(total > capacity) | cell_over | (jnp.sum(has) > n_wall_rows)
                | (jnp.max(n_walls) > wall_capacity) | pieces_over)
        return NeighborList(idx, points, over, cell_capacity, wall_rows, wall_idx, wall_rows_shape=(n_wall_rows, wall_capacity))

    def allocate(self, points, extra_capacity: int = 0) -> NeighborList:
        """A list sized for ``points`` (outside jit): capacities = the largest current counts times
        ``capacity_multiplier``, plus ``extra_capacity`` neighbour slots (also wall slots); room for
        twice the rows that now list a wall, plus 16 ``extra_capacity`` (the flow wets more wall: the
        2-D dam break at dx = 5 mm starts with 702 such rows, and its table of 1412 held every later
        state to t* 7 without a re-allocation)."""
        points = jnp.asarray(points)
        n = points.shape[0]
        c = self._cells(np.asarray(points, np.float64), np)
        _, per_cell = np.unique(c, axis=0, return_counts=True)
        cell_capacity = int(math.ceil(per_cell.max() * self.capacity_multiplier)) + 1 + extra_capacity // 4
        m = self._rows(n)
        most, n_walls = _most_neighbours(self, points, cell_capacity) if m else (0, np.zeros(0, np.int32))
        most, n_walls = int(most), np.asarray(n_walls)
        capacity = max(1, int(math.ceil(most * self.capacity_multiplier)) + extra_capacity)
        wall_shape = (0, 0, 0, 0)
        if self.n_rows is not None:
            wall_shape = wall_table_shape(n_walls, m, capacity, self.capacity_multiplier, extra_capacity)
        return _build(self, points, capacity, cell_capacity, wall_shape)

    def update(self, points, nbrs: NeighborList) -> NeighborList:
        """Inside jit: the same list if no point moved more than skin/2 since the last build, else a
        rebuild with the same capacities."""
        moved = jnp.max(jnp.sum(displacement(self.space, points, nbrs.reference_position) ** 2, -1)) > (0.5 * self.skin) ** 2
        cap, cell_cap, wall_shape = nbrs.idx.shape[1], nbrs.cell_capacity, nbrs.wall_rows_shape + nbrs.wall_idx.shape
        return jax.lax.cond(moved, lambda p: self._build(p, cap, cell_cap, wall_shape), lambda p: nbrs, points)

    def rebuild(self, points, nbrs: NeighborList) -> NeighborList:
        """Inside jit: always rebuild (same capacities); for benchmarks."""
        return self._build(points, nbrs.idx.shape[1], nbrs.cell_capacity, nbrs.wall_rows_shape + nbrs.wall_idx.shape)


def sort_by_cell(lin, n_cells: int):
    """The points' order sorted by cell ``lin`` (n,) int32 in [0, n_cells), ties by index (a stable
    sort). Where cell and index fit in 32 bits together (static: e.g. 64k points in 64k cells), one
    unsigned key (cell << bits | index) is sorted; the keys are unique, so the order is the stable
    one: at 9.6k points 0.19-0.39 ms against 0.87-1.96 ms for ``argsort(stable=True)``, whose
    comparator sorts the key and the index together (docs/history.md, neighbour search and throughput). Else that argsort."""
    n = lin.shape[0]
    bits = max(1, int(n - 1).bit_length())
    if max(1, int(n_cells - 1).bit_length()) + bits > 32:
        return jnp.argsort(lin, stable=True).astype(jnp.int32)
    key = (lin.astype(jnp.uint32) << bits) | jnp.arange(n, dtype=jnp.uint32)
    return (lax.sort(key) & jnp.uint32((1 << bits) - 1)).astype(jnp.int32)


def make_neighbor_search(lo, hi, cutoff: float, skin: float, capacity_multiplier: float = 1.3,
                         n_rows: int | None = None, reach: int | None = None, space=None) -> NeighborSearch:
    """Neighbour search for points mostly inside the box [lo, hi] (metres) with interaction radius
    ``cutoff``; rows for the first ``n_rows`` points (None: all).

    ``skin``: extra radius kept in the list; the list is rebuilt once a point has moved skin/2.
    ``space``: a periodic ``jisph.space.Space``: along its periodic axes the grid is its box, cut into
    whole cells no smaller than (cutoff + skin) / reach, and the cells wrap (the points must lie in
    the box: ``Space.wrap``).
    """
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    if reach is None:
        reach = 2 if len(lo) == 3 else 1
    cell0 = float(cutoff + skin) / reach
    margin = float(cutoff + skin)
    shape = np.ceil((hi - lo + 2 * margin) / cell0).astype(int) + 1
    origin, cell = lo - margin, np.full(len(lo), cell0)
    if space is not None:
        for a in np.nonzero(space.periodic)[0]:
            n = int(np.floor(space.side[a] / cell0 * (1 + 1e-9)))
            if n < 2 * reach + 1:
                raise ValueError(f"a periodic box's side along axis {a} ({space.side[a]} m) must be at least "
                                 f"{2 * reach + 1} neighbour cells of {cell0:.6g} m (cutoff + skin = {margin:.6g} m)")
            origin[a], cell[a], shape[a] = space.lo[a], space.side[a] / n, n
    return NeighborSearch(tuple(float(v) for v in origin), tuple(float(v) for v in cell), tuple(int(v) for v in shape),
                          reach, float(cutoff), float(skin), n_rows, float(capacity_multiplier), space)


def select_kept(keep, capacity: int):
    """Stream compaction of the kept slots of each row: ``keep`` (m, C, S) bool, C groups (cells) of
    S slots. Returns (group, slot) (m, capacity) int32 of the k-th kept entry of the row in
    (group, slot) order, filled (m, capacity): k < the row's count, and the counts (m,). Entries past a
    row's count are arbitrary.

    Each group's slots are packed into a 32-bit word (more than one if S > 32); the k-th kept entry
    is located by the words' population counts: the word by comparing k with their running sums, the
    bit by a binary search on the popcounts of the word's low bits. Elementwise work on (m, capacity),
    no cumulative sum over the C S candidates and no scatter: XLA:CPU ran the cumsum over the 171
    candidates of a 2-D row as a padded reduce-window (5.3 ms at 14.7k rows) and the scatter into the
    rows took 5.3 ms more; the forced rebuild at 18k points went from 35 to 12-15 ms, the same lists
    bit for bit (docs/history.md, neighbour search and throughput).
    """
    words, per_group = pack_words(keep)
    return select_words(words, capacity, per_group)


def pack_words(keep):
    """``keep`` (m, C, S) bool -> (words (m, C per_group) uint32, per_group): each group's slots as
    bits, per_group = ceil(S / 32) words per group (slot s in word s // 32, bit s % 32)."""
    m, C0, S0 = keep.shape
    per_group = -(-S0 // 32)  # words per group (1 unless a cell holds more than 32 points)
    if per_group > 1:
        keep = jnp.pad(keep, ((0, 0), (0, 0), (0, 32 * per_group - S0))).reshape(m, C0 * per_group, 32)
    S = keep.shape[2]
    words = jnp.sum(keep.astype(jnp.uint32) << jnp.arange(S, dtype=jnp.uint32), axis=2, dtype=jnp.uint32)
    return words, per_group


def select_words(words, capacity: int, per_group: int):
    """``select_kept`` on packed words (m, G per_group): (group, slot, filled, counts)."""
    m, C = words.shape
    per_word = lax.population_count(words).astype(jnp.int32)
    upto = jnp.cumsum(per_word, axis=1)  # kept entries in groups 0..c
    k = jnp.arange(capacity, dtype=jnp.int32)
    if C <= 9:  # the group holding the k-th kept entry: how many groups end at or before it
        q = jnp.sum(upto[:, None, :] <= k[None, :, None], axis=2, dtype=jnp.int32)
    else:  # (3-D: 125 cells) by binary search over the running sums
        q = jnp.zeros((m, capacity), jnp.int32)
        step = 1 << (C.bit_length() - 1)
        while step >= 1:
            probe = jnp.minimum(q + step - 1, C - 1)
            q = jnp.where((q + step - 1 < C) & (jnp.take_along_axis(upto, probe, axis=1) <= k), q + step, q)
            step //= 2
    q = jnp.minimum(q, C - 1)
    word = jnp.take_along_axis(words, q, axis=1)
    r = k - jnp.take_along_axis(upto - per_word, q, axis=1)  # rank of the entry within its word
    b = jnp.zeros_like(r)  # the lowest bit b with popcount(word & (2^(b+1) - 1)) > r
    for step in (16, 8, 4, 2, 1):
        low = (jnp.uint32(1) << (b + step).astype(jnp.uint32)) - jnp.uint32(1)
        b = jnp.where(lax.population_count(word & low).astype(jnp.int32) <= r, b + step, b)
    total = upto[:, -1]
    return q // per_group, (q % per_group) * 32 + b, k[None, :] < total[:, None], total


@functools.partial(jax.jit, static_argnums=(0, 2))
def _most_neighbours(search: NeighborSearch, points, cell_capacity):
    """The most candidates within cutoff + skin of any row, and each row's wall candidates (they size
    the list in ``allocate``); jitted once per search and shapes (run op
    by op it took ~5 s of every solver's set-up)."""
    _, _, keep, _, rows_in = search._candidates(points, cell_capacity)
    if rows_in is None:
        n_walls = jnp.zeros(keep.shape[0], jnp.int32)
    else:
        n_walls = jnp.sum(keep & (jnp.arange(keep.shape[2]) >= rows_in[..., None]), axis=(1, 2))
    return jnp.max(jnp.sum(keep, axis=(1, 2))), n_walls


@functools.partial(jax.jit, static_argnums=(0, 2, 3, 4))
def _build(search: NeighborSearch, points, capacity, cell_capacity, wall_shape):
    return search._build(points, capacity, cell_capacity, wall_shape)


def brute_force_neighbors(points: np.ndarray, cutoff: float, space=None) -> list[set[int]]:
    """Reference neighbour sets (numpy, O(N^2); minimum image in a periodic ``space``); for tests."""
    d = points[:, None, :] - points[None, :, :]
    if space is not None:
        side = np.where(space.periodic, space.side, 1.0)
        d = np.where(space.periodic, d - side * np.round(d / side), d)
    d = np.linalg.norm(d, axis=-1)
    n = len(points)
    return [set(np.nonzero((d[i] < cutoff) & (np.arange(n) != i))[0].tolist()) for i in range(n)]
