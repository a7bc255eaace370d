"""The stabilized ISPH projection step (Asai et al. 2012), built from a scene and a static config.

``solver = make_solver(scene, config)`` settles every static choice (kernel, wall treatment, effects,
wall particles, time step) and returns ``solver.init(params) -> State`` (outside jit: it allocates
the neighbour list) and ``solver.step(state, params) -> (state, Diagnostics)``, a pure function to
be jitted or scanned. ``isph_step`` is one call per stage, in the order of docs/method.md:

1. wall kinematics and markers; neighbour update (rebuilt only when something moved skin/2)
   (``walls``, ``neighbors``);
2. density and the free surface (``surface``);
3. predictor u* = u + dt * (sum of the scene's effect accelerations) (``projection``);
4. the pressure Poisson equation, source (rho0/dt) div u* + alpha rho0 (1 - rho/rho_lattice) / dt^2
   with alpha = (dt / tau)^2, plus (p - p^n) / (c dt)^2 for a finite sound speed c, solved by CG
   (multigrid or Jacobi preconditioner) with warm start (``ppe``); the walls enter through the wall
   treatment (``jisph.boundary``: ``mvmrg``, ``pseudo_neumann``, ``generalised_wall``, or any
   registered one), which yields the pressure and each wall pair's wall pressure p_w^(i) from the
   Neumann data H_iw (hydrostatic offset) and N_iw (no-penetration) of ``walls.neumann_data``;
5. corrector u = u* - dt grad p / rho0 with the renormalised gradient (``projection``);
6. positions x += dt (u_old + u_new) / 2, then the effects' position corrections (particle
   shifting), then the wall guard (``wall_guard``).
"""
from __future__ import annotations

import warnings
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import multigrid, packing, ppe, projection, surface as fs, walls as wl
from . import operators as ops
from .boundary import SolveInputs, get_boundary
from .checks import _concrete, check_dtype, check_h_over_dx, check_params, check_thin_solids, step_size
from .config import Config, H_OVER_DX_RANGE
from .context import StepContext
from .geometry import INSIDE_TOLERANCE, WallParticles, fluid_clearance, wall_particles
from .kernels import get_kernel
from .neighbors import make_neighbor_search
from .neighbors_jax_md import make_jax_md_search
from .scene import Scene
from .sensors import check_sensors, make_sensors, sensor_pressures
from .space import make_space
from .state import Clock, Diagnostics, Params, State
from .validate import JisphWarning, check, check_memory
from .wall_guard import Guard, guard_reach

INSIDE_MAX_FRACTION = 0.01  # of the fluid starting inside a solid: above it (and above 2 particles) refused, below a warning


class Solver(NamedTuple):
    scene: Scene
    config: Config
    dt: float
    walls: WallParticles
    init: Callable  # init(params) -> State
    step: Callable  # step(state, params) -> (State, Diagnostics)
    default_params: Params
    neighbor_search: object
    reallocate: Callable  # reallocate(state, params) -> State with a fresh, larger neighbour list
    wall_state: Callable  # wall_state(t) -> (x_wall, U_wall, a_wall) (JAX arrays)
    grids: object = None  # the multigrid preconditioner's grids (jisph.multigrid.GridHierarchy; None: Jacobi)
    packing: dict | None = None  # how the initial fill was packed (jisph.packing; None: not packed)


def default_params(scene: Scene, h_over_dx=1.3, marker_scale=None, relaxation_time=0.01, boundary="mvmrg",
                   sound_speed=float("inf")) -> Params:
    """Params with the given values; ``marker_scale`` defaults to the treatment's
    (``boundary``: a registered name or a treatment; ``default_marker_scale``)."""
    if marker_scale is None:
        marker_scale = get_boundary(boundary).default_marker_scale
    for k, v in (("h_over_dx", h_over_dx), ("marker_scale", marker_scale), ("relaxation_time", relaxation_time),
                 ("sound_speed", sound_speed)):
        if np.ndim(v) == 0 and _concrete(v) is not None:  # traced (under jit or vmap): nothing to check here
            check(f"params.{k}", _concrete(v))
    return Params(
        h_over_dx=jnp.asarray(h_over_dx),
        marker_scale=jnp.asarray(marker_scale),
        relaxation_time=jnp.asarray(relaxation_time),
        effects={e.name: {k: jnp.asarray(v) for k, v in e.defaults.items()} for e in scene.effects if e.defaults},
        sound_speed=jnp.asarray(sound_speed),
    )


STAGES = ("neighbours", "pairs", "wall_table", "markers", "surface", "renormalisation", "wall_pairs", "predictor",
          "ppe", "multigrid_setup", "solve", "corrector", "positions", "wall_guard", "diagnostics")


