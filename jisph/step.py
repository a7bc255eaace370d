"""The stabilized ISPH projection step (Asai et al. 2012), built from a scene and a static config.

``solver = make_solver(scene, config)`` settles every static choice (kernel, boundary treatment,
effects, wall particles, time step) and returns ``solver.init(params) -> State`` (outside jit: it
allocates the neighbour list) and ``solver.step(state, params) -> (state, Diagnostics)``, a pure
function to be jitted or scanned. The step reads like METHOD.md:

1. wall kinematics and markers; neighbour update (rebuilt only when something moved skin/2);
2. density, free-surface detection (density ratio AND div r);
3. predictor u* = u + dt * (sum of the scene's effect accelerations);
4. pressure Poisson equation, source (rho0/dt) div u* + alpha rho0 (1 - rho/rho_lattice) / dt^2 with
   alpha = (dt / tau)^2, plus (p - p^n) / (c dt)^2 for a finite sound speed c (``Params.sound_speed``),
   solved by CG (multigrid or Jacobi preconditioner) with warm start; walls by ``mvmrg`` or
   ``pseudo_neumann`` (below);
5. corrector u = u* - dt grad p / rho0 with the renormalised gradient;
6. positions x += dt (u_old + u_new) / 2, then the effects' position corrections (particle shifting).

Walls (see docs/method.md). For a fluid particle i and a wall particle w the wall pressure seen by i is
a per-pair value p_w^(i). Let H_iw = rho0 (g - a_w).(x_w - x_i) (hydrostatic offset) and
N_iw = (rho0/dt) ((u^n_i - U_w).n_w) (n_w.(x_w - x_i)) (no-penetration, the wall flux of u*; at a
receding wall only its approaching part).

* ``mvmrg``: p_w^(i) = p_i + H_iw + N_iw + c_iw. With c = 0 this is the per-pair elimination of the
  Neumann condition dp/dn = rho0 (g - a).n: p_w cancels from the matrix, which stays the symmetric
  fluid-fluid operator (CG). The deferred correction c_iw = P_w - p_i - H_iw, P_w the marker value on
  the surface (X_w + s d_w n_w, s = marker_scale), comes from ``mvmrg_sweeps`` re-solves within the
  step (or, ``mvmrg_lagged``, from the last step's pressure); the fixed point is the fully coupled
  marker system.
* ``pseudo_neumann``: p_w^(i) = P_w + N_iw with P_w from the mirror marker of the *previous* pressure:
  the wall values are known (Dirichlet) in the PPE.

P_w is the hydrostatically corrected Shepard value sum_k S_k(X'_w) [p_k + rho0 (g - a_w).(X_w - x_k)]
(or plain Shepard, ``Config.marker_interpolation``); a dry marker (completeness < dry_threshold) has
P_w = 0 (and c = 0 under mvmrg).
"""
from __future__ import annotations

import warnings

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import operators as ops
from . import multigrid, pressure
from .config import Config, H_OVER_DX_RANGE, time_step
from .geometry import Sphere, WallParticles, distance_grid, sample_distance, thin_solid_spots, wall_particles
from .kernels import get_kernel
from .neighbors import make_neighbor_search

CFL_LIMIT = 0.5  # the largest Courant number a given Config.dt may imply (Config.cfl is at most this too)
from .scene import Scene
from .sensors import check_sensors, make_sensors, sensor_pressures
from .state import Diagnostics, Params, State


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


def default_params(scene: Scene, h_over_dx=1.3, marker_scale=None, relaxation_time=0.01, boundary="mvmrg",
                   sound_speed=float("inf")) -> Params:
    if marker_scale is None:
        marker_scale = 1.0 if boundary == "mvmrg" else 2.0
    if not float(sound_speed) > 0:
        raise ValueError(f"sound_speed must be > 0 m/s (inf: incompressible), got {sound_speed}")
    return Params(
        h_over_dx=jnp.asarray(h_over_dx),
        marker_scale=jnp.asarray(marker_scale),
        relaxation_time=jnp.asarray(relaxation_time),
        effects={e.name: {k: jnp.asarray(v) for k, v in e.defaults.items()} for e in scene.effects if e.defaults},
        sound_speed=jnp.asarray(sound_speed),
    )


THIN_SOLID_MAX_FRACTION = 0.25  # of a body's surface points; above: rejected, below: a warning


def check_thin_solids(scene, walls, dx, support, h_over_dx_max):
    """A wall needs (support h_max - dx/2) of solid behind its surface, so a fluid particle at the wall
    has a full kernel support of wall particles and fluid beyond the solid stays outside it. A body
    thinner than that over more than THIN_SOLID_MAX_FRACTION of its surface points (a thin plate) is
    rejected, naming it, its thickness and the dx that would do; thin features of an otherwise thick
    body (a mesh's ears or a sharp tip) get a warning (the bunny at dx = 20 mm: 7 of its 87 surface
    points, the ear tips down to 3 mm)."""
    needed = (support * h_over_dx_max - 0.5) * dx
    for b, body in enumerate(scene.bodies):
        if not np.any(walls.body == b):
            raise ValueError(f"body '{body.name}' holds no wall particle at dx = {dx:g} m (it is thinner than the grid "
                             f"spacing, or outside the domain): the fluid would not see it. Make it at least "
                             f"{1000 * needed:.1f} mm thick or use a smaller dx")
    thin, thickness = thin_solid_spots(scene.shapes, walls, dx, needed, scene.domain)
    if len(thin) == 0:
        return
    first = walls.depth <= dx * (1 + 1e-9)
    for b, body in enumerate(scene.bodies):
        mine = walls.body[thin] == b
        if not mine.any():
            continue
        ids, th = thin[mine], thickness[mine]
        k = int(np.argmin(th))
        where = np.round(walls.x[ids[k]] + walls.depth[ids[k]] * walls.normal[ids[k]], 4).tolist()
        frac = len(ids) / max(1, int(np.sum(first & (walls.body == b))))
        what = (f"body '{body.name}' is thinner than the {1000 * needed:.1f} mm of solid a wall needs behind its "
                f"surface for the kernel support ((support {support:g} x Config.h_over_dx_max {h_over_dx_max:g} - 0.5) "
                f"dx, dx = {dx:g} m) at {len(ids)} of its surface points ({100 * frac:.0f} %), down to about "
                f"{1000 * th[k]:.1f} mm at {where}")
        if frac > THIN_SOLID_MAX_FRACTION:
            raise ValueError(
                f"{what}: too few wall layers, and fluid on both sides would interact through it. Make it at least "
                f"{1000 * needed:.1f} mm thick, use dx <= {th[k] / (support * h_over_dx_max - 0.5):.4g} m, or lower "
                f"Config.h_over_dx_max")
        warnings.warn(f"{what}: the kernel reaches through it there (a thin feature; accepted below "
                      f"{100 * THIN_SOLID_MAX_FRACTION:.0f} % of a body's surface)", stacklevel=3)


