"""Static solver choices (hashable; settled when the step is built, so the compiled step has no
branches on them). Continuous, differentiable values live in ``jisph.state.Params`` instead.

``Config`` holds the discretisation (kernel, smoothing-length range, time step, neighbour list,
dtype, renormalisation bound) and one option object per concern, each defined beside the code that
reads it and checking itself:

- ``boundary``: the wall treatment (``jisph.boundary``: ``MVMRG``, ``PseudoNeumann``,
  ``GeneralisedWall`` or any registered one), with its own options;
- ``walls``: ``jisph.walls.WallOptions`` (slip / no-slip, dry markers);
- ``surface``: ``jisph.surface.SurfaceOptions`` (the free-surface tests);
- ``ppe``: ``jisph.ppe.PressureOptions`` (CG tolerance, preconditioner);
- ``guard``: ``jisph.wall_guard.GuardOptions``;
- ``packing``: ``jisph.packing.PackingOptions`` (body-fitted initial particles);
- ``time_step``: ``jisph.timestep.TimeStepOptions`` (a fixed or an adaptive time step).

Each option may also be given as a table (``walls={"velocity": "slip"}``) and the treatment by its
registered name (``boundary="pseudo_neumann"``).
"""
from __future__ import annotations

import dataclasses
import inspect
import math
from dataclasses import dataclass, field
from typing import Any

from .boundary import MVMRG, get_boundary
from .boundary.base import options_from_table
from .packing import PackingOptions
from .ppe import PressureOptions
from .surface import SurfaceOptions
from .timestep import TimeStepOptions
from .wall_guard import GuardOptions
from .walls import WallOptions

H_OVER_DX_RANGE = (1.0, 1.6)  # the h/dx that keep the 2-D still tank still for 10 s (experiments/stability.py; 2.0 drifts)
NEIGHBOR_BACKENDS = ("own", "jax_md")
CFL_LIMIT = 0.5  # the largest Courant number a given Config.dt may imply (Config.cfl is at most this too)
OPTIONS = {"walls": WallOptions, "surface": SurfaceOptions, "ppe": PressureOptions, "guard": GuardOptions,
           "packing": PackingOptions, "time_step": TimeStepOptions}

# flat keys of earlier versions: where each went, or why it is gone (docs/method.md says what was
# measured against each removed choice)
MOVED = {
    "mvmrg_sweeps": "boundary.sweeps", "mvmrg_lagged": "boundary.lagged", "sweep_relaxation": "boundary.relaxation",
    "mvmrg_correction_gain": "boundary.correction_gain", "marker_interpolation": "boundary.marker",
    "wall_velocity": "walls.velocity", "dry_threshold": "walls.dry_threshold",
    "surface_density_ratio": "surface.density_ratio", "surface_div_r": "surface.div_r",
    "surface_div_r_alone": "surface.div_r_alone", "cg_tol": "ppe.tol", "cg_maxiter": "ppe.maxiter",
    "preconditioner": "ppe.preconditioner", "multigrid_refresh": "ppe.multigrid_refresh", "wall_guard": "guard.enabled",
}
REMOVED = {
    "surface_pressure": "the surface rows always take rho0 |g| dx / 2 ('half_layer'; 'zero' read -2.5 % at a still "
                        "tank's floor, 'half_layer_normal' drove it unstable)",
    "negative_pressure": "negative fluid pressure is always clamped in the corrector ('keep' ejected spray and made "
                         "the 5 mm dam break explode)",
    "ppe_hydrostatic_consistency": "the PPE always carries the hydrostatic-consistency term (without it still water "
                                   "beside an off-grid wall was 450 Pa off in one step)",
    "wall_flux_velocity": "N_iw always takes the marker's velocity at curved solids and the row's at flat walls "
                          "('row' pushed particles along a disc to 2 m/s, 'marker' let still tanks' surfaces drift)",
    "wall_gap_not_surface": "a gap to a wall the particle faces is never a free surface (without the veto still water "
                            "around a disc went unstable)",
    "curved_wall_guard": "curved solids at rest are always guarded by their signed distance (without it particles "
                         "ended up to 1.3 mm inside the bunny)",
    "ceiling_holds_surface": "a ceiling never holds free-surface water up (drops under a lid hung still)",
}


