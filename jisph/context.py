"""What a scene's effects see during one step (``jisph.effects``)."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import operators as ops
from .walls import marker_linear, markers, mirrored


class StepContext:
    """The step's pair tables and fields for the effects. Expensive quantities are computed on first
    use only, so an effect that is not in the scene costs nothing (it is never traced).

    Attributes: dtype, dx, dt, h, x, u (u^n), pf (fluid-row pairs, ``operators.Pairs``), L
    (renormalisation), a_all (Laplacian coefficients), v_all (neighbour volumes), idx_fluid_only,
    idx_wall_local, is_wall_j, surface, config (``jisph.Config``), and the wall data (table, markers,
    wall_u, wall_n, wall_depth, wall_x, geom, images, walls: ``jisph.walls.WallOptions``), a_f (the
    Laplacian coefficients of the fluid slots), kernel, offsets (the unit lattice in the support),
    space (``jisph.space.Space`` of a periodic scene, None in free space: pair vectors by
    ``jisph.space.displacement``)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)
        self._cache = {}

    def _cached(self, key, fn):
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    def mirror_fit(self):
        """(markers, value, slope): the linear MLS fit of the fluid velocity at each wall particle's
        mirror point X_w + 2 d n (``walls.marker_linear``), whatever the pressure's marker; shared by
        the wall particles' and the images' velocities."""

        def f():
            with jax.named_scope("wall_velocity"):
                mk = markers(self.table, self.geom.markers(self.wall_x, 2.0), self.kernel, self.h, self.volume, self.dx,
                             self.walls.dry_threshold, self.space)
                return (mk,) + marker_linear(mk, self.table, self.u, self.dx, slope=True)

        return self._cached("mirror_fit", f)

    def wall_velocity(self):
        """u_w of the wall particles from their mirror points (``walls.mirrored``: no-slip or slip, per
        WallOptions)."""
        mk, value, _ = self.mirror_fit()
        return self._cached("wall_velocity", lambda: mirrored(value, self.wall_u, self.wall_n, mk.dry, self.walls))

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

    def image_velocity(self):
        """u at each wall image (``walls.Images``: the wall's solid on the layers a grid-conforming
        wall would have), ``walls.mirrored`` from the fluid velocity at the image's mirror point, read
        off its wall particle's fit (``mirror_fit``: value and slope; one fit per wall particle, not
        per image)."""

        def f():
            mk, value, slope = self.mirror_fit()
            um = value[:, None, :] + jnp.einsum("wid,wdk->wik", self.geom.image_mirror_offset, slope)
            u_img = mirrored(um, self.wall_u[:, None, :], self.wall_n[:, None, :], mk.dry, self.walls)
            return u_img.reshape(-1, u_img.shape[-1])

        return self._cached("image_velocity", f)

    def velocity_laplacian(self):
        """nu's Laplacian of u: Morris's sum over the fluid neighbours, and over the walls' images
        (not the wall particles: off the grid those sit up to a spacing from where a conforming
        wall's layers would, and the wall was felt there), times ``laplacian_gain``."""

        def f():
            fluid = ops.laplacian(self.a_f, self.u, ops.gather(self.u, self.idx_fluid_only))
            ip = self.images.pairs
            a_img = 2.0 * self.images.volume * ip.f
            u_img = ops.gather(self.image_velocity(), ip.idx)
            walls = self.table.to_rows(ops.laplacian(a_img, self.table.at_rows(self.u), u_img))
            return self.laplacian_gain() * (fluid + walls)

        return self._cached("lap_u", f)

    def velocity_gradient(self):
        return self._cached("grad_u", lambda: ops.vector_gradient(self.pf, self.v_all, self.u, self.neighbour_velocity(), self.L))

    def concentration_gradient(self):
        return self.grad_c

    def surface_normal(self):
        return self.normal_fluid

    def near_surface(self):
        return self.near_surf
