"""The neighbour list by jax-md (``jax_md.partition.neighbor_list`` on ``jax_md.space.periodic``), in
the layout of ``jisph.neighbors``: ``Config(neighbors="jax_md")``.

jax-md lists every point, walls included; the fluid rows are the first ``n_rows`` of its dense
table, and the wall table (the rows that list a wall, and those walls in the list's order) is read
off them after each rebuild. jax-md's space is one periodic box: along a periodic axis of the scene
it is the scene's box; along a free axis it is the search box plus the cutoff on each side, so that
no pair wraps across it, and points beyond it are clamped onto its edge (clamping only shortens
distances along that axis: no pair is lost, and the step's own pair pass drops the extra ones).
Its rebuild rule is its own (a point moved more than half the skin), the same as the own search's.

The own search stays the default (docs/method.md, neighbour search): jax-md builds a row for every
wall point and tests 3^dim cells of candidates per point. tests/test_neighbors_jax_md.py checks both
give the same pair sets and the same 40-step dam break; experiments/benchmark.py --neighbours times
their rebuilds. jax-md is imported when this backend is built (its import takes ~8 s).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .neighbors import NeighborList, split_wall_rows, wall_table_shape


class JaxMdSearch(NamedTuple):
    lo: tuple  # the box's corner (m): jax-md's coordinates start there
    side: tuple  # jax-md's periodic box
    periodic: tuple  # the scene's periodic axes (the others are clamped into the box)
    cutoff: float
    skin: float
    n_rows: int
    capacity_multiplier: float

    def _fns(self):
        from jax_md import partition, space

        displacement, _ = space.periodic(jnp.asarray(self.side))
        return partition.neighbor_list(displacement, jnp.asarray(self.side), self.cutoff, dr_threshold=self.skin,
                                       capacity_multiplier=self.capacity_multiplier,
                                       format=partition.NeighborListFormat.Dense)

    def _box(self, points):
        """Points in jax-md's box coordinates [0, side)."""
        r = points - jnp.asarray(self.lo, points.dtype)
        side = jnp.asarray(self.side, points.dtype)
        tiny = 1e-6 * side
        return jnp.where(jnp.asarray(self.periodic), jnp.mod(r, side), jnp.clip(r, 0.0, side - tiny))

    def _ours(self, jm, points, wall_shape, capacity_over=None) -> NeighborList:
        """Our NeighborList (fluid rows, wall table) from jax-md's list ``jm``."""
        n = points.shape[0]
        m = self.n_rows
        idx = jm.idx[:m]
        is_wall = (idx >= m) & (idx < n)
        n_wall_rows, wall_capacity, n_pieces, width = wall_shape
        has = jnp.any(is_wall, axis=1)
        wall_rows = jnp.nonzero(has, size=n_wall_rows, fill_value=m)[0].astype(jnp.int32)
        pick = jnp.concatenate([is_wall, jnp.zeros((1, idx.shape[1]), bool)])[wall_rows]
        ids = jnp.concatenate([idx, jnp.full((1, idx.shape[1]), n, idx.dtype)])[wall_rows]
        order = jnp.argsort(~pick, axis=1, stable=True)[:, :wall_capacity]  # a row's walls first, in list order
        wall_idx = jnp.where(jnp.take_along_axis(pick, order, 1), jnp.take_along_axis(ids, order, 1), n)
        wall_rows, wall_idx, pieces_over = split_wall_rows(wall_rows, wall_idx.astype(jnp.int32), n_pieces, width, m, n)
        over = (jm.did_buffer_overflow | (jnp.sum(has) > n_wall_rows)
                | (jnp.max(jnp.sum(is_wall, 1)) > wall_capacity) | pieces_over)
        return NeighborList(idx.astype(jnp.int32), points, over, 0, wall_rows, wall_idx, backend=jm,
                            wall_rows_shape=(n_wall_rows, wall_capacity))

    def allocate(self, points, extra_capacity: int = 0) -> NeighborList:
        points = jnp.asarray(points)
        jm = self._fns().allocate(self._box(points), extra_capacity=extra_capacity)
        idx = np.asarray(jm.idx[:self.n_rows])
        n = points.shape[0]
        walls = (idx >= self.n_rows) & (idx < n)
        wall_shape = wall_table_shape(walls.sum(1), self.n_rows, idx.shape[1], self.capacity_multiplier, extra_capacity)
        return jax.jit(self._ours, static_argnums=(2,))(jm, points, wall_shape)

    def update(self, points, nbrs: NeighborList) -> NeighborList:
        """Inside jit: jax-md's update (a rebuild once a point moved skin/2); the wall table is read off
        again only after a rebuild."""
        jm = self._fns().update(self._box(points), nbrs.backend)
        rebuilt = jnp.any(jm.reference_position != nbrs.backend.reference_position)
        return lax.cond(rebuilt, lambda: self._ours(jm, points, nbrs.wall_rows_shape + nbrs.wall_idx.shape),
                        lambda: nbrs.set(backend=jm, overflow=nbrs.overflow | jm.did_buffer_overflow))

    def rebuild(self, points, nbrs: NeighborList) -> NeighborList:
        """Inside jit: always rebuild (same capacities); for benchmarks. jax-md rebuilds when its
        reference lies more than skin/2 away: it is moved by half the box along axis 0."""
        far = nbrs.backend.reference_position.at[:, 0].add(0.5 * self.side[0])
        jm = self._fns().update(self._box(points), nbrs.backend.set(reference_position=far))
        return self._ours(jm, points, nbrs.wall_rows_shape + nbrs.wall_idx.shape)


def make_jax_md_search(lo, hi, cutoff: float, skin: float, capacity_multiplier: float = 1.3,
                       n_rows: int | None = None, space=None) -> JaxMdSearch:
    """The jax-md backend for points mostly inside [lo, hi] (as ``jisph.neighbors.make_neighbor_search``)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    margin = float(cutoff + skin)
    per = np.zeros(len(lo), bool) if space is None else np.asarray(space.periodic)
    origin = lo - margin
    side = hi - lo + 2 * margin
    if space is not None:
        origin = np.where(per, space.lo, origin)
        side = np.where(per, space.side, side)
    if n_rows is None:
        raise ValueError("the jax-md neighbour backend needs n_rows (the fluid rows)")
    return JaxMdSearch(tuple(float(v) for v in origin), tuple(float(v) for v in side), tuple(bool(v) for v in per),
                       float(cutoff), float(skin), int(n_rows), float(capacity_multiplier))
