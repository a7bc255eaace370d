"""The generalised wall boundary condition (Adami, Hu & Adams 2012, J. Comput. Phys. 231:7057),
the wall treatment of most SPH codes: each wall particle's pressure is extrapolated from the fluid
around the wall particle itself, by a Shepard sum with the hydrostatic and wall-acceleration term,

    p_w = sum_i W(x_w - x_i) V [p_i + rho0 (g - a_w).(x_w - x_i)] / sum_i W(x_w - x_i) V,

no marker involved. Explicit in the pressure equation like pseudo-Neumann: p_w from the last step's
pressure, and p_w^(i) = p_w + N_iw, the no-penetration term that makes the projection hold the
fluid out of the wall. A wall particle whose kernel completeness is at most ``dry_threshold`` reads 0.
The markers still give the wall velocity (viscosity) and the wet flags of the free-surface test.

One departure from the formula, shared with the corrected marker of the other treatments: a fast
free-surface row (spray, faster than sqrt(g dx) relative to the wall) enters with the normal part of
its hydrostatic offset only, and a surface row under a ceiling with none (``NeumannData.hydro_marker``,
docs/method.md step 4): a spray particle's pressure is the surface value, not a hydrostatic field to
extrapolate along the wall.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import jax.numpy as jnp

from ..walls import Markers, marker_shepard
from .base import SolveInputs, register
from .pseudo_neumann import ExplicitWall


@register
@dataclass(frozen=True)
class GeneralisedWall(ExplicitWall):
    """dry_threshold: a wall particle whose kernel completeness sum_i W V is at most this reads 0.
    The default 0 extrapolates wherever a fluid particle is in the support, as Adami et al. do: the
    second wall layer is seen only by fluid 2 dx and more away (completeness below 0.01 at h/dx 1.3),
    and with a threshold of 0.01 it read 0 and the still tank's bottom read -0.8 %."""

    dry_threshold: float = 0.0

    name: ClassVar[str] = "generalised_wall"
    default_marker_scale: ClassVar[float] = 1.0  # the markers serve the wall velocity only

    def __post_init__(self):
        if not 0.0 <= self.dry_threshold < 1.0:
            raise ValueError(f"boundary.dry_threshold must be in [0, 1), got {self.dry_threshold}")

    def wall_pressure(self, s: SolveInputs, p):
        w = s.table.pairs.w * s.fluid_volume  # the kernel at the wall particle (0 outside the support)
        compl = s.table.to_walls(w)
        dry = compl <= self.dry_threshold
        at_wall = Markers(w, compl, dry, jnp.where(dry, 1.0, compl))
        return jnp.where(dry, 0.0, marker_shepard(at_wall, s.table, p, s.neumann.hydro_marker))
