"""The domain's geometry: free space, or periodic along some axes (a box [lo, lo + side) there).

``Space`` is static (hashable: settled when the step is built). ``displacement(a, b)`` is a - b with
the minimum image along the periodic axes, ``wrap(x)`` puts positions back into the box. Every pair
vector of the step goes through ``displacement``; in free space it is the plain difference (the
compiled step is the same as without it).

The minimum image is d - side round(d / side): exact (bit for bit a - b) for a pair that does not
cross the box, and its derivative is 1. (jax-md's ``space.periodic`` writes it mod(d + side/2, side)
- side/2, which rounds every pair vector at the box's scale: in float32 about 6e-8 side, 6e-6 of a
spacing in a box of 100 spacings.)
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


class Space(NamedTuple):
    lo: tuple  # (dim,) box corner (m); used along periodic axes only
    side: tuple  # (dim,) box size (m)
    periodic: tuple  # (dim,) bool

    @property
    def any_periodic(self) -> bool:
        return any(self.periodic)

    def displacement(self, a, b):
        """a - b, the minimum image along periodic axes (broadcasting; (..., dim))."""
        d = a - b
        if not self.any_periodic:
            return d
        side = jnp.asarray(np.where(self.periodic, self.side, 1.0), d.dtype)
        wrapped = d - side * jnp.round(d / side)
        return jnp.where(jnp.asarray(self.periodic), wrapped, d)

    def wrap(self, x):
        """Positions put back into [lo, lo + side) along periodic axes."""
        if not self.any_periodic:
            return x
        lo = jnp.asarray(self.lo, x.dtype)
        side = jnp.asarray(np.where(self.periodic, self.side, 1.0), x.dtype)
        inside = lo + jnp.mod(x - lo, side)
        return jnp.where(jnp.asarray(self.periodic), inside, x)

    def wrap_numpy(self, x: np.ndarray) -> np.ndarray:
        if not self.any_periodic:
            return x
        lo, side = np.asarray(self.lo), np.where(self.periodic, self.side, 1.0)
        return np.where(self.periodic, lo + np.mod(x - lo, side), x)


def make_space(domain, periodic) -> Space | None:
    """The space of a scene with ``domain`` (lo, hi) and ``periodic`` (per axis; () or all False: free)."""
    if not periodic or not any(periodic):
        return None
    lo, hi = (np.asarray(v, float) for v in domain)
    return Space(tuple(float(v) for v in lo), tuple(float(v) for v in hi - lo), tuple(bool(p) for p in periodic))


def displacement(space: Space | None, a, b):
    """a - b in ``space`` (None: free space)."""
    return a - b if space is None else space.displacement(a, b)