def guard_reach(scene, walls, dx, samples=11):
    """How far the wall guard's cell of each wall particle reaches beyond dx/2, per axis and side
    ((n_w, dim) towards -axis, (n_w, dim) towards +axis): up to the surface of the particle's own body
    along that axis when it lies between dx/2 and dx from the particle (an off-grid surface, and the
    faces beside a corner: at dx = 20 mm the strip between a step's side face and its first column
    was in no cell). Found by marching along the axis in the body's frame at t = 0."""
    n_w, dim = walls.x.shape
    lo, hi = np.zeros((n_w, dim)), np.zeros((n_w, dim))
    near = np.nonzero(walls.depth < 1.5 * dx)[0]  # deeper particles have no surface within dx
    t = np.linspace(0.5, 1.0, samples) * dx
    for b, body in enumerate(scene.bodies):
        ids = near[walls.body[near] == b]
        if len(ids) == 0:
            continue
        for a in range(dim):
            for sign, out in ((-1.0, lo), (1.0, hi)):
                pts = walls.x[ids][:, None, :].repeat(samples, 1)
                pts[..., a] += sign * t[None]
                phi = body.shape.distance(pts.reshape(-1, dim))[0].reshape(len(ids), samples)
                fluid = phi >= 0
                first = np.where(fluid.any(1), np.argmax(fluid, 1), -1)
                out[ids, a] = np.where(first >= 0, t[np.maximum(first, 0)] - 0.5 * dx, 0.0)
    return lo, hi


def _lattice_offsets(dim, reach):
    k = np.arange(-reach, reach + 1)
    mesh = np.meshgrid(*([k] * dim), indexing="ij")
    return np.stack([m.ravel() for m in mesh], -1).astype(float)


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


class StepContext:
    """What effects see during one step. Expensive quantities are computed on first use only, so an
    effect that is not in the scene costs nothing (it is never traced)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)
        self._cache = {}

    def _cached(self, key, fn):
        if key not in self._cache:
            self._cache[key] = fn()
        return self._cache[key]

    def wall_velocity(self):
        """u_w from the markers: Shepard fluid velocity u' at X'_w; no-slip 2U - u', slip mirrors the
        normal part of u' - U only; a dry marker takes U."""

        def f():
            with jax.named_scope("wall_velocity"):
                return self._wall_velocity()

        return self._cached("wall_velocity", f)

    def _wall_velocity(self):
        dry = self.marker_dry
        u_rows = ops.gather(self.u, self.wall_rows)
        um = self.to_walls(self.marker_weight[..., None] * u_rows[:, None, :]) / self.marker_completeness_safe[:, None]
        U = self.wall_u
        if self.config.wall_velocity == "no_slip":
            uw = 2.0 * U - um
        else:
            rel = um - U
            uw = um - 2.0 * jnp.sum(rel * self.wall_n, -1, keepdims=True) * self.wall_n
        return jnp.where(dry[:, None], U, uw)

    def neighbour_velocity(self):
        """u_j for every fluid-row pair: fluid velocity, or the wall velocity for wall neighbours."""
        def f():
            uf = ops.gather(self.u, self.idx_fluid_only)
            uw = ops.gather(self.wall_velocity(), self.idx_wall_local)
            return jnp.where(self.is_wall_j[..., None], uw, uf)

        return self._cached("u_j", f)

    def velocity_laplacian(self):
        return self._cached("lap_u", lambda: ops.laplacian(self.a_all, self.u, self.neighbour_velocity()))

    def velocity_gradient(self):
        return self._cached("grad_u", lambda: ops.vector_gradient(self.pf, self.v_all, self.u, self.neighbour_velocity(), self.L))

    def concentration_gradient(self):
        return self.grad_c

    def surface_normal(self):
        return self.normal_fluid

    def near_surface(self):
        return self.near_surf


