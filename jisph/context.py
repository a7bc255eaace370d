"""What a scene's effects see during one step (``jisph.effects``)."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from . import operators as ops
from .walls import marker_linear, markers, wall_velocity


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

    def wall_velocity(self):
        """u_w from mirror markers X_w + 2 d n (``jisph.walls.wall_velocity``: no-slip or slip, per
        WallOptions), whatever the pressure's marker."""

        def f():
            with jax.named_scope("wall_velocity"):
                mirror = self.wall_x + 2.0 * self.wall_depth[:, None] * self.wall_n
                mk = markers(self.table, mirror, self.kernel, self.h, self.volume, self.dx, self.walls.dry_threshold,
                             self.space)
                return wall_velocity(mk, self.table, self.u, self.wall_u, self.wall_n, self.walls, self.dx)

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

    def image_velocity(self):
        """u at each wall image (``walls.Images``: the wall's solid on the layers a grid-conforming
        wall would have), mirrored through the surface: 2U - u' (slip: the normal part of u' - U
        mirrored only), u' the fluid velocity at the image's mirror point from the linear MLS fit at
        its wall particle's mirror point X_w + 2 d n (value and slope; one fit per wall particle,
        not per image); a dry one takes U."""

        def f():
            with jax.named_scope("wall_velocity"):
                return images()

        def images():
            geom = self.geom
            mirror = self.wall_x + 2.0 * self.wall_depth[:, None] * self.wall_n
            mk = markers(self.table, mirror, self.kernel, self.h, self.volume, self.dx, self.walls.dry_threshold,
                         self.space)
            value, slope = marker_linear(mk, self.table, self.u, self.dx, slope=True)  # (n_w, dim), (n_w, dim, dim)
            x_img = self.wall_x[:, None, :] + geom.image_offset  # (n_w, 3, dim)
            d_img = self.wall_depth[:, None] - jnp.sum(geom.image_offset * self.wall_n[:, None, :], -1)
            at = x_img + 2.0 * d_img[..., None] * self.wall_n[:, None, :] - mirror[:, None, :]  # from X'_w
            um = value[:, None, :] + jnp.einsum("wid,wdk->wik", at, slope)
            uw = self.wall_u[:, None, :]
            if self.walls.velocity == "no_slip":
                u_img = 2.0 * uw - um
            else:
                n = self.wall_n[:, None, :]
                u_img = um - 2.0 * jnp.sum((um - uw) * n, -1, keepdims=True) * n
            u_img = jnp.where(mk.dry[:, None, None], uw, u_img)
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
