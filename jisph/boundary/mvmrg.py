"""MVMRG (modified virtual marker with regular grid): the marker on the wall surface, and the
non-homogeneous Neumann condition dp/dn = rho0 (g - a).n + (rho0/dt)(u* - U).n solved in the PPE.

For a fluid row i and a wall particle w the wall pressure is the per-pair value
p_w^(i) = p_i + H_iw + N_iw + c_iw. With c = 0 this eliminates p_w from the matrix, which stays the
symmetric fluid-fluid operator (CG). The deferred correction c_iw = P_w - p_i - H_iw, P_w the marker
value on the surface, comes from ``sweeps`` re-solves within the step (or, ``lagged``, from the last
step's pressure); its fixed point is the fully coupled marker system (docs/method.md step 4).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import jax.numpy as jnp

from .base import SolveInputs, WallSolve, register

MARKERS = ("corrected", "plain")


@register
@dataclass(frozen=True)
class MVMRG:
    """sweeps: deferred-correction sweeps per step (each one CG solve); relaxation: their omega.
    lagged: the step's first solve already takes the correction from the markers of the last step's
    pressure; with ``sweeps=0`` one CG solve per step (2-D Lobovsky dx 5 mm: 129 -> 103 ms per step,
    still tanks unchanged), but NOT stable with strong viscosity at the walls (a shear flow in a 20 mm
    tank with nu = 1e-2 m^2/s grew from 0.02 to 0.08 m/s in 20 steps): an option, not the default.
    correction_gain: the correction of a wall pair enters a row's equation scaled by
    min(1, gain * sum_fluid a / sum_wall a), so a row coupled mostly to walls does not amplify it more
    than ``gain`` times (None: unscaled). On the 3-D bunny at dx = 20 mm two fluid particles squeezed
    onto the floor under it (fluid shares of the row 0.02-0.05; 99 % of rows above 0.56) amplified
    their correction about 20 times per step, from 60 Pa to 1.9 MPa in two steps. With 1 the 3-D tank
    0.3 dx off the wall grid settles to 0.39 / 0.24 m/s at dx = 40 / 25 mm instead of 1.47 / 3.48 m/s.
    marker: ``"corrected"`` (the Shepard value of p_k + rho0 (g - a_w).(X_w - x_k): exact for
    hydrostatics) or ``"plain"`` (Shepard of p_k plus the offset marker -> wall)."""

    sweeps: int = 1
    lagged: bool = False
    relaxation: float = 1.0
    correction_gain: float | None = 1.0
    marker: str = "corrected"

    name: ClassVar[str] = "mvmrg"
    default_marker_scale: ClassVar[float] = 1.0

    def __post_init__(self):
        if not (isinstance(self.sweeps, int) and 0 <= self.sweeps <= 20):  # each is a CG solve, unrolled in the step
            raise ValueError(f"boundary.sweeps must be an integer in [0, 20], got {self.sweeps!r}")
        if not (0.0 < self.relaxation <= 1.0):
            raise ValueError(f"boundary.relaxation must be in (0, 1], got {self.relaxation}")
        if self.correction_gain is not None and not self.correction_gain > 0:
            raise ValueError(f"boundary.correction_gain must be > 0 or None, got {self.correction_gain}")
        if self.marker not in MARKERS:
            raise ValueError(f"boundary.marker = {self.marker!r} is not one of {list(MARKERS)}")

    def wall_diagonal(self, aw_sum):
        return 0.0  # the wall values are eliminated

    def _correction_scale(self, s: SolveInputs):
        if self.correction_gain is None:
            return jnp.ones_like(s.diag_f)
        # a row coupled mostly to walls (a particle squeezed into a wedge) would amplify the markers'
        # correction by sum a_w / sum a_f (safe division: a row without wall pairs divides by 1, so no
        # 0 * inf in the derivative)
        has_walls = s.aw_sum > 1e-6 * (s.diag_f + s.aw_sum)
        share = self.correction_gain * s.diag_f / jnp.where(has_walls, s.aw_sum, 1.0)
        scale = jnp.where(has_walls, jnp.minimum(1.0, share), 1.0)
        # only interior rows amplify it (their PPE rows); a free-surface row's pressure is given, and it
        # sees the markers' values in full (a lone spray particle by a wall has no fluid coefficients at
        # all, so a scale 0 left it the extrapolation H_iw)
        return jnp.where(s.interior, scale, 1.0)

    def solve(self, s: SolveInputs) -> WallSolve:
        t, nd = s.table, s.neumann
        corr_scale = self._correction_scale(s)

        def correction(p_iter):  # c_iw = P_w - p_i - H_iw from the markers of a pressure iterate
            pw_pair = t.at_walls(s.marker_pressure(p_iter, self.marker == "plain"))
            c = jnp.where(nd.dry | ~t.real, 0.0, pw_pair - t.at_rows(p_iter)[:, None] - nd.hydro_elim)
            return t.at_rows(corr_scale)[:, None] * c

        rhs = s.rhs_fixed + s.wall_rhs(nd.hydro_elim + nd.no_pen)
        if self.lagged:
            corr = correction(s.p_prev)
            p, info = s.solve(rhs + s.wall_rhs(corr), s.p0)
        else:
            corr = jnp.zeros_like(s.a_w)
            p, info = s.solve(rhs, s.p0)
        iters = info.iterations
        for _ in range(self.sweeps):
            c_new = correction(p)
            corr = self.relaxation * c_new + (1.0 - self.relaxation) * corr
            p, info = s.solve(rhs + s.wall_rhs(corr), p)
            iters = iters + info.iterations
        p_wall_pair = t.at_rows(p)[:, None] + nd.hydro_elim + nd.no_pen + corr
        return WallSolve(p, p_wall_pair, iters, info)

    def wall_pressure(self, s: SolveInputs, p):
        return s.marker_pressure(p, self.marker == "plain")
