"""Pseudo-Neumann: the marker at the mirror point X_w + 2 d n, the wall pressure explicit.

p_w^(i) = P_w + N_iw with P_w the marker value of the *previous* step's pressure: the wall values are
known (Dirichlet) in the PPE, so the walls add their coefficients to the diagonal and their values to
the right-hand side (docs/method.md step 4).

The seed paper's marker value is the plain Shepard sum of the fluid pressure at the marker plus the
hydrostatic offset from marker to wall particle (``marker="plain"``): it reads the wall pressure low
(the paper's Fig. 7-8 deficit; the still tank's floor -1.4 % at dx 10 mm, -0.8 % in 3-D), because the
kernel sum around a marker near the wall samples mostly shallower fluid, and the tank never settles.
The corrected sum (the default) adds each fluid particle's own hydrostatic offset to the wall
particle and is exact for hydrostatics (-0.07 %; experiments/hydrostatic.py runs both).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from .base import SolveInputs, WallSolve, register
from .mvmrg import MARKERS


@dataclass(frozen=True)
class ExplicitWall:
    """The solve of a treatment whose wall values are known from the last step's pressure."""

    def wall_diagonal(self, aw_sum):
        return aw_sum

    def solve(self, s: SolveInputs) -> WallSolve:
        pw_pair = s.table.at_walls(self.wall_pressure(s, s.p_prev))
        p_wall_pair = pw_pair + s.neumann.no_pen
        p, info = s.solve(s.rhs_fixed + s.wall_rhs(p_wall_pair), s.p0)
        return WallSolve(p, p_wall_pair, info.iterations, info)


@register
@dataclass(frozen=True)
class PseudoNeumann(ExplicitWall):
    """marker: ``"corrected"`` (default: exact for hydrostatics) or ``"plain"`` (the seed paper's)."""

    marker: str = "corrected"

    name: ClassVar[str] = "pseudo_neumann"
    default_marker_scale: ClassVar[float] = 2.0

    def __post_init__(self):
        if self.marker not in MARKERS:
            raise ValueError(f"boundary.marker = {self.marker!r} is not one of {list(MARKERS)}")

    def wall_pressure(self, s: SolveInputs, p):
        return s.marker_pressure(p, self.marker == "plain")