class Stages:
    """The step's stages named in the compiled program: ``stage(name)`` closes the previous stage's
    ``jax.named_scope("stage_<previous>")`` and opens ``stage_<name>`` (one of STAGES). Metadata
    only: the compiled code is the same. A profile's thunks are summed by these names
    (experiments/profile_step.py); the last stage is closed on leaving the ``with`` block, an
    exception included."""

    def __init__(self):
        self._scope = None

    def __call__(self, name: str | None):
        if self._scope is not None:
            self._scope.__exit__(None, None, None)
            self._scope = None
        if name is not None:
            if name not in STAGES:
                raise ValueError(f"unknown stage {name!r}; the stages are {STAGES}")
            self._scope = jax.named_scope(f"stage_{name}")
            self._scope.__enter__()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self(None)
        return False


class Setup(NamedTuple):
    """What ``make_solver`` settles once: the static data the step reads."""

    config: Config
    dim: int
    dx: float
    rho0: float
    dtype: object
    kernel: object
    n_fluid: int
    n_wall: int
    volume: float
    g: jnp.ndarray
    g_mag: float
    geom: wl.WallGeometry
    search: object
    grids: object
    offsets: jnp.ndarray  # the unit lattice within the support, times dx (rho_lattice)
    guard: Guard
    sensors: tuple  # (sample points, owner, count)
    accelerate: tuple  # the effects with an acceleration, in scene order
    shift: tuple  # the effects with a position correction, in scene order
    space: object  # jisph.space.Space of a periodic scene (None: free space)
    closed: bool  # no free surface (Scene.free_surface False)

    def points(self, x, t, prm):
        xw, uw, aw = self.geom.state(t)
        return jnp.concatenate([x, xw], axis=0), (xw, uw, aw, self.geom.markers(xw, prm.marker_scale))


def make_solver(scene: Scene, config: Config = Config(), params: Params | None = None) -> Solver:
    """Build the pure step for ``scene`` under ``config``. ``params`` (defaults if None) sets the h used
    by the time-step rule and the initial neighbour list."""
    if not isinstance(config, Config):
        raise TypeError(f"make_solver(scene, config, params): config must be a jisph.Config, got {config!r} (e.g. "
                        f"jisph.Config(boundary=\"mvmrg\"))")
    dim, dx, rho0 = scene.dim, float(scene.dx), float(scene.rho0)
    inside = fluid_clearance(scene.shapes, scene.fluid_x) < -INSIDE_TOLERANCE
    if inside.any():  # a few: the wall guard puts them on the surface at step 1; many: the scene is wrong
        k = int(np.argmax(inside))
        what = (f"scene {scene.name!r}: {int(inside.sum())} of {scene.n_fluid} fluid particles start inside a solid, "
                f"the first at {np.round(scene.fluid_x[k], 6).tolist()} (jisph.scenes.fill keeps them dx/2 from every solid)")
        if inside.sum() > max(2, INSIDE_MAX_FRACTION * scene.n_fluid):
            raise ValueError(what)
        warnings.warn(what + "; the wall guard puts them on its surface at the first step", JisphWarning, stacklevel=2)
    kernel = get_kernel(config.kernel, dim)
    dtype = jnp.float64 if config.dtype == "float64" else jnp.float32
    check_dtype(config)
    params = params or default_params(scene, boundary=config.boundary)
    check_h_over_dx(params.h_over_dx, config)
    check_params(params, scene)
    check_memory(scene.n_fluid, 0, dim, dx, config)  # the walls are built next: refuse before that
    h0 = float(params.h_over_dx) * dx

    layers = config.wall_layers()
    space = make_space(scene.domain, scene.periodic)
    dlo = np.asarray(scene.domain[0], float) - (layers + 1) * dx
    dhi = np.asarray(scene.domain[1], float) + (layers + 1) * dx
    if space is not None:  # along a periodic axis the walls fill the box once: [lo, lo + side)
        if config.ppe.preconditioner == "multigrid":
            raise ValueError(f"scene {scene.name!r} is periodic: config.ppe.preconditioner must be \"jacobi\" (the "
                             f"multigrid's grids do not wrap)")
        per = np.asarray(space.periodic)
        dlo = np.where(per, scene.domain[0], dlo)
        dhi = np.where(per, np.asarray(scene.domain[1], float) - 1e-6 * dx, dhi)
    walls = wall_particles(scene.shapes, dx, layers, dlo, dhi, scene.grid_origin)
    g_mag = float(np.linalg.norm(scene.gravity))
    visc = scene.effect("laminar_viscosity")
    dt = step_size(scene, config, h0, float(visc.defaults["nu"]) if visc is not None else 0.0, g_mag)
    check_thin_solids(scene, walls, dx, kernel.support, config.h_over_dx_max)

    cutoff = kernel.support * config.h_over_dx_max * dx
    search = (make_neighbor_search if config.neighbors == "own" else make_jax_md_search)(
        dlo, dhi, cutoff, config.skin * dx, capacity_multiplier=config.neighbor_capacity, n_rows=scene.n_fluid,
        space=space)  # rows for the fluid only
    # background cells of the multigrid preconditioner: a pair joins neighbouring cells only
    grids = multigrid.make_grid_hierarchy(dlo, dhi, cutoff, dim) if config.ppe.preconditioner == "multigrid" else None
    offsets = jnp.asarray(fs.lattice_offsets(dim, fs.lattice_reach(kernel, config.h_over_dx_max)) * dx, dtype)
    geom = wl.WallGeometry(scene, walls, dx, dtype)
    # body-fitted initial particles where the walls are off the grid (the scene's own fill otherwise)
    scene, packed = packing.pack(scene, walls, kernel, h0, config.packing,
                                  (np.asarray(geom.image_offset), np.asarray(geom.image_volume)))
    check_sensors(scene)
    sample_pts, sample_owner, n_sensors = make_sensors(scene.sensors, dim)
    setup = Setup(config, dim, dx, rho0, dtype, kernel, scene.n_fluid, len(walls.x), dx**dim,
                  jnp.asarray(scene.gravity, dtype), g_mag, geom, search, grids, offsets,
                  Guard(config.guard, geom, guard_reach(scene, walls, dx), dx, space),
                  (jnp.asarray(sample_pts, dtype), sample_owner, n_sensors),
                  tuple(e for e in scene.effects if e.accelerate is not None),
                  tuple(e for e in scene.effects if e.shift is not None), space, not scene.free_surface)

    def step(state: State, prm: Params):
        with Stages() as stage:  # names the stages in the compiled step (experiments/profile_step.py)
            return isph_step(setup, state, prm, stage)

    def init(prm: Params | None = None, extra_capacity: int = 0) -> State:
        prm = prm or params
        x = jnp.asarray(scene.fluid_x, dtype)
        t0 = jnp.zeros((), dtype)
        pts, _ = setup.points(x, t0, prm)
        return State(
            x=x, u=jnp.asarray(scene.fluid_u, dtype), p=jnp.asarray(scene.fluid_p, dtype),
            p_wall=jnp.zeros((len(walls.x),), dtype), t=t0, step=jnp.zeros((), jnp.int32),
            nbrs=search.allocate(pts, extra_capacity=extra_capacity), surface=jnp.zeros((scene.n_fluid,), bool),
            multigrid=None if grids is None else multigrid.empty_grid_operators(grids, scene.n_fluid, dtype),
            clock=Clock(dt=jnp.asarray(dt, dtype), t0=t0, step0=jnp.zeros((), jnp.int32)),
        )

    def reallocate(state: State, prm: Params, extra_capacity: int = 8) -> State:
        pts, _ = setup.points(state.x, state.t, prm)
        return state.replace(nbrs=search.allocate(pts, extra_capacity=extra_capacity))

    return Solver(scene, config, dt, walls, init, step, params, search, reallocate, geom.state, grids, packed)