def make_solver(scene: Scene, config: Config = Config(), params: Params | None = None) -> Solver:
    """Build the pure step for ``scene`` under ``config``. ``params`` (defaults if None) sets the h used
    by the time-step rule and the initial neighbour list."""
    dim, dx, rho0 = scene.dim, float(scene.dx), float(scene.rho0)
    if dx <= 0:
        raise ValueError(f"scene.dx must be positive, got {dx}")
    kernel = get_kernel(config.kernel, dim)
    dtype = jnp.float64 if config.dtype == "float64" else jnp.float32
    if config.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("Config.dtype='float64' needs jax x64: call jax.config.update('jax_enable_x64', True) first")
    params = params or default_params(scene, boundary=config.boundary)
    h0 = float(params.h_over_dx) * dx
    lo_h, hi_h = H_OVER_DX_RANGE[0], config.h_over_dx_max
    if not (lo_h * (1 - 1e-6) <= float(params.h_over_dx) <= hi_h * (1 + 1e-6)):  # float32 1.6 reads 1.6000000238
        raise ValueError(f"h_over_dx = {float(params.h_over_dx)} outside the supported range [{lo_h}, {hi_h}] (Config.h_over_dx_max)")

    # ---- static geometry -------------------------------------------------------------------------
    layers = config.wall_layers()
    dlo = np.asarray(scene.domain[0], float) - (layers + 1) * dx
    dhi = np.asarray(scene.domain[1], float) + (layers + 1) * dx
    walls = wall_particles(scene.shapes, dx, layers, dlo, dhi, scene.grid_origin)
    n_f, n_w = scene.n_fluid, len(walls.x)
    volume = dx**dim
    mass = rho0 * volume
    gvec = scene.gravity
    g_mag = float(np.linalg.norm(gvec))
    visc = scene.effect("laminar_viscosity")
    nu0 = float(visc.defaults["nu"]) if visc is not None else 0.0
    dt = float(config.dt) if config.dt is not None else time_step(h0, scene.velocity_scale, config.cfl, nu0, g_mag)
    dt_max = time_step(h0, scene.velocity_scale, CFL_LIMIT, nu0, g_mag)
    if dt > dt_max * (1 + 1e-9):
        raise ValueError(
            f"time step {dt:.4g} s (Config.dt) exceeds the stability limit {dt_max:.4g} s: min of {CFL_LIMIT} h/U "
            f"(h = {h0:.4g} m, U = {scene.velocity_scale:.4g} m/s, the scene's velocity scale), 0.125 h^2/nu and "
            f"0.25 sqrt(h/g); leave Config.dt unset for the default (Config.cfl = {config.cfl})")

    check_thin_solids(scene, walls, dx, kernel.support, config.h_over_dx_max)

    cutoff = kernel.support * config.h_over_dx_max * dx
    skin = config.skin * dx
    search = make_neighbor_search(dlo, dhi, cutoff, skin, capacity_multiplier=config.neighbor_capacity,
                                  n_rows=n_f)  # rows for the fluid only
    # background cells of the multigrid preconditioner: a pair joins neighbouring cells only
    grids = multigrid.make_grid_hierarchy(dlo, dhi, cutoff, dim) if config.preconditioner == "multigrid" else None
    offsets = jnp.asarray(_lattice_offsets(dim, int(math.ceil(kernel.support * config.h_over_dx_max)) + 1) * dx, dtype)

    xw0 = jnp.asarray(walls.x, dtype)
    dw = jnp.asarray(walls.depth, dtype)
    nw = jnp.asarray(walls.normal, dtype)
    surface_offset = dw[:, None] * nw  # wall particle -> its surface point
    surface_points = xw0 + surface_offset  # at rest (moving bodies add their offset)
    reach_lo, reach_hi = (jnp.asarray(r, dtype) for r in guard_reach(scene, walls, dx))  # wall guard
    from .mesh import MeshSolid

    # curved solids (meshes, discs, balls; moving or not): N_iw at their wall particles uses the
    # fluid velocity at the marker (Config.wall_flux_velocity = "curved")
    curved_all = [i for i, b in enumerate(scene.bodies) if isinstance(b.shape, (MeshSolid, Sphere))]
    curved_solid = np.isin(walls.body, curved_all)
    curved_solid_w = jnp.asarray(curved_solid)
    # those at rest: their exact signed distance on a grid of dx/4, for the second wall guard (step 6b)
    curved_bodies = [i for i in curved_all if config.curved_wall_guard and scene.bodies[i].motion is None]
    curved_grids = [distance_grid(scene.bodies[i].shape, dx / 4, dx) for i in curved_bodies]
    curved_w = jnp.asarray(np.isin(walls.body, curved_bodies))  # wall particles of those solids
    # settled here: without curved solids "curved" is "row", and the marker velocity is not computed
    marker_flux = config.wall_flux_velocity == "marker" or (config.wall_flux_velocity == "curved"
                                                            and bool(curved_solid.any()))
    body = jnp.asarray(walls.body)
    vol_w = jnp.asarray(walls.volume, dtype)
    moving = [b.motion for b in scene.bodies]
    any_moving = any(m is not None for m in moving)
    g_j = jnp.asarray(gvec, dtype)
    div_r_thr = config.div_r_threshold(dim)
    div_r_alone = config.div_r_alone_threshold(dim)
    beta = config.surface_density_ratio
    mvmrg = config.boundary == "mvmrg"
    corrected = config.marker_interpolation == "corrected"
    check_sensors(scene)
    sample_pts, sample_owner, n_sensors = make_sensors(scene.sensors, dim)
    sample_pts = jnp.asarray(sample_pts, dtype)
    predictor_effects = [e for e in scene.effects if e.accelerate is not None]
    shift_effects = [e for e in scene.effects if e.shift is not None]

    def wall_state(t):
        """Wall particle positions, velocities and accelerations at time t."""
        if not any_moving:
            z = jnp.zeros_like(xw0)
            return xw0, z, z
        offs, vels, accs = [], [], []
        for m in moving:
            if m is None:
                z = jnp.zeros((dim,), dtype)
                offs.append(z), vels.append(z), accs.append(z)
            else:
                o, v, a = m(t)
                offs.append(jnp.asarray(o, dtype)), vels.append(jnp.asarray(v, dtype)), accs.append(jnp.asarray(a, dtype))
        offs, vels, accs = jnp.stack(offs), jnp.stack(vels), jnp.stack(accs)
        return xw0 + offs[body], vels[body], accs[body]

    def markers(xw, prm):
        return xw + prm.marker_scale * dw[:, None] * nw

    def points(x, t, prm):
        xw, uw, aw = wall_state(t)
        return jnp.concatenate([x, xw], axis=0), (xw, uw, aw, markers(xw, prm))

    # ---- the step --------------------------------------------------------------------------------
    def step(state: State, prm: Params):
        with Stages() as stage:  # names the stages in the compiled step (experiments/profile_step.py)
            return _step(state, prm, stage)

    def _step(state: State, prm: Params, stage: Stages):
        # the neighbour cutoff and the wall layers are sized for h_over_dx_max: h is clipped to the
        # supported range (outside it the kernel support would be cut silently)
        h = jnp.clip(prm.h_over_dx, H_OVER_DX_RANGE[0], config.h_over_dx_max) * dx
        x, u, t = state.x, state.u, state.t
        stage("neighbours")
        pts, (xw, uw, aw, xm) = points(x, t, prm)
        nbrs = search.update(pts, state.nbrs)
        idx_f = nbrs.idx[:n_f]

        stage("pairs")
        # kinds of neighbours of the fluid rows
        is_fluid_j = idx_f < n_f
        is_wall_j = (idx_f >= n_f) & (idx_f < n_f + n_w)
        pf = ops.pairs(x, pts, idx_f, kernel, h, valid=is_fluid_j | is_wall_j)
        idx_fluid_only = jnp.where(is_fluid_j, idx_f, n_f)  # gathers from fluid arrays
        idx_wall_local = jnp.where(is_wall_j, idx_f - n_f, n_w)  # gathers from wall arrays
        # volumes: dx^dim for fluid, the solid volume each wall particle stands for (see geometry)
        v_fluid = jnp.where(pf.mask & is_fluid_j, volume, 0.0).astype(dtype)
        v_all = v_fluid + jnp.where(pf.mask & is_wall_j, ops.gather(vol_w, idx_wall_local), 0.0)

        stage("wall_table")
        # The wall table: the rows that list a wall neighbour (wall_rows, R of them, padded with
        # n_f) and those walls (R, Kw). Everything that concerns wall pairs only (markers, the
        # Neumann data, the free-surface veto, the wall guard) runs over it instead of over every
        # row's K slots (2-D dam break at dx 5 mm: 702 of 7200 rows list a wall, 6210 wall pairs
        # against 288k slots). ``at_rows`` gathers row values for it, ``to_rows`` adds its row
        # sums back into the rows.
        wr = nbrs.wall_rows
        is_w = nbrs.wall_idx < n_f + n_w
        wl = jnp.where(is_w, nbrs.wall_idx - n_f, n_w)  # gathers from wall arrays

        def at_rows(v):
            return ops.gather(v, wr)

        def to_rows(row_values):
            return jax.ops.segment_sum(row_values, wr, num_segments=n_f + 1, indices_are_sorted=True)[:n_f]

        x_r = at_rows(x)
        wall_pairs = ops.pairs(x_r, pts, nbrs.wall_idx, kernel, h, valid=is_w)
        v_w = jnp.where(wall_pairs.mask, ops.gather(vol_w, wl), 0.0)

        stage("markers")
        # markers: the fluid seen by the marker of wall w are the fluid rows that list w as a
        # neighbour (within cutoff + skin of X_w); their kernel weights at X'_w are scattered to w.
        # This keeps markers out of the neighbour list (in 3-D corners many markers coincide).
        d_m = ops.gather(xm, wl) - x_r[:, None, :]
        r_m = jnp.sqrt(jnp.sum(d_m**2, -1) + (1e-6 * dx) ** 2)
        w_m = jnp.where(is_w, kernel.w(r_m, h), 0.0) * volume

        def to_walls(pair_values):  # sums over the wall table's pairs of each wall particle
            flat = pair_values.reshape((-1,) + pair_values.shape[2:])
            return jax.ops.segment_sum(flat, wl.reshape(-1), num_segments=n_w + 1)[:n_w]

        compl_m = to_walls(w_m)
        dry_m = compl_m < config.dry_threshold
        # a dry marker's completeness may be 0: divide by 1 there (its value is replaced), so that no
        # 0/0 enters the derivative (in float32 a floor of 1e-30 squares to 0)
        compl_safe = jnp.where(dry_m, 1.0, compl_m)

        stage("surface")
        # 2. density and the free surface
        w0 = kernel.w(jnp.zeros((), dtype), h)
        rho_lattice = mass * jnp.sum(kernel.w(jnp.sqrt(jnp.sum(offsets**2, -1)), h))
        rho = ops.density(pf, rho0 * v_all, mass, w0)
        ratio = rho / rho_lattice
        # Both surface tests see fluid and *wet* wall particles only: wall particles above the
        # waterline (dry markers) would fill a corner particle's support and hide the free surface
        # (in a 3-D tank corner div r read 2.47 against the 2.4 threshold; 2.16 without the dry walls),
        # and a splash touching only dry walls would be an interior row without fluid neighbours.
        wet_j = ops.gather(~dry_m, idx_wall_local)
        # wall-pair data, on the wall table (R, Kw)
        wet_w = ops.gather(~dry_m, wl)
        n_pair = ops.gather(nw, wl)  # (R, Kw, dim)
        uw_pair = ops.gather(uw, wl)
        # u^n relative to the wall, and pairs faster than sqrt(g dx) (Froude number on dx above 1):
        # for the surface test, the marker offset and N_iw below
        ui_rel = at_rows(u)[:, None, :] - uw_pair
        fast = jnp.sum(ui_rel**2, -1) > g_mag * dx
        v_wet = jnp.where(is_wall_j & ~wet_j, 0.0, v_all)
        ratio_wet = ops.density(pf, rho0 * v_wet, mass, w0) / rho_lattice
        div_r = ops.position_divergence(pf, v_wet)
        # a row with (almost) no fluid neighbours is a splash: Dirichlet, never an interior row (with
        # only wall neighbours its PPE row would be singular under mvmrg)
        n_fluid_nb = ops.row_sum((pf.mask & is_fluid_j).astype(jnp.int32))
        # and a clump of spray (div r far below the interior value dim, rho high from the clumping)
        # is at atmospheric pressure too (Config.surface_div_r_alone)
        soft_surface = (ratio_wet < beta) & (div_r < div_r_thr)
        hard_surface = (div_r < div_r_alone) | (n_fluid_nb < 3)
        surface = soft_surface | hard_surface
        # the free-surface normal from the concentration gradient over fluid AND wall particles: in a
        # wall corner the walls fill the support sideways and the normal stays vertical
        grad_c = ops.concentration_gradient(pf, v_all)
        normal_fluid = -grad_c / jnp.sqrt(jnp.sum(grad_c**2, -1, keepdims=True) + (1e-6 / dx) ** 2)
        if config.wall_gap_not_surface:
            # A particle whose missing support is a gap to a wall it faces is not on the free surface.
            # Lattice water beside a wall that does not conform to the grid leaves gaps of up to about
            # a spacing (the fill keeps dx/2 from the surface): around a 2-D disc at dx = 10 mm 16 of
            # the 40 particles next to it read rho/rho_lat 0.82-0.88 and div r 1.5-1.7, took the
            # Dirichlet value deep under water, pulled the whole tank's pressure 1.4 kPa down and the
            # still water went unstable. Vetoed: the surface test's normal points at the surface point
            # of a wet wall particle within 1.5 dx (within 45 degrees of it) whose wall faces the
            # particle (n_w . n < -1/2). At a waterline beside a wall the normal is along the wall
            # (n_w . n ~ 0), and above a floor it is along the floor's normal: neither is vetoed.
            to_sp = ops.gather(xw + surface_offset, wl) - x_r[:, None, :]
            dist_sp = jnp.sqrt(jnp.sum(to_sp**2, -1) + (1e-6 * dx) ** 2)
            normal_r = at_rows(normal_fluid)
            ahead = jnp.sum(to_sp * normal_r[:, None, :], -1) > 0.7 * dist_sp
            facing = jnp.sum(n_pair * normal_r[:, None, :], -1) < -0.5
            # Only in slow, well-filled water, where the gap is the lattice's: a fast row (spray, a
            # sheet running along a wall, faster than sqrt(g dx) relative to it) or a sparse one
            # (rho/rho_lat < 0.75: a sheet a particle or two thick) is a real free surface beside a
            # wall and keeps its flag, as before the veto.
            gap_w = jnp.any(wall_pairs.mask & wet_w & facing & ahead & ~fast & (dist_sp < 1.5 * dx), axis=1)
            gap = (to_rows(gap_w.astype(jnp.int32)) > 0) & (ratio_wet >= 0.75)
            # the rule for spray clumps (div r < div_r_alone) is vetoed too unless the row reads
            # compressed: at dx = 20 mm a particle a spacing from that disc had rho/rho_lat 0.79 and
            # div r 1.38 (clumps read 1.0-1.24)
            clump = (div_r < div_r_alone) & ~(gap & (ratio_wet < 1.0))
            surface = (soft_surface & ~gap) | clump | (n_fluid_nb < 3)
        near_surf = surface | ops.max_over_neighbors(pf, ops.gather(surface, idx_fluid_only) & is_fluid_j)
        stage("renormalisation")
        L = ops.renormalisation(pf, v_all, max_gain=config.max_gradient_gain)
        a_all = 2.0 * v_all * pf.f  # a_ij = 4 m F / (rho_i + rho_j) with rho = rho0
        a_f = jnp.where(is_fluid_j, a_all, 0.0)
        a_w = 2.0 * v_w * wall_pairs.f  # the wall pairs' (on the wall table)

        stage("wall_pairs")
        # pair data for wall neighbours (n_pair, uw_pair: above)
        aw_pair = ops.gather(aw, wl)
        xw_minus_xi = -wall_pairs.xij
        hydro = rho0 * jnp.sum((g_j - aw_pair) * xw_minus_xi, -1)  # H_iw
        # Eliminating a wall pair whose marker is dry (no fluid at the marker to say what the pressure
        # along the wall is) keeps only the Neumann part of H_iw, rho0 ((g - a_w).n) (n.(x_w - x_i)).
        # Its tangential part extrapolates a hydrostatic pressure along the wall from row i alone: a
        # particle beside a vertical wall saw the wall below it at +rho0 g dz and the wall above at
        # -rho0 g dz and floated (a lone particle thrown up a wall at 2 m/s, dx 20 mm: 1.13 m/s after
        # 0.15 s against 0.53 in free fall; in the 3-D bunny run sheets climbed the tank walls to 2.3 m;
        # tests/test_free_surface.py).
        # A slow row of a water body (rho/rho_lat >= 0.5 over fluid and wet walls: the waterline of
        # still water, not spray) keeps the full offset at dry markers too: the dry wall particles
        # above a still tank's corner carry the hydrostatic field its gradient needs (Neumann part
        # alone: the 10 mm tank with h/dx 1.0 drifted to 0.09 m/s in 2 s, the 10 s tanks to 0.35
        # m/s in 2-D and 0.49 m/s in 3-D, against 1e-5 to 9e-3 m/s with the full offset).
        dry_pair_m = ops.gather(dry_m, wl)
        hydro_normal = rho0 * jnp.sum((g_j - aw_pair) * n_pair, -1) * jnp.sum(n_pair * xw_minus_xi, -1)
        surface_r = at_rows(surface)
        water_body_pair = ~fast & at_rows(ratio_wet >= 0.5)[:, None]
        hydro_elim = jnp.where(dry_pair_m & ~water_body_pair, hydro_normal, hydro)
        # The same extrapolation from a fast free-surface particle (spray, a sheet running up a wall:
        # its pressure is the surface value, not a hydrostatic field) into a wet marker: only the
        # Neumann part. Slow surface rows keep the full offset (a still tank's waterline: with the
        # Neumann part alone for every surface row its corners moved at 0.026 m/s against < 0.014).
        # "Fast" uses u^n relative to the wall (u^n, not u*: the body-force part of u* is already in
        # H_iw, dp/dn = (rho0/dt)(u* - U^{n+1}).n).
        fast_surface_pair = surface_r[:, None] & fast
        hydro_marker = jnp.where(fast_surface_pair, hydro_normal, hydro)
        # A ceiling (a wall whose normal has the effective gravity's direction: a lid, an overhang)
        # does not hold free-surface water up. The hydrostatic offset there is negative, -rho0 g d,
        # and sucked a surface particle against it with exactly gravity's force: drops under a
        # lid hung still (dx 20 mm, 0.5 dx under the lid: 0 m/s after 0.1 s against 0.98 of free
        # fall), and in the bunny run the splash left drops under the 1 m lid that fell now and then
        # into the settling water. A surface row sees such a wall at its own pressure (no offset)
        # and N_iw holds it back only when it approaches (Config.ceiling_holds_surface = False).
        if config.ceiling_holds_surface:
            ceiling_surface_pair = jnp.zeros_like(fast)
        else:
            ceiling = jnp.sum((g_j - aw_pair) * n_pair, -1) > 0.1 * g_mag
            ceiling_surface_pair = surface_r[:, None] & ceiling
            hydro_elim = jnp.where(ceiling_surface_pair, 0.0, hydro_elim)
            hydro_marker = jnp.where(ceiling_surface_pair, 0.0, hydro_marker)

        stage("predictor")
        # 3. predictor
        ctx = StepContext(
            config=config, dtype=dtype, dx=dx, dt=dt, h=h, u=u, x=x, pf=pf, L=L, a_all=a_all, v_all=v_all,
            volume=volume, marker_weight=w_m, marker_completeness_safe=compl_safe, marker_dry=dry_m, to_walls=to_walls,
            wall_u=uw, wall_n=nw, wall_rows=wr,
            idx_fluid_only=idx_fluid_only, idx_wall_local=idx_wall_local, is_wall_j=is_wall_j,
            normal_fluid=normal_fluid, near_surf=near_surf, grad_c=grad_c, surface=surface,
        )
        acc = jnp.zeros_like(u)
        for e in predictor_effects:
            with jax.named_scope(e.name):  # names the effect's ops in the compiled step (tests read it)
                acc = acc + e.accelerate(ctx, prm.effects.get(e.name, {}))
        u_star = u + dt * acc

        stage("ppe")
        # 4. pressure Poisson equation
        u_star_j = ops.gather(u_star, idx_fluid_only)
        div_star = ops.row_sum(v_fluid * jnp.sum((u_star_j - u_star[:, None, :]) * pf.gradw, -1))
        alpha = (dt / prm.relaxation_time) ** 2
        source = (rho0 / dt) * div_star + alpha * rho0 * (1.0 - ratio) / dt**2
        # a wall receding from the fluid (the bottom of a lifting gate, U_w.n_w < 0) holds back
        # approaching fluid only and does not suck fluid after it (two-sided, the gate threw spray
        # 0.2 m high); nor does any wall pull a fast free-surface row (spray or a jet, faster than
        # sqrt(g dx) relative to the wall: over a curved wall its pairs ahead approach and behind
        # recede, a net tangential kick; two-sided, the jet off the cylinder gained 3 m/s in a step
        # and stopped the run at 0.94 s). Slow surface rows and interior rows keep the two-sided term,
        # which steadies the still tanks (one-sided at every surface row, the incompatible tank's
        # corners moved at 0.41 m/s instead of 0.02; one-sided everywhere, the sloped tank 1.5 m/s)
        u_n = jnp.sum(ui_rel * n_pair, -1)
        if marker_flux:
            # the fluid's normal velocity at each wall particle's marker (Shepard over the fluid
            # that sees it), not row i's velocity projected on every wall normal in its support: over
            # a curved wall a particle sliding along it has u_i . n_w > 0 ahead (the wall turns
            # away) and < 0 behind, so N_iw lowered the pressure ahead and raised it behind, a push
            # along its motion that grew (2-D disc in still water, dx 10 mm: 2 m/s within 1 s;
            # with the marker velocity 0.008 m/s at 1.5 s). Dry markers and fast surface pairs (spray
            # by a wall, one-sided below) keep the row's own velocity. By default ("curved") only
            # the wall particles of curved solids (meshes, discs, balls) use the marker velocity:
            # on flat walls every pair of a row has the same normal, so the push does not arise,
            # and the row's own velocity damps the still tanks' surface modes that the smoother
            # marker velocity lets grow (10 s still tanks, marker velocity everywhere: 2-D dx 10
            # mm 0.044 m/s, 3-D dx 20 mm 0.52 m/s; "curved": 0.014 and 0.013).
            u_mk = to_walls(w_m[..., None] * at_rows(u)[:, None, :]) / compl_safe[:, None]
            un_mk = ops.gather(jnp.sum((u_mk - uw) * nw, -1), wl)
            use_mk = ~(dry_pair_m | fast_surface_pair)
            if config.wall_flux_velocity == "curved":
                use_mk = use_mk & ops.gather(curved_solid_w, wl)
            u_n = jnp.where(use_mk, un_mk, u_n)
        receding = jnp.sum(uw_pair * n_pair, -1) < 0.0
        one_sided = receding | (surface_r[:, None] & fast) | ceiling_surface_pair
        u_n = jnp.where(one_sided, jnp.minimum(u_n, 0.0), u_n)
        no_pen = (rho0 / dt) * u_n * jnp.sum(n_pair * xw_minus_xi, -1)  # N_iw
        # the Dirichlet value of surface rows (Config.surface_pressure): a uniform value shifts the
        # pressure of each water body and leaves its gradient alone; one that follows the local
        # surface normal (|g.n| dx/2) varies along a ragged surface, and that variation drove a
        # still tank unstable (dx 10 mm: 0.1 m/s at 7.9 s, 2.7 m/s at 10 s; uniform: 0.000 m/s)
        if config.surface_pressure == "half_layer":
            p_surf = jnp.full_like(ratio, rho0 * g_mag * dx / 2)
        elif config.surface_pressure == "half_layer_normal":
            p_surf = rho0 * jnp.abs(jnp.sum(g_j * normal_fluid, -1)) * dx / 2
        else:
            p_surf = jnp.zeros_like(ratio)
        interior = ~surface
        interior_j = ops.gather(interior, idx_fluid_only) & is_fluid_j
        surface_j = ops.gather(surface, idx_fluid_only) & is_fluid_j
        p_surf_j = ops.gather(p_surf, idx_fluid_only)
        diag_f = ops.row_sum(a_f)
        aw_sum = to_rows(ops.row_sum(a_w))
        diag = diag_f + (aw_sum if not mvmrg else 0.0)
        diag = diag + 1e-6 * (diag_f + aw_sum)  # a tiny shift (1e-6 of sum_j a_ij): no row is exactly singular
        # a Dirichlet row is diag p = diag p_surf; a row without neighbours gets the scale 1/dx^2
        # (a floor of 1e-30 overflowed the adjoint solve's derivative in float32)
        diag = jnp.where(interior, diag, jnp.maximum(diag, 1.0 / dx**2))
        rhs_fixed = -source + ops.row_sum(a_f * jnp.where(surface_j, p_surf_j, 0.0))
        if config.ppe_hydrostatic_consistency:
            # The discrete Laplacian sum_j a_ij (p_i - p_j) of a linear field is rho0 g . sum_j a_ij
            # x_ij, zero only where the support (fluid and wall volumes) is symmetric. Beside a
            # wall off the grid it is not (the gaps above), and the hydrostatic field was not the
            # solution of the still water's PPE (2-D disc, dx 10 mm, first step: 450 Pa off against
            # rho0 g dx = 98 Pa, 4.5 m/s^2). Adding that term back makes p = p_surf + rho0 g.(x -
            # x_surface) an exact solution of the discrete system for any arrangement of particles
            # (1 Pa off, 0.008 m/s^2 there); a deferred correction with the known gradient rho0 g.
            # Near the free surface the term lets the lattice tanks' surface modes grow slowly (10 s
            # still tanks: 2-D dx 10 mm 0.014 m/s, 3-D dx 20 mm 0.013 m/s, both growing; without it
            # in the support of surface rows 1.8e-5 and 0.008), but there it is also what keeps the
            # hydrostatic state near a body close to the surface (the disc above at dx 20 mm, 3.5
            # spacings under the surface: 1.0 rho0 g dx off without it), so it stays everywhere.
            m1 = ops.pair_sum(a_all, pf.xij)
            rhs_fixed = rhs_fixed + rho0 * jnp.sum(m1 * g_j, -1)
        # slight compressibility (Params.sound_speed; 0 when infinite): -lap p + p / (c dt)^2 = ... + p^n / (c dt)^2
        kappa = (1.0 / prm.sound_speed / dt) ** 2  # written so that d/dc is 0, not 0 * inf, at c = inf
        diag = jnp.where(interior, diag + kappa, diag)
        rhs_fixed = rhs_fixed + jnp.where(interior, kappa * state.p, 0.0)

        # the couplings of interior rows to interior neighbours, masked once (not in every mat-vec):
        # a Dirichlet row is diag p = diag p_surf
        a_int = jnp.where(interior[:, None] & interior_j, a_f, 0.0)

        def matvec(pv):
            return diag * pv - ops.row_sum(a_int * ops.gather(pv, idx_fluid_only))

        def marker_values(p_fluid):
            if corrected:  # Shepard of p_k + rho0 (g - a_w).(X_w - x_k): exact for hydrostatics
                pw = to_walls(w_m * (at_rows(p_fluid)[:, None] + hydro_marker)) / compl_safe
            else:
                pw = to_walls(w_m * at_rows(p_fluid)[:, None]) / compl_safe
                pw = pw + rho0 * jnp.sum((g_j - aw) * (-(prm.marker_scale * dw)[:, None] * nw), -1)
            return jnp.where(dry_m, 0.0, pw), dry_m

        stage("multigrid_setup")
        if grids is not None:  # from this step's matrix (not differentiated); the grids' part at most
            # Config.multigrid_refresh steps apart and after a step that wore it, kept in the state between
            def assemble():
                return multigrid.grid_operators(grids, x, idx_fluid_only, a_int, diag, interior)

            refresh = config.multigrid_refresh > 1 and state.multigrid is not None  # (a state built without them: every step)
            if refresh:
                due = (state.step % config.multigrid_refresh == 0) | state.multigrid.is_empty() | state.multigrid.worn
                grid_ops = jax.lax.cond(due, assemble, lambda: state.multigrid)
            else:
                grid_ops = assemble()
            precond = multigrid.multigrid_preconditioner(grids, x, idx_fluid_only, a_int, diag, interior, operators=grid_ops)
        else:
            refresh, precond = False, None

        stage("solve")
        def solve(rhs, p0):
            b = jnp.where(interior, rhs, diag * p_surf)
            return pressure.solve(matvec, b, p0, diag, tol=config.cg_tol, maxiter=config.cg_maxiter, precond=precond)

        p0 = jnp.where(interior, state.p, p_surf)
        if mvmrg:
            if config.mvmrg_correction_gain is not None:
                # a row coupled mostly to walls (a particle squeezed into a wedge) would amplify the
                # markers' correction by sum a_w / sum a_f; scaled so that it amplifies at most
                # mvmrg_correction_gain times (rows with fluid share >= 1 / (1 + gain) untouched)
                # (safe division: a row without wall pairs divides by 1, so no 0 * inf in the derivative)
                has_walls = aw_sum > 1e-6 * (diag_f + aw_sum)
                share = config.mvmrg_correction_gain * diag_f / jnp.where(has_walls, aw_sum, 1.0)
                corr_scale = jnp.where(has_walls, jnp.minimum(1.0, share), 1.0)
                # only interior rows amplify it (their PPE rows); a free-surface row's pressure is
                # given, and it sees the markers' values in full (a lone spray particle by a wall has
                # no fluid coefficients at all, so a scale 0 left it the extrapolation H_iw)
                corr_scale = jnp.where(interior, corr_scale, 1.0)
            else:
                corr_scale = jnp.ones_like(diag_f)

            def correction(p_iter):  # c_iw = P_w - p_i - H_iw from the markers of a pressure iterate
                pw, _ = marker_values(p_iter)
                pw_pair = ops.gather(pw, wl)
                c = jnp.where(dry_pair_m | ~is_w, 0.0, pw_pair - at_rows(p_iter)[:, None] - hydro_elim)
                return at_rows(corr_scale)[:, None] * c

            # lagged: the first solve already carries the correction from the last step's pressure
            rhs = rhs_fixed + to_rows(ops.row_sum(a_w * (hydro_elim + no_pen)))
            if config.mvmrg_lagged:
                corr = correction(state.p)
                p, info = solve(rhs + to_rows(ops.row_sum(a_w * corr)), p0)
            else:
                corr = jnp.zeros_like(a_w)
                p, info = solve(rhs, p0)
            iters = info.iterations
            for _ in range(config.mvmrg_sweeps):
                c_new = correction(p)
                corr = config.sweep_relaxation * c_new + (1.0 - config.sweep_relaxation) * corr
                p, info = solve(rhs + to_rows(ops.row_sum(a_w * corr)), p)
                iters = iters + info.iterations
            p_wall_pair = at_rows(p)[:, None] + hydro_elim + no_pen + corr
        else:
            pw_old, _ = marker_values(state.p)
            pw_pair = ops.gather(pw_old, wl)
            p_wall_pair = pw_pair + no_pen
            rhs = rhs_fixed + to_rows(ops.row_sum(a_w * p_wall_pair))
            p, info = solve(rhs, p0)
            iters = info.iterations

        stage("corrector")
        # 5. corrector with the renormalised gradient (fluid and per-pair wall pressures)
        p_f = p
        if config.negative_pressure == "clamp":
            # no fluid suction in the momentum equation (Config docs); the wall values keep their
            # offset from their row's pressure, which carries the hydrostatic and Neumann data
            p_f = jnp.maximum(p, 0.0)
            p_wall_pair = p_wall_pair + at_rows(p_f - p)[:, None]
        # the sum over fluid pairs (all K slots) plus the wall pairs' (on the wall table), then L
        grad_sum = (ops.gradient(pf, v_fluid, p_f, ops.gather(p_f, idx_fluid_only))
                    + to_rows(ops.gradient(wall_pairs, v_w, at_rows(p_f), p_wall_pair)))
        grad_p = ops.renormalised(L, grad_sum)
        u_new = u_star - dt * grad_p / rho0

        stage("positions")
        # 6. positions and position corrections
        x_new = x + 0.5 * dt * (u + u_new)
        for e in shift_effects:
            with jax.named_scope(e.name):
                x_new = x_new + e.shift(ctx, prm.effects.get(e.name, {}), x_new)

        stage("wall_guard")
        # 6b. wall guard (docs/method.md): a fluid particle that ends the step inside the lattice cell of a wall
        # particle and behind that particle's surface plane is inside the solid; it is put back on
        # the plane and its approach velocity removed (counted in Diagnostics.wall_corrections).
        # The cell test (|x - X_w| <= dx/2 per axis, reaching out to the surface) keeps convex solid corners right, where the
        # nearest wall particle's plane alone would also claim fluid beside the corner.
        t_new = ((state.step + 1) * dt).astype(dtype)  # no float32 drift from summing dt
        xw1, uw1, _ = wall_state(t_new)  # walls at the step's end
        # (on the wall table: rows without a wall neighbour are not moved)
        sp_pair = ops.gather(xw1 + surface_offset if any_moving else surface_points, wl)
        xw_pair = ops.gather(xw1, wl)
        # the cell reaches out along the normal to the surface when the surface lies beyond the cell
        # face (an off-grid wall: the surface of a first-layer particle can be up to dx from it)
        tol = 0.5 * dx * (1 + 1e-4)
        reach_hi_pair = ops.gather(reach_hi, wl)
        reach_lo_pair = ops.gather(reach_lo, wl)

        def plane_guard(x_all, u_all, walls_j):
            """(x, u, inside, depth): particles put back on the surface plane of the wall particles
            ``walls_j`` (a mask on the wall table) they are inside of."""
            x_new, u_new = at_rows(x_all), at_rows(u_all)
            off_new = x_new[:, None, :] - xw_pair
            in_cell = walls_j & jnp.all((off_new <= tol + reach_hi_pair) & (-off_new <= tol + reach_lo_pair), axis=-1)
            behind = -jnp.sum(n_pair * (x_new[:, None, :] - sp_pair), -1)  # > 0: behind the surface plane
            behind_all = behind
            behind = jnp.where(in_cell, behind, -jnp.inf)
            k_in = jnp.argmax(behind, axis=1)
            depth_in = jnp.take_along_axis(behind, k_in[:, None], 1)[:, 0]
            inside = depth_in > 0
            # The tip of a sharp convex corner lies in no wall particle's cell (a 90-degree wedge at dx 20 mm:
            # the top half spacing of its apex; a particle ended a step 0.27 mm inside it). There the
            # solid is the intersection of the faces' half-planes: a particle behind the surface plane of
            # every wall particle within 2 dx of it, whose normals differ by more than 60 degrees (a
            # corner, not a curved face: on a curve of radius R they differ by about 2 dx / R there), is
            # inside; it goes out through the plane it is least behind.
            near_w = walls_j & (jnp.sum(off_new**2, -1) < (2.0 * dx) ** 2)
            n_mean = ops.pair_sum(near_w.astype(n_pair.dtype), n_pair)
            n_mean = n_mean / jnp.sqrt(jnp.sum(n_mean**2, -1, keepdims=True) + 1e-12)
            corner = jnp.any(near_w & (jnp.sum(n_pair * n_mean[:, None, :], -1) < math.cos(math.radians(30.0))), axis=1)
            tip_inside = corner & ~inside & jnp.all(~near_w | (behind_all > 0), axis=1) & jnp.any(near_w, axis=1)
            k_tip = jnp.argmin(jnp.where(near_w, behind_all, jnp.inf), axis=1)
            depth_tip = jnp.take_along_axis(jnp.where(near_w, behind_all, 0.0), k_tip[:, None], 1)[:, 0]
            k_in = jnp.where(tip_inside, k_tip, k_in)
            depth_in = jnp.where(tip_inside, depth_tip, depth_in)
            inside = inside | tip_inside
            depth_in = jnp.where(inside, depth_in, 0.0)  # no -inf in the branch not taken
            n_in = jnp.take_along_axis(n_pair, k_in[:, None, None], 1)[:, 0]
            uw1_in = ops.gather(uw1, jnp.take_along_axis(wl, k_in[:, None], 1)[:, 0])
            u_rel_n = jnp.sum((u_new - uw1_in) * n_in, -1)
            if config.wall_guard:
                x_all = x_all + to_rows(depth_in[:, None] * n_in)
                u_all = u_all + to_rows(jnp.where((inside & (u_rel_n < 0))[:, None], -(u_rel_n[:, None] * n_in), 0.0))
            return x_all, u_all, to_rows(inside.astype(jnp.int32)) > 0, to_rows(depth_in)

        x_new, u_new, inside, pen = plane_guard(x_new, u_new, is_w)  # pen: before the wall guard
        if config.wall_guard and curved_grids:
            # Curved solids: the cells and planes of the wall particles follow the surface only to
            # within a spacing's curvature (the 3-D bunny at dx 20 mm, still water: particles 0.7 and
            # 1.3 mm inside it after 0.6 s). Their interpolated exact distance (grid dx/4) puts a
            # particle found closer than 0.1 dx to the surface, or inside, back out to 0.1 dx along
            # the distance's gradient. On a smooth convex surface the interpolation reads at most
            # (dx/4)^2 / (4 R) high; at the bunny's creases and the cracks of its mesh (where the
            # sign of the distance jumps) inside points read up to 2.8 mm (99.9 %) high at dx 20 mm.
            margin = 0.1 * dx
            for grid in curved_grids:
                phi_c, dphi, _ = sample_distance(grid, x_new)
                n_c = dphi / jnp.sqrt(jnp.sum(dphi**2, -1, keepdims=True) + 1e-12)
                bad = phi_c < margin
                x_new = jnp.where(bad[:, None], x_new + (margin - phi_c)[:, None] * n_c, x_new)
                un_c = jnp.sum(u_new * n_c, -1)
                u_new = jnp.where((bad & (un_c < 0))[:, None], u_new - un_c[:, None] * n_c, u_new)
                inside = inside | (phi_c < 0)
                pen = jnp.maximum(pen, jnp.where(phi_c < 0, -phi_c, 0.0))
        # Each pass puts a particle back through one plane, the one it is deepest behind; in a concave
        # corner it can be behind two (three at a 3-D vertex) and stayed behind the shallower one (the
        # 3-D bunny run: 10 um inside the tank at a vertical edge). And the curved push above may go
        # into a flat solid: in the crease between the bunny's overhanging base and the floor its
        # outward normal points down, and a particle 1.9 mm from the bunny was pushed 1.4 mm into the
        # floor (3-D drop, t = 0.41 s). So the flat solids' planes are applied dim - 1 times more.
        if config.wall_guard:
            flat_j = is_w & ~ops.gather(curved_w, wl)
            for _ in range(dim - 1):
                x_new, u_new, inside_k, _ = plane_guard(x_new, u_new, flat_j)
                inside = inside | inside_k

        stage("diagnostics")
        p_wall, _ = marker_values(p)

        # diagnostics
        finite = jnp.all(jnp.isfinite(x_new)) & jnp.all(jnp.isfinite(u_new)) & jnp.all(jnp.isfinite(p))
        if n_sensors:
            sens = sensor_pressures(sample_pts, sample_owner, n_sensors, x, p, kernel, h, volume, rho0, g_j)
        else:
            sens = None
        diag_out = Diagnostics(
            t=t_new,
            cg_iterations=iters,
            cg_residual=info.residual,
            max_speed=jnp.sqrt(jnp.max(jnp.sum(u_new**2, -1))),
            n_surface=jnp.sum(surface),
            penetration=jnp.max(pen),
            wall_corrections=(jnp.sum(inside) if config.wall_guard else jnp.zeros(())).astype(jnp.int32),
            overflow=nbrs.did_buffer_overflow,
            finite=finite,
            sensors=sens,
            multigrid_assembled=jnp.asarray(grids is not None) if not refresh else due,
        )
        kept_ops = grid_ops.after_solve(iters, due) if refresh else state.multigrid
        new = State(x=x_new, u=u_new, p=p, p_wall=p_wall, t=t_new, step=state.step + 1, nbrs=nbrs, surface=surface,
                    multigrid=kept_ops)
        return new, diag_out

    def init(prm: Params | None = None, extra_capacity: int = 0) -> State:
        prm = prm or params
        x = jnp.asarray(scene.fluid_x, dtype)
        t0 = jnp.zeros((), dtype)
        pts, _ = points(x, t0, prm)
        nbrs = search.allocate(pts, extra_capacity=extra_capacity)
        return State(
            x=x,
            u=jnp.asarray(scene.fluid_u, dtype),
            p=jnp.asarray(scene.fluid_p, dtype),
            p_wall=jnp.zeros((n_w,), dtype),
            t=t0,
            step=jnp.zeros((), jnp.int32),
            nbrs=nbrs,
            surface=jnp.zeros((scene.n_fluid,), bool),
            multigrid=None if grids is None else multigrid.empty_grid_operators(grids, scene.n_fluid, dtype),
        )

    def reallocate(state: State, prm: Params, extra_capacity: int = 8) -> State:
        pts, _ = points(state.x, state.t, prm)
        nbrs = search.allocate(pts, extra_capacity=extra_capacity)
        return state.replace(nbrs=nbrs)

    return Solver(scene, config, dt, walls, init, step, params, search, reallocate, wall_state, grids)
