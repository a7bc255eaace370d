"""Fixed-capacity neighbour lists (jax-md cell lists with a skin).

``allocate`` runs outside jit (it sizes the buffers from the current positions); ``update`` runs inside
the jitted step and rebuilds the list only when some point moved more than half the skin. If the
capacity is exceeded, ``did_buffer_overflow`` becomes True; the run loop (``jisph.run``) then
re-allocates outside jit and redoes the chunk, so no neighbour is ever silently dropped.

Positions are shifted by ``origin`` so that the cell grid covers ``[0, box)``; points outside it are still
found (jax-md wraps cell indices and checks true distances), only less efficiently.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax_md import partition, space


class NeighborSearch(NamedTuple):
    """How to build and update the list; settled when the step is built."""

    fn: partition.NeighborFn
    origin: jnp.ndarray
    cutoff: float
    skin: float

    def allocate(self, points, extra_capacity: int = 0):
        return self.fn.allocate(jnp.asarray(points) - self.origin, extra_capacity=extra_capacity)

    def update(self, points, nbrs):
        return self.fn.update(points - self.origin, nbrs)


def make_neighbor_search(lo, hi, cutoff: float, skin: float, capacity_multiplier: float = 1.3):
    """Neighbour search for points inside the box [lo, hi] (metres) with interaction radius ``cutoff``.

    ``skin``: extra radius kept in the list; the list is rebuilt once a point has moved skin/2.
    """
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    margin = 2.0 * (cutoff + skin)
    origin = lo - margin
    box = (hi - lo) + 2.0 * margin
    displacement, _ = space.free()
    fn = partition.neighbor_list(
        displacement,
        jnp.asarray(box),
        cutoff,
        dr_threshold=skin,
        capacity_multiplier=capacity_multiplier,
        format=partition.Dense,
    )
    return NeighborSearch(fn, jnp.asarray(origin), float(cutoff), float(skin))


def brute_force_neighbors(points: np.ndarray, cutoff: float) -> list[set[int]]:
    """Reference neighbour sets (numpy, O(N^2)); for tests."""
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    n = len(points)
    return [set(np.nonzero((d[i] < cutoff) & (np.arange(n) != i))[0].tolist()) for i in range(n)]