def renamed(key: str) -> str | None:
    """The message for a key of an earlier version, or None for a current one."""
    if key in MOVED:
        return f"moved to config.{MOVED[key]}"
    if key in REMOVED:
        return f"removed: {REMOVED[key]} (docs/method.md)"
    return None


@dataclass(frozen=True)
class Config:
    """How the scene is solved.

    kernel: a key of ``jisph.kernels.KERNELS``.
    h_over_dx_max: the largest smoothing length allowed; the neighbour cutoff and the number of wall
        layers are sized for it.
    cfl, dt: time step; dt = cfl * h / U (U the scene's velocity scale, with the viscous and
        body-force limits of ``jisph.config.time_step``), or the value given; the ``time_step`` option
        may adapt it per chunk (``jisph.timestep``).
    skin: neighbour-list skin in units of dx.
    neighbor_capacity: a row of the neighbour list has room for this many times the most neighbours
        any row has when the list is allocated (a cell of its grid likewise); on overflow the run
        loop re-allocates and redoes the chunk. Every pair pass of the step runs over the row width,
        so room costs time: the 5 mm dam break's step took 96 ms with 1.3 against 71 ms with 1.1.
    neighbors: the neighbour list: ``"own"`` (``jisph.neighbors``) or ``"jax_md"``
        (``jax_md.partition.neighbor_list`` on ``jax_md.space.periodic``, ``jisph.neighbors_jax_md``:
        the same pairs, rebuilt more slowly; experiments/benchmark.py --neighbours).
    dtype: "float32" (default, fast) or "float64" (gradient checks; needs jax x64 enabled).
    max_gradient_gain: the renormalisation matrix of the gradient amplifies no direction more than this
        (singular values of the moment matrix floored at its inverse; None: no bound). A full support
        has singular values 1 and a flat free surface about 1/2, so the default 3 bounds only sparse
        rows (spray, a particle passing a solid's corner: unbounded, one falling past the 5 mm plate's
        corner with one fluid neighbour was kicked by (-3.4, -1.6) m/s in one step).
    boundary, walls, surface, ppe, guard, packing, time_step: the option objects (module docstring).
    """

    kernel: str = "wendland_c2"
    h_over_dx_max: float = 1.6
    cfl: float = 0.2
    dt: float | None = None
    skin: float = 0.5
    neighbor_capacity: float = 1.1
    neighbors: str = "own"
    dtype: str = "float32"
    max_gradient_gain: float | None = 3.0
    boundary: Any = field(default_factory=MVMRG)
    walls: WallOptions = field(default_factory=WallOptions)
    surface: SurfaceOptions = field(default_factory=SurfaceOptions)
    ppe: PressureOptions = field(default_factory=PressureOptions)
    guard: GuardOptions = field(default_factory=GuardOptions)
    packing: PackingOptions = field(default_factory=PackingOptions)
    time_step: TimeStepOptions = field(default_factory=TimeStepOptions)

    def __post_init__(self):
        object.__setattr__(self, "boundary", get_boundary(self.boundary))
        for name, cls in OPTIONS.items():
            v = getattr(self, name)
            if isinstance(v, dict):
                object.__setattr__(self, name, options_from_table(cls, v, f"Config.{name}"))
            elif not isinstance(v, cls):
                raise ValueError(f"Config.{name} must be a {cls.__name__} or a table of its options, got {v!r}")

        from .kernels import KERNELS

        if self.kernel not in KERNELS:
            raise ValueError(f"Config.kernel = {self.kernel!r} is not one of {list(KERNELS)}")
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"Config.dtype = {self.dtype!r} is not one of ['float32', 'float64']")
        lo, hi = H_OVER_DX_RANGE
        if not (lo <= self.h_over_dx_max <= hi):
            raise ValueError(f"Config.h_over_dx_max = {self.h_over_dx_max} outside the supported range [{lo}, {hi}] "
                             f"(h/dx 2.0 let the still tank drift: docs/results.md, stability)")
        if self.max_gradient_gain is not None and not self.max_gradient_gain >= 1.0:
            raise ValueError(f"Config.max_gradient_gain must be >= 1 or None, got {self.max_gradient_gain}")
        if not (0.0 < self.cfl <= CFL_LIMIT):
            raise ValueError(f"Config.cfl must be in (0, {CFL_LIMIT}] (the stability limit of the time step), got {self.cfl}")
        if self.dt is not None and not self.dt > 0:
            raise ValueError(f"Config.dt must be positive, got {self.dt}")
        if self.neighbors not in NEIGHBOR_BACKENDS:
            raise ValueError(f"Config.neighbors = {self.neighbors!r} is not one of {list(NEIGHBOR_BACKENDS)}")
        if not self.neighbor_capacity >= 1.0:
            raise ValueError(f"Config.neighbor_capacity must be >= 1, got {self.neighbor_capacity}")
        if not self.skin > 0:
            raise ValueError(f"Config.skin must be positive, got {self.skin}")

    def replace(self, **kw) -> "Config":
        return dataclasses.replace(self, **kw)

    def updated(self, updates: dict) -> "Config":
        """A copy with ``{key: value}`` set, a key a field (``cfl``, ``boundary``) or a dotted option
        (``ppe.tol``, ``boundary.sweeps``, ``walls.velocity``): what scripts' ``--config KEY=VALUE``
        take. A key of an earlier version is refused with what replaced it."""
        top, nested = {}, {}
        for key, v in updates.items():
            head, _, opt = key.partition(".")
            why = renamed(head)
            if why:
                raise ValueError(f"Config key {key!r} {why}")
            if head not in {f.name for f in dataclasses.fields(self)}:
                raise ValueError(f"Config has no field {head!r}; its fields are {[f.name for f in dataclasses.fields(self)]}")
            if opt:
                nested.setdefault(head, {})[opt] = v
            else:
                top[head] = v
        new = dataclasses.replace(self, **top)
        for head, opts in nested.items():
            obj = getattr(new, head)
            if head == "boundary" and "name" in opts:  # a treatment by name, with options of its own
                new = dataclasses.replace(new, boundary=opts)
                continue
            current = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}
            new = dataclasses.replace(new, **{head: options_from_table(
                type(obj), {**current, **opts}, f"Config.{head} ({type(obj).__name__})")})
        return new

    def wall_layers(self) -> int:
        """Wall layers needed so a fluid particle at the wall has a full kernel support."""
        return int(math.ceil(2.0 * self.h_over_dx_max - 1e-9))


_dataclass_init = Config.__init__


def _init(self, *args, **kw):
    for k in kw:
        why = renamed(k)
        if why:
            raise TypeError(f"Config.{k} {why}")
    _dataclass_init(self, *args, **kw)


_init.__doc__ = _dataclass_init.__doc__
_init.__signature__ = inspect.signature(_dataclass_init)
Config.__init__ = _init


def time_step(h: float, velocity_scale: float, cfl: float, nu: float = 0.0, g: float = 9.81) -> float:
    """dt = min(cfl h / U, 0.125 h^2 / nu, 0.25 sqrt(h / g)) (METHOD.md, step 8)."""
    dt = cfl * h / velocity_scale
    if nu > 0:
        dt = min(dt, 0.125 * h * h / nu)
    if g > 0:
        dt = min(dt, 0.25 * math.sqrt(h / g))
    return dt
