"""Density and the free surface (docs/method.md step 2): which fluid rows are Dirichlet rows of the
PPE, and the pressure they are given."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from . import operators as ops
from .space import displacement


@dataclass(frozen=True)
class SurfaceOptions:
    """A fluid particle is on the free surface when both rho / rho_lattice < density_ratio and
    div r < div_r (default 1.7 in 2-D, 2.4 in 3-D), or when div r < div_r_alone whatever its density
    (default 0.75 dim: spray particles that collide into clumps read rho above the lattice value,
    1.0-1.24, but div r 0.3-1.3; as interior rows they formed nearly singular islands of the PPE:
    260 kPa in a 4-particle clump of the 10 mm dam break). The surface rows take rho0 |g| dx / 2, the
    pressure half a spacing below the physical surface (docs/method.md step 4)."""

    density_ratio: float = 0.95
    div_r: float | None = None
    div_r_alone: float | None = None

    def __post_init__(self):
        if not 0.0 < self.density_ratio <= 1.5:
            raise ValueError(f"surface.density_ratio must be in (0, 1.5], got {self.density_ratio}")
        for k in ("div_r", "div_r_alone"):
            v = getattr(self, k)
            if v is not None and not 0.0 < v <= 3.0:
                raise ValueError(f"surface.{k} must be in (0, 3] or None (the default for the dimension), got {v}")

    def div_r_threshold(self, dim: int) -> float:
        return self.div_r if self.div_r is not None else {2: 1.7, 3: 2.4}[dim]

    def div_r_alone_threshold(self, dim: int) -> float:
        return self.div_r_alone if self.div_r_alone is not None else 0.75 * dim


def lattice_offsets(dim, reach):
    """The points of a unit lattice within ``reach`` spacings per axis (for rho_lattice)."""
    k = np.arange(-reach, reach + 1)
    mesh = np.meshgrid(*([k] * dim), indexing="ij")
    return np.stack([m.ravel() for m in mesh], -1).astype(float)


def lattice_reach(kernel, h_over_dx_max):
    return int(math.ceil(kernel.support * h_over_dx_max)) + 1


class Surface(NamedTuple):
    ratio: jnp.ndarray  # rho / rho_lattice over fluid and all wall particles
    ratio_wet: jnp.ndarray  # the same over fluid and wet wall particles
    div_r: jnp.ndarray
    surface: jnp.ndarray  # bool: a Dirichlet row
    normal: jnp.ndarray  # free-surface normal (from the concentration gradient)
    grad_c: jnp.ndarray
    near: jnp.ndarray  # on the surface or a neighbour of a surface particle
    p_surface: jnp.ndarray  # the Dirichlet value of each row


def free_surface(fp, table, mk, kin, images, wall_x, surface_offset, offsets, kernel, h, mass, rho0, g_mag, dx, dim,
                 options: SurfaceOptions, space=None, closed=False) -> Surface:
    """``images`` (``walls.Images``): the wall pairs with the wall's solid on conforming layers, so that
    the density, div r and the concentration gradient see the wall's surface where it is, not the
    wall grid's layers (off the grid those leave a gap of up to a spacing). ``closed``: the scene has
    no free surface (``Scene.free_surface`` False: a periodic box, a closed cavity): no row is a
    surface row."""
    pf, dtype = fp.pairs, offsets.dtype
    w0 = kernel.w(jnp.zeros((), dtype), h)
    rho_lattice = mass * jnp.sum(kernel.w(jnp.sqrt(jnp.sum(offsets**2, -1)), h))
    # Both surface tests see fluid and *wet* wall particles only: wall particles above the waterline
    # (dry markers) would fill a corner particle's support and hide the free surface (in a 3-D tank
    # corner div r read 2.47 against the 2.4 threshold; 2.16 without the dry walls), and a splash
    # touching only dry walls would be an interior row without fluid neighbours.
    ip, v_img = images.pairs, images.volume
    v_img_wet = jnp.where(images.wet, v_img, 0.0)
    rho_f = ops.density(pf, rho0 * fp.v_fluid, mass, w0)
    ratio = (rho_f + rho0 * table.to_rows(ops.row_sum(ip.w * v_img))) / rho_lattice
    ratio_wet = (rho_f + rho0 * table.to_rows(ops.row_sum(ip.w * v_img_wet))) / rho_lattice
    div_r = ops.position_divergence(pf, fp.v_fluid) + table.to_rows(ops.position_divergence(ip, v_img_wet))
    # a row with (almost) no fluid neighbours is a splash: Dirichlet, never an interior row (with only
    # wall neighbours its PPE row would be singular under mvmrg)
    n_fluid_nb = ops.row_sum((pf.mask & fp.is_fluid_j).astype(jnp.int32))
    div_r_alone = options.div_r_alone_threshold(dim)
    soft_surface = (ratio_wet < options.density_ratio) & (div_r < options.div_r_threshold(dim))
    # the free-surface normal from the concentration gradient over fluid AND wall particles: in a wall
    # corner the walls fill the support sideways and the normal stays vertical
    grad_c = (ops.concentration_gradient(pf, fp.v_fluid)
              + table.to_rows(ops.concentration_gradient(ip, v_img)))
    normal = -grad_c / jnp.sqrt(jnp.sum(grad_c**2, -1, keepdims=True) + (1e-6 / dx) ** 2)
    gap = wall_gap(table, kin, wall_x, surface_offset, normal, ratio_wet, dx, space)
    # the rule for spray clumps (div r < div_r_alone) is vetoed too unless the row reads compressed:
    # at dx = 20 mm a particle a spacing from a disc had rho/rho_lat 0.79 and div r 1.38 (clumps read
    # 1.0-1.24)
    clump = (div_r < div_r_alone) & ~(gap & (ratio_wet < 1.0))
    surface = (soft_surface & ~gap) | clump | (n_fluid_nb < 3)
    if closed:
        surface = jnp.zeros_like(surface)
    near = surface | ops.max_over_neighbors(pf, ops.gather(surface, fp.idx_fluid_only) & fp.is_fluid_j)
    # The Dirichlet value: the top particle centres lie dx/2 below the physical surface (with p = 0
    # there the still tank's floor reads -2.5 %); a uniform value shifts the pressure of each water
    # body and leaves its gradient alone (docs/method.md step 4)
    p_surface = jnp.full_like(ratio, rho0 * g_mag * dx / 2)
    return Surface(ratio, ratio_wet, div_r, surface, normal, grad_c, near, p_surface)


def wall_gap(table, kin, wall_x, surface_offset, normal, ratio_wet, dx, space=None):
    """Rows whose missing support is a gap to a wall they face, not a free surface.

    Lattice water beside a wall that does not conform to the grid leaves gaps of up to about a spacing
    (the fill keeps dx/2 from the surface): around a 2-D disc at dx = 10 mm 16 of the 40 particles
    next to it read rho/rho_lat 0.82-0.88 and div r 1.5-1.7, took the Dirichlet value deep under
    water, pulled the whole tank's pressure 1.4 kPa down and the still water went unstable. Vetoed:
    the surface test's normal points at the surface point of a wet wall particle within 1.5 dx (within
    45 degrees of it) whose wall faces the particle (n_w . n < -1/2). At a waterline beside a wall the
    normal is along the wall (n_w . n ~ 0), and above a floor it is along the floor's normal: neither
    is vetoed. Only in slow, well-filled water, where the gap is the lattice's: a fast row (spray, a
    sheet running along a wall) or a sparse one (rho/rho_lat < 0.75: a sheet a particle or two thick)
    is a real free surface beside a wall."""
    to_sp = displacement(space, table.at_walls(wall_x + surface_offset), table.x_rows[:, None, :])
    dist_sp = jnp.sqrt(jnp.sum(to_sp**2, -1) + (1e-6 * dx) ** 2)
    normal_r = table.at_rows(normal)
    ahead = jnp.sum(to_sp * normal_r[:, None, :], -1) > 0.7 * dist_sp
    facing = jnp.sum(kin.normal * normal_r[:, None, :], -1) < -0.5
    gap_w = jnp.any(table.pairs.mask & kin.wet & facing & ahead & ~kin.fast & (dist_sp < 1.5 * dx), axis=1)
    return (table.to_rows(gap_w.astype(jnp.int32)) > 0) & (ratio_wet >= 0.75)
