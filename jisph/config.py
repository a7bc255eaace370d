"""Static solver choices (hashable; settled when the step is built, so the compiled step has no
branches on them). Continuous, differentiable values live in ``jisph.state.Params`` instead."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

BOUNDARIES = ("mvmrg", "pseudo_neumann")
WALL_VELOCITIES = ("slip", "no_slip")
WALL_FLUX_VELOCITIES = ("curved", "marker", "row")
MARKER_INTERPOLATIONS = ("corrected", "plain")
SURFACE_PRESSURES = ("half_layer", "half_layer_normal", "zero")
NEGATIVE_PRESSURES = ("clamp", "keep")
PRECONDITIONERS = ("multigrid", "jacobi")
H_OVER_DX_RANGE = (1.0, 1.6)  # the h/dx that keep the 2-D still tank still for 10 s (experiments/stability.py; 2.0 drifts)


@dataclass(frozen=True)
class Config:
    """How the scene is solved.

    boundary: ``"mvmrg"`` (marker on the surface, Neumann condition solved in the PPE) or
        ``"pseudo_neumann"`` (mirror marker, wall pressure explicit from the last step).
    wall_velocity: ``"slip"`` or ``"no_slip"`` (wall velocity from the markers, used by viscosity).
    marker_interpolation: ``"corrected"`` (Shepard of p_k + rho0 (g - a).(X_w - x_k): exact for
        hydrostatics) or ``"plain"`` (Shepard of p_k, then the hydrostatic offset marker -> wall).
    preconditioner: of the CG pressure solve, ``"multigrid"`` (aggregation W-cycle on background cells,
        ``jisph.multigrid``) or ``"jacobi"``.
    multigrid_refresh: the multigrid's grid operators are assembled at most this many steps apart
        (at steps 0, m, 2m, ..., and at the step after one whose CG iterations exceeded those of the
        assembling step by 20 %, at least 2) and kept in ``State.multigrid`` in between
        (``jisph.multigrid.GridOperators``); the particle level always uses the step's own matrix, so
        the solve converges to the same tolerance either way, and only the iteration count changes
        (1: every step). 2-D dam break at dx = 5 mm to t* 7: 10 took 191 s (12.5 CG iterations per
        step on average) against 200-203 s (11.9) with 1; 20: 190 s (12.7) (docs/results.md).
    mvmrg_sweeps: deferred-correction sweeps per step (each one CG solve); sweep_relaxation: omega.
    mvmrg_lagged: the step's first solve already takes the deferred correction from the markers of the
        last step's pressure; with ``mvmrg_sweeps=0`` one CG solve per step (2-D Lobovsky dx 5 mm:
        129 -> 103 ms per step, still tanks unchanged), but NOT stable with strong viscosity at the
        walls (a shear flow in a 20 mm tank with nu = 1e-2 m^2/s grew from 0.02 to 0.08 m/s in 20
        steps): an option, not the default (docs/method.md).
    mvmrg_correction_gain: the deferred correction of a wall pair enters a row's pressure equation
        scaled by min(1, gain * sum_fluid a / sum_wall a), so a row coupled mostly to walls does not
        amplify it more than ``gain`` times (None: unscaled). Why, *measured* on the 3-D bunny at dx =
        20 mm: two fluid particles squeezed onto the floor under the bunny had fluid shares of the
        row of 0.02-0.05 (99 % of rows: above 0.56); each one's markers saw the other, the sweep
        amplified the pair's correction about 20 times per step, their pressures went from 60 Pa to
        1.9 MPa in two steps and one was kicked to 11.4 m/s. Rows with a fluid share of at least
        1 / (1 + gain) are untouched. With the default 1, the 3-D still tank 0.3 dx off the wall grid
        (corner rows' fluid share 0.10) settles to 0.39 / 0.24 m/s at dx = 40 / 25 mm instead of
        1.47 / 3.48 m/s (bottom error -6.6 / -3.4 % against -8.6 / -3.3 %); on the grid it is unchanged
        (-0.136 %, 0.003 m/s), and the 2-D tank tests pass.
    cg_tol, cg_maxiter: relative residual target and iteration cap of each pressure solve.
    surface_density_ratio, surface_div_r: a fluid particle is on the free surface when both
        rho / rho_lattice < surface_density_ratio and div r < surface_div_r (default 1.7 in 2-D,
        2.4 in 3-D). surface_pressure: Dirichlet value there. ``"half_layer"`` (default) =
        rho0 |g| dx / 2 at every surface row: the top particle centres lie dx/2 below the physical
        surface (with 0 the still tank's floor reads -2.5 %), and a uniform value shifts the pressure
        of a water body without changing its gradient, so the dynamics are those of ``"zero"``.
        ``"half_layer_normal"`` = rho0 |g.n| dx / 2 with n the local surface normal (exact for a
        tilted still surface, but it varies along a ragged one: the 2-D still tank at dx = 10 mm
        went unstable, 0.1 m/s at t = 7.9 s and 2.7 m/s at 10 s, sooner with a smaller time step;
        uniform and zero: 0.000 m/s at 10 s). ``"zero"``: p = 0.
    surface_div_r_alone: a fluid particle with div r below this is on the free surface whatever its
        density (default 0.75 dim: 1.5 in 2-D, 2.25 in 3-D; the interior value is dim). Spray particles
        that collide into clumps read rho above the lattice value (1.0-1.24) but div r 0.3-1.3; as
        interior rows they formed weakly coupled, nearly singular islands of the PPE (260 kPa in a
        4-particle clump of the 10 mm dam break, which kicked its neighbours to 13 m/s; +-20 kPa
        flickering from step to step in the spray cloud of the 5 mm run). Still tanks are unchanged.
    negative_pressure: ``"clamp"`` (default): the pressure gradient of the corrector uses max(p, 0) for the
        fluid values, and each wall value keeps its offset from its row's pressure (the hydrostatic and
        Neumann data; it may stay negative); the PPE solution itself is kept, as the next warm start.
        ``"keep"`` uses p as solved. Suction in thin, fast sheets ejected spray and made the 5 mm dam break explode (see
        docs/method.md); hydrostatic pressures are positive, so still water is unaffected.
    max_gradient_gain: the renormalisation matrix of the gradient amplifies no direction more than this
        (singular values of the moment matrix floored at its inverse; None: no bound, only isolated
        particles fall back to the identity). A full support has singular values 1 and a flat free
        surface about 1/2, so the default 3 leaves them exact and bounds only sparse rows (a convex
        corner of the water, spray, a particle passing a solid's corner): unbounded, a particle falling
        past the 5 mm plate's corner with one fluid neighbour was kicked by (-3.4, -1.6) m/s in one
        step (docs/results.md, stability).
    wall_guard: put a fluid particle that ends a step inside a wall particle's cell, behind its surface,
        back on the surface and remove its approach velocity (counted per step in
        ``Diagnostics.wall_corrections``); False only reports the depth (``Diagnostics.penetration``).
    h_over_dx_max: the largest smoothing length allowed; the neighbour cutoff and the number of wall
        layers are sized for it.
    cfl, dt: time step; dt = cfl * h / U (U the scene's velocity scale), or the value given.
    skin: neighbour-list skin in units of dx.
    neighbor_capacity: a row of the neighbour list has room for this many times the most neighbours
        any row has when the list is allocated (a cell of its grid likewise); on overflow the run
        loop re-allocates and redoes the chunk. Every pair pass of the step runs over the row width,
        so room costs time: 1.3 gave 47 slots at the 3.5 mm dam break for 36 listed per row, and the
        5 mm dam break's step took 96 ms against 71 ms with 1.1 (docs/results.md, throughput).
    dry_threshold: a marker whose kernel completeness is below this is dry (wall pressure 0, or
        per-pair elimination under MVMRG).
    dtype: "float32" (default, fast) or "float64" (gradient checks; needs jax x64 enabled).
    ppe_hydrostatic_consistency: add rho0 g . sum_j a_ij x_ij to each PPE row, so that the hydrostatic
        field solves the discrete system wherever the support is not symmetric (walls off the grid,
        curved walls); False: the plain operator (docs/method.md step 4).
    wall_flux_velocity: the normal velocity in the wall-flux term N_iw: ``"marker"`` the fluid
        velocity interpolated at the wall particle's marker, ``"row"`` the row's own velocity
        (which pushes a particle along a curved wall), ``"curved"`` (default) the marker's at the wall
        particles of curved solids (meshes, discs, balls) and the row's at flat walls (where the
        marker's let the still tanks' surface drift; docs/method.md step 4).
    wall_gap_not_surface: a particle whose missing support is a gap (within 1.5 dx) to a wall that
        faces it is not a free-surface particle (docs/method.md step 2).
    ceiling_holds_surface: False (default): a wall facing along gravity (a lid, an overhang) does not
        hold free-surface particles up by the hydrostatic offset and the wall-flux term; True: the old
        behaviour, in which drops under a lid hung still (docs/method.md step 4).
    curved_wall_guard: with ``wall_guard``, curved solids at rest (meshes, discs, balls) also keep
        fluid out by their exact signed distance, sampled on a grid of dx/4 when the solver is built
        (docs/method.md step 6b).
    """

    kernel: str = "wendland_c2"
    boundary: str = "mvmrg"
    wall_velocity: str = "no_slip"
    marker_interpolation: str = "corrected"
    mvmrg_sweeps: int = 1
    mvmrg_lagged: bool = False
    sweep_relaxation: float = 1.0
    cg_tol: float = 1e-5
    preconditioner: str = "multigrid"
    multigrid_refresh: int = 10
    cg_maxiter: int = 500
    surface_density_ratio: float = 0.95
    surface_div_r: float | None = None
    surface_div_r_alone: float | None = None
    surface_pressure: str = "half_layer"
    negative_pressure: str = "clamp"
    max_gradient_gain: float | None = 3.0
    wall_guard: bool = True
    h_over_dx_max: float = 1.6
    cfl: float = 0.2
    dt: float | None = None
    skin: float = 0.5
    neighbor_capacity: float = 1.1
    dry_threshold: float = 0.1
    dtype: str = "float32"
    mvmrg_correction_gain: float | None = 1.0
    ppe_hydrostatic_consistency: bool = True
    wall_flux_velocity: str = "curved"
    wall_gap_not_surface: bool = True
    curved_wall_guard: bool = True
    ceiling_holds_surface: bool = False

    def __post_init__(self):
        def check(name, value, allowed):
            if value not in allowed:
                raise ValueError(f"Config.{name} = {value!r} is not one of {list(allowed)}")

        check("boundary", self.boundary, BOUNDARIES)
        check("wall_velocity", self.wall_velocity, WALL_VELOCITIES)
        check("wall_flux_velocity", self.wall_flux_velocity, WALL_FLUX_VELOCITIES)
        check("marker_interpolation", self.marker_interpolation, MARKER_INTERPOLATIONS)
        check("surface_pressure", self.surface_pressure, SURFACE_PRESSURES)
        check("negative_pressure", self.negative_pressure, NEGATIVE_PRESSURES)
        check("preconditioner", self.preconditioner, PRECONDITIONERS)
        check("dtype", self.dtype, ("float32", "float64"))
        from .kernels import KERNELS

        check("kernel", self.kernel, tuple(KERNELS))
        lo, hi = H_OVER_DX_RANGE
        if not (lo <= self.h_over_dx_max <= hi):
            raise ValueError(f"Config.h_over_dx_max = {self.h_over_dx_max} outside the supported range [{lo}, {hi}] "
                             f"(h/dx 2.0 let the still tank drift: docs/results.md, stability)")
        if self.max_gradient_gain is not None and not self.max_gradient_gain >= 1.0:
            raise ValueError(f"Config.max_gradient_gain must be >= 1 or None, got {self.max_gradient_gain}")
        if self.mvmrg_correction_gain is not None and not self.mvmrg_correction_gain > 0:
            raise ValueError(f"Config.mvmrg_correction_gain must be > 0 or None, got {self.mvmrg_correction_gain}")
        if not (isinstance(self.multigrid_refresh, int) and self.multigrid_refresh >= 1):
            raise ValueError(f"Config.multigrid_refresh must be an integer >= 1, got {self.multigrid_refresh!r}")
        if self.mvmrg_sweeps < 0:
            raise ValueError(f"Config.mvmrg_sweeps must be >= 0, got {self.mvmrg_sweeps}")
        if not (0.0 < self.sweep_relaxation <= 1.0):
            raise ValueError(f"Config.sweep_relaxation must be in (0, 1], got {self.sweep_relaxation}")
        if not (self.cg_tol > 0 and self.cg_maxiter >= 1):
            raise ValueError("Config.cg_tol must be > 0 and Config.cg_maxiter >= 1")
        if not (0.0 < self.cfl <= 0.5):
            raise ValueError(f"Config.cfl must be in (0, 0.5] (the stability limit of the time step), got {self.cfl}")
        if self.dt is not None and not self.dt > 0:
            raise ValueError(f"Config.dt must be positive, got {self.dt}")
        if not self.neighbor_capacity >= 1.0:
            raise ValueError(f"Config.neighbor_capacity must be >= 1, got {self.neighbor_capacity}")
        if not self.skin > 0:
            raise ValueError(f"Config.skin must be positive, got {self.skin}")

    def replace(self, **kw) -> "Config":
        return dataclasses.replace(self, **kw)

    def div_r_threshold(self, dim: int) -> float:
        return self.surface_div_r if self.surface_div_r is not None else {2: 1.7, 3: 2.4}[dim]

    def div_r_alone_threshold(self, dim: int) -> float:
        return self.surface_div_r_alone if self.surface_div_r_alone is not None else 0.75 * dim

    def wall_layers(self) -> int:
        """Wall layers needed so a fluid particle at the wall has a full kernel support."""
        return int(math.ceil(2.0 * self.h_over_dx_max - 1e-9))


def time_step(h: float, velocity_scale: float, cfl: float, nu: float = 0.0, g: float = 9.81) -> float:
    """dt = min(cfl h / U, 0.125 h^2 / nu, 0.25 sqrt(h / g)) (METHOD.md, step 8)."""
    dt = cfl * h / velocity_scale
    if nu > 0:
        dt = min(dt, 0.125 * h * h / nu)
    if g > 0:
        dt = min(dt, 0.25 * math.sqrt(h / g))
    return dt