def isph_step(s: Setup, state: State, prm: Params, stage: Stages):
    """One projection step; each stage a call of its module (docs/method.md, "One step")."""
    cfg, treatment, n_f, n_w = s.config, s.config.boundary, s.n_fluid, s.n_wall
    # the neighbour cutoff and the wall layers are sized for h_over_dx_max: h is clipped to the
    # supported range (outside it the kernel support would be cut silently)
    h = jnp.clip(prm.h_over_dx, H_OVER_DX_RANGE[0], cfg.h_over_dx_max) * s.dx
    x, u, t = state.x, state.u, state.t
    dt = state.clock.dt  # traced: an adaptive run sets it per chunk (jisph.timestep)
    stage("neighbours")  # 1. wall kinematics, markers, neighbour update
    pts, (xw, uw, aw, xm) = s.points(x, t, prm)
    nbrs = s.search.update(pts, state.nbrs)
    stage("pairs")
    fp = projection.fluid_pairs(x, pts, nbrs.idx[:n_f], n_f, n_w, s.kernel, h, s.volume, s.geom.volume, s.dtype, s.space)
    stage("wall_table")
    table = wl.wall_table(nbrs, x, pts, n_f, n_w, s.kernel, h, s.geom.volume, s.space)
    stage("markers")
    mk = wl.markers(table, xm, s.kernel, h, s.volume, s.dx, cfg.walls.dry_threshold, s.space)
    stage("surface")  # 2. density and the free surface
    kin = wl.pair_kinematics(table, mk, u, uw, s.geom.normal, s.g_mag, s.dx)
    images = wl.images(table, xw, s.geom, mk.dry, s.kernel, h, s.space)
    surf = fs.free_surface(fp, table, mk, kin, images, xw, s.geom.surface_offset, s.offsets, s.kernel, h, s.rho0 * s.volume,
                           s.rho0, s.g_mag, s.dx, s.dim, cfg.surface, s.space, s.closed)
    stage("renormalisation")
    coef = projection.coefficients(fp, table, cfg.max_gradient_gain)
    stage("wall_pairs")  # the Neumann data of every wall pair
    nd = wl.neumann_data(table, mk, kin, s.geom, u, uw, aw, surf.surface, surf.ratio_wet, s.rho0, s.g, s.g_mag, dt)
    stage("predictor")  # 3. u* from the effects
    ctx = StepContext(config=cfg, dtype=s.dtype, dx=s.dx, dt=dt, h=h, u=u, x=x, pf=fp.pairs, L=coef.L, a_all=coef.a_all,
                      v_all=fp.v_all, volume=s.volume, table=table, markers=mk, wall_u=uw, wall_n=s.geom.normal, wall_depth=s.geom.depth,
                      walls=cfg.walls, idx_fluid_only=fp.idx_fluid_only, idx_wall_local=fp.idx_wall_local,
                      is_wall_j=fp.is_wall_j, normal_fluid=surf.normal, near_surf=surf.near, grad_c=surf.grad_c,
                      surface=surf.surface, space=s.space, kernel=s.kernel, offsets=s.offsets, wall_x=xw,
                      a_f=coef.a_f, images=images, geom=s.geom)
    u_star = projection.predictor(s.accelerate, ctx, prm.effects, u, dt)
    stage("ppe")  # 4. the pressure Poisson equation
    src = ppe.source(fp, u_star, surf.ratio, s.rho0, dt, prm.relaxation_time)
    system = ppe.assemble(fp, surf, coef.a_all, coef.a_f, table.to_rows(ops.row_sum(coef.a_w)), treatment.wall_diagonal,
                          src, state.p, s.g, s.rho0, s.dx, dt, prm.sound_speed)
    stage("multigrid_setup")
    precond = ppe.preconditioner(cfg.ppe, s.grids, x, fp.idx_fluid_only, system, state)
    stage("solve")  # the wall treatment's solve
    plain_offset = s.rho0 * jnp.sum((s.g - aw) * (-(prm.marker_scale * s.geom.depth)[:, None] * s.geom.normal), -1)
    inputs = SolveInputs(system.rhs_fixed, system.diag_f, system.aw_sum, system.interior,
                         ppe.solver(cfg.ppe, system, fp.idx_fluid_only, precond, s.closed),
                         jnp.where(system.interior, state.p, surf.p_surface), state.p, table, coef.a_w, nd, mk,
                         plain_offset, s.volume)
    sol = treatment.solve(inputs)
    stage("corrector")  # 5. corrector
    u_new = projection.corrector(fp, table, coef, u_star, sol.p, sol.p_wall_pair, s.rho0, dt, clamp=not s.closed)
    stage("positions")  # 6. positions and position corrections
    x_new = projection.advance(s.shift, ctx, prm.effects, x, u, u_new, dt)
    stage("wall_guard")  # 6b. the wall guard
    clk = state.clock
    t_new = (clk.t0 + (state.step + 1 - clk.step0) * dt).astype(s.dtype)  # no float32 drift from summing dt
    x_new, u_new, inside, pen = s.guard(x_new, u_new, table, kin.normal, t_new)
    if s.space is not None:
        x_new = s.space.wrap(x_new)
    stage("diagnostics")
    p_wall = treatment.wall_pressure(inputs, sol.p)
    finite = jnp.all(jnp.isfinite(x_new)) & jnp.all(jnp.isfinite(u_new)) & jnp.all(jnp.isfinite(sol.p))
    sample_pts, sample_owner, n_sensors = s.sensors
    sens = (sensor_pressures(sample_pts, sample_owner, n_sensors, x, sol.p, s.kernel, h, s.volume, s.rho0, s.g)
            if n_sensors else None)
    diag_out = Diagnostics(
        t=t_new, cg_iterations=sol.iterations, cg_residual=sol.info.residual,
        max_speed=jnp.sqrt(jnp.max(jnp.sum(u_new**2, -1))), n_surface=jnp.sum(surf.surface), penetration=jnp.max(pen),
        wall_corrections=(jnp.sum(inside) if cfg.guard.enabled else jnp.zeros(())).astype(jnp.int32),
        overflow=nbrs.did_buffer_overflow, finite=finite, sensors=sens, multigrid_assembled=precond.assembled)
    new = State(x=x_new, u=u_new, p=sol.p, p_wall=p_wall, t=t_new, step=state.step + 1, nbrs=nbrs,
                surface=surf.surface, multigrid=ppe.kept_operators(precond, sol.iterations, state), clock=clk)
    return new, diag_out
