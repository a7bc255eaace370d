"""What a scene's effects see during one step (``jisph.effects``)."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import operators as ops
from .walls import wall_velocity


class StepContext:
    """The step's pair tables and fields for the effects. Expensive quantities are computed on first
    use only, so an effect that is not in the scene costs nothing (it is never traced).

    Attributes: dtype, dx, dt, h, x, u (u^n), pf (fluid-row pairs, ``operators.Pairs``), L
    (renormalisation), a_all (Laplacian coefficients), v_all (neighbour volumes), idx_fluid_only,
    idx_wall_local, is_wall_j, surface, config (``jisph.Config``), and the wall data (table, markers,
    wall_u, wall_n, wall_depth, walls: ``jisph.walls.WallOptions``), space (``jisph.space.Space``
    of a periodic scene, None in free space: pair vectors by ``jisph.space.displacement``)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)
        self._cache = {}

    def _cached(self, key, fn):
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    def wall_velocity(self):
        """u_w from the markers (``jisph.walls.wall_velocity``: no-slip or slip, per WallOptions)."""

        def f():
            with jax.named_scope("wall_velocity"):
                return wall_velocity(self.markers, self.table, self.u, self.wall_u, self.wall_n, self.walls)

        return self._cached("wall_velocity", f)

    def neighbour_velocity(self):
        """u_j for every fluid-row pair: fluid velocity, or the wall velocity for wall neighbours."""
        def f():
            uf = ops.gather(self.u, self.idx_fluid_only)
            uw = ops.gather(self.wall_velocity(), self.idx_wall_local)
            return jnp.where(self.is_wall_j[..., None], uw, uf)

        return self._cached("u_j", f)

    def laplacian_gain(self):
        """1 / M, M = sum_j V F(r_j) x_j^2 over the unit lattice within the support (spacing dx): the
        Morris Laplacian's second moment, exactly 1 in the continuum but 0.963 at h/dx 1.3 and 0.983
        at 1.6 on the lattice (Wendland C2, 2-D), whatever dx. With it the Laplacian of a quadratic
        field is exact on the lattice."""
        def f():
            r2 = jnp.sum(self.offsets**2, -1)
            r = jnp.sqrt(jnp.maximum(r2, 1e-30))
            inside = (r2 > 0) & (r < self.kernel.support * self.h)
            dw = jnp.where(inside, self.kernel.dw(r, self.h), 0.0)
            f_r = -dw * r / (r2 + (0.1 * self.h) ** 2)
            return self.offsets.shape[-1] / jnp.sum(self.volume * f_r * r2)

        return self._cached("laplacian_gain", f)

    def velocity_laplacian(self):
        return self._cached("lap_u", lambda: self.laplacian_gain() * ops.laplacian(self.a_all, self.u, self.neighbour_velocity()))

    def velocity_gradient(self):
        return self._cached("grad_u", lambda: ops.vector_gradient(self.pf, self.v_all, self.u, self.neighbour_velocity(), self.L))

    def concentration_gradient(self):
        return self.grad_c

    def surface_normal(self):
        return self.normal_fluid

    def near_surface(self):
        return self.near_surf
