"""Body-fitted initial particles: the lattice fill relaxed against the walls before the first step.

A scene fills its water on a regular lattice at least dx/2 from every solid. Along a sloped, curved or
off-grid wall that leaves gaps of up to a spacing, and the water falls into them at t = 0. ``pack``
relaxes the fill in pseudo-time, each particle moved down its concentration gradient,
dr = -rate h^2 grad C, grad C = sum_j V_j grad W_ij over

- the other fluid particles,
- the wall's solid on its conforming layers (``jisph.geometry.wall_images``): the same wall the
  step's density sees, so the packed fill is at rest under the step's density-invariance term and
  shifting,
- frozen "air" points: the fill's lattice points beyond the water (not fluid, at least dx/2 from every
  solid, within the kernel reach of the fluid), which hold the free surface where the scene has one,

as in the packing of Negi & Ramachandran (2021, Comput. Phys. Commun. 265:108008) and SPHinXsys's
particle relaxation, whose repulsive background pressure is this gradient. The iteration stops when
the mean of h |grad C| over the fluid falls below ``tol`` or after ``iterations``. The initial
pressure follows each particle's move hydrostatically, p += rho0 g . dr.

Packing is on by default where the fill leaves a gap along a wall (``needs_packing``) and
cached by a hash of what it reads (fill, walls, kernel, h, options), in ``$JISPH_CACHE`` or
``~/.cache/jisph``, so that a repeated run does not redo it.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from . import operators as ops
from .geometry import fluid_clearance, wall_images
from .neighbors import make_neighbor_search

PACKING_MODES = ("auto", "on", "off")
# the lid's move per iteration, as a fraction of the move that would bring the water's mean density to
# the lattice's at once (the water below follows over tens of iterations)
LID_RATE = 0.1
# The least distance of a packed particle from a solid (dx), enforced once packed. The relaxation
# leaves a few particles nearer (0.30 dx along the 45-degree slope at 10 mm); there one slid down the
# slope at 0.045 m/s after 1.4 s. Moved out to 0.45 dx: 0.015
# m/s; to 0.5 dx: 0.019; to 0.5 dx after every 50 iterations the step drew them back to 0.29 dx
# (experiments/hydrostatic.py --cases 2d_slope_45).
CLEARANCE = 0.45
# a cached fill is reused only by the same packing code (this file's text is part of the key)
_SOURCE = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()


@dataclass(frozen=True)
class PackingOptions:
    """mode: "auto" (pack where the fill leaves a gap along a wall wider than a lattice row lining a
    plane wall does: ``needs_packing``), "on" or "off".
    iterations: the most pseudo-time iterations; tol: stop once the mean of h |grad C| over the fill is
    below it (a lattice row along a plane wall reads 0; the fill's staircase along a slope 0.01).
    rate: the pseudo-time step, dr = -rate h^2 grad C; max_move: the largest move of one iteration (dx).
    cache: reuse a packed fill of the same inputs (``$JISPH_CACHE`` or ``~/.cache/jisph``)."""

    mode: str = "auto"
    iterations: int = 1000
    tol: float = 1e-3
    rate: float = 0.2
    max_move: float = 0.05
    cache: bool = True

    def __post_init__(self):
        if self.mode not in PACKING_MODES:
            raise ValueError(f"packing.mode = {self.mode!r} is not one of {list(PACKING_MODES)}")
        if not (isinstance(self.iterations, int) and 0 <= self.iterations <= 1_000_000):
            raise ValueError(f"packing.iterations must be a whole number in [0, 1000000], got {self.iterations!r}")
        if not 0.0 < self.tol < 1.0:
            raise ValueError(f"packing.tol must be in (0, 1), got {self.tol}")
        if not 0.0 < self.rate <= 1.0:
            raise ValueError(f"packing.rate must be in (0, 1], got {self.rate}")
        if not 0.0 < self.max_move <= 0.25:
            raise ValueError(f"packing.max_move must be in (0, 0.25] (dx), got {self.max_move}")


def fill_gaps(x, walls, dx, gravity=None, shapes=None):
    """The gap between the fill ``x`` and each wet first-layer wall particle's surface point: the
    distance to the nearest fluid particle less dx/2 (m). Wet: a fluid particle lies within 2 dx, the
    point is not covered by another solid (``shapes``: a quarter spacing out along its normal it is in
    the fluid) and, under gravity, the water beside it (within 2 dx across) stands at least a spacing
    higher. A wall
    lined by a lattice row at dx/2 reads at most (sqrt(2) - 1) dx/2 = 0.21 dx (midway between two
    particles); the fill's staircase along a slope leaves gaps of up to a spacing."""
    from scipy.spatial import cKDTree

    x = np.asarray(x, float)
    first = np.asarray(walls.depth) <= dx * (1 + 1e-9)
    s = (np.asarray(walls.x) + np.asarray(walls.depth)[:, None] * np.asarray(walls.normal))[first]
    if len(s) == 0 or len(x) == 0:
        return np.zeros(0)
    tree = cKDTree(x)
    d = tree.query(s, distance_upper_bound=2 * dx)[0]
    wet = np.isfinite(d)
    if shapes is not None:
        wet &= fluid_clearance(shapes, s + 0.25 * dx * np.asarray(walls.normal)[first]) > 0
    g = None if gravity is None else np.asarray(gravity, float)
    if g is not None and np.linalg.norm(g) > 0:
        up = -g / np.linalg.norm(g)
        for i in np.nonzero(wet)[0]:
            near = tree.query_ball_point(s[i], 2 * dx + (x @ up).max() - s[i] @ up)
            rel = x[near] - s[i]
            across = np.linalg.norm(rel - np.outer(rel @ up, up), axis=1) <= 2 * dx
            wet[i] = bool(np.any(rel[across] @ up >= dx))
    return d[wet] - 0.5 * dx


def needs_packing(scene, walls, margin=0.1) -> bool:
    """Whether the fill leaves a gap along some wall (``fill_gaps``) wider, by ``margin`` dx, than a
    lattice lining a plane wall does ((sqrt(dim) - 1) dx / 2: 0.21 dx in 2-D, 0.37 dx in 3-D)."""
    gaps = fill_gaps(scene.fluid_x, walls, float(scene.dx), scene.gravity, scene.shapes)
    lined = (np.sqrt(scene.dim) - 1.0) / 2
    return bool(gaps.size) and float(gaps.max()) > (lined + margin) * float(scene.dx)



def lattice_around(scene, reach):
    """The fill lattice's points around the water, within ``reach`` (m) of a fluid particle and not
    fluid themselves: (air, wet). Air: those at least dx/2 from every solid, and those closer to a
    solid (where the fill left a gap along a wall) that lie above the water near them (higher along
    -g than every fluid particle within 1.5 dx across), so that the waterline along a wall is held
    too. Wet: the others whose cell is not wholly solid: the gaps the water should fill."""
    from scipy.spatial import cKDTree

    x, dx = np.asarray(scene.fluid_x, float), float(scene.dx)
    origin = x[0] - dx / 2  # the fill's lattice: points origin + (k + 1/2) dx
    lo, hi = x.min(0) - reach, x.max(0) + reach
    k0, k1 = np.floor((lo - origin) / dx), np.ceil((hi - origin) / dx)
    axes = [origin[a] + (np.arange(k0[a], k1[a] + 1) + 0.5) * dx for a in range(scene.dim)]
    pts = np.stack([m.ravel() for m in np.meshgrid(*axes, indexing="ij")], -1)
    tree = cKDTree(x)
    dist, _ = tree.query(pts, distance_upper_bound=reach)
    pts = pts[(dist > 0.5 * dx) & (dist <= reach)]
    clear = fluid_clearance(scene.shapes, pts)
    air = clear >= 0.5 * dx * (1 - 1e-6)
    near_wall = np.nonzero((clear > -0.5 * np.sqrt(scene.dim) * dx) & ~air)[0]
    wet = np.zeros(len(pts), bool)
    wet[near_wall] = True
    g = np.asarray(scene.gravity, float)
    if len(near_wall) and np.linalg.norm(g) > 0:
        up = -g / np.linalg.norm(g)
        height = x @ up
        for i, near in zip(near_wall, tree.query_ball_point(pts[near_wall], 1.5 * dx * np.sqrt(scene.dim))):
            q = pts[i]
            across = [j for j in near if np.linalg.norm((x[j] - q) - ((x[j] - q) @ up) * up) <= 1.5 * dx]
            above = not across or q @ up > max(height[j] for j in across) + 1e-9 * dx
            air[i] = above and clear[i] >= 0.0
            wet[i] = not above
    return pts[air], pts[wet]


def _fluid_fraction(shapes, centres, dx, sub=8):
    """The part of each lattice cell around ``centres`` outside every solid (sub^dim samples)."""
    if len(centres) == 0:
        return np.zeros(0)
    dim = centres.shape[1]
    g = (np.arange(sub) + 0.5) / sub - 0.5
    offs = np.stack([m.ravel() for m in np.meshgrid(*([g] * dim), indexing="ij")], -1) * dx
    samples = (centres[:, None, :] + offs[None]).reshape(-1, dim)
    return (fluid_clearance(shapes, samples) >= 0).reshape(len(centres), -1).mean(1)


def gap_volume(scene, wet):
    """The water the fill is short of: the fluid part of the wet gap cells less the solid part of the
    fill's own cells (m^dim)."""
    dx = float(scene.dx)
    x = np.asarray(scene.fluid_x, float)
    cut = fluid_clearance(scene.shapes, x) < 0.5 * np.sqrt(scene.dim) * dx
    return dx**scene.dim * (np.sum(_fluid_fraction(scene.shapes, wet, dx))
                            - np.sum(1.0 - _fluid_fraction(scene.shapes, x[cut], dx)))


def _cache_key(scene, fixed, volumes, kernel_name, h, options) -> str:
    """What the packed fill depends on: the fill, the fixed points and volumes it is packed against, the
    kernel, h, the options and this file's code."""
    h_ = hashlib.sha256()
    for a in (scene.fluid_x, fixed, volumes, scene.gravity):
        h_.update(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes())
    opts = {k: v for k, v in dataclasses.asdict(options).items() if k not in ("mode", "cache")}
    h_.update(json.dumps([_SOURCE, kernel_name, float(h), float(scene.dx), opts], sort_keys=True).encode())
    return h_.hexdigest()[:24]


def cache_dir() -> Path:
    return Path(os.environ.get("JISPH_CACHE") or Path.home() / ".cache" / "jisph") / "packing"


def _residual(x, pts, nbrs, n_fluid, kernel, h, volumes):
    """grad C_i over fluid, air and wall images (n_fluid, dim)."""
    pr = ops.pairs(x, pts, nbrs.idx[:n_fluid], kernel, h)
    grad_c = ops.concentration_gradient(pr, jnp.where(pr.mask, ops.gather(volumes, nbrs.idx[:n_fluid]), 0.0))
    return grad_c


def _lattice_density(kernel, h, dx, dim):
    """sum_j W(x_j) over a whole lattice of spacing dx (the fill's density in the bulk, per volume)."""
    from .surface import lattice_offsets

    lat = lattice_offsets(dim, int(np.ceil(kernel.support * h / dx)) + 1) * dx
    return float(np.sum(np.asarray(kernel.w(jnp.asarray(np.linalg.norm(lat, axis=-1)), h))))


def _density_ratio(pr, v, air_pair, w0, rho_lat, vol):
    """(rho / rho_lattice over fluid and walls, the air left out; whether the row's support holds an
    air point) from the rows' pairs ``pr``, their volumes ``v`` and which pairs are air (JAX)."""
    ratio = (vol * w0 + ops.row_sum(pr.w * jnp.where(air_pair, 0.0, v))) / (vol * rho_lat)
    return ratio, jnp.any(air_pair, axis=1)


def _density(x, pts, nbrs, n_fluid, n_air, kernel, h, volumes, dx):
    """_density_ratio at positions x (numpy)."""
    idx = nbrs.idx[:n_fluid]
    pr = ops.pairs(x, pts, idx, kernel, h)
    is_air = (idx >= n_fluid) & (idx < n_fluid + n_air)
    v = jnp.where(pr.mask, ops.gather(volumes, idx), 0.0)
    ratio, near_air = _density_ratio(pr, v, pr.mask & is_air, kernel.w(jnp.zeros((), x.dtype), h),
                                     _lattice_density(kernel, h, dx, x.shape[1]), dx ** x.shape[1])
    return np.asarray(ratio, float), np.asarray(near_air)


def density_error(x, pts, nbrs, n_fluid, n_air, kernel, h, volumes, dx):
    """max |rho / rho_lattice - 1| over the fill's particles whose support holds no air point."""
    ratio, near_air = _density(x, pts, nbrs, n_fluid, n_air, kernel, h, volumes, dx)
    inner = ~near_air
    return float(np.max(np.abs(ratio[inner] - 1.0))) if inner.any() else 0.0


def fixed_points(scene, walls, kernel, h, images=None):
    """What the fill is packed against: (points (m, dim), volumes (m,), how many of them are air, the
    gap volume (``gap_volume``)), the air points first, then the wall's images of nonzero volume."""
    dx, dim = float(scene.dx), scene.dim
    offset, vol = wall_images(scene.shapes, walls, dx) if images is None else images
    used = np.asarray(vol).reshape(-1) > 0
    wall_pts = (np.asarray(walls.x, float)[:, None, :] + np.asarray(offset, float)).reshape(-1, dim)[used]
    air, wet = lattice_around(scene, kernel.support * h + dx)
    return (np.concatenate([air, wall_pts], 0), np.concatenate([np.full(len(air), dx**dim), np.asarray(vol).reshape(-1)[used]]),
            len(air), gap_volume(scene, wet))


def relax(scene, walls, fixed, fixed_volume, n_air, gap, kernel, h, options: PackingOptions):
    """The packed fluid positions (n, dim) and a report: iterations; before and after, the residual
    (max h |grad C|, and its mean), the density error (``density_error``) and the widest gap along a
    wall (``fill_gaps``, dx); the largest move (dx); how many particles ended within ``CLEARANCE`` dx of a
    solid and were moved out to it; wall time."""
    t0 = time.perf_counter()
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    dx, dim, n = float(scene.dx), scene.dim, scene.n_fluid
    air = fixed[:n_air]
    volumes = jnp.asarray(np.concatenate([np.full(n, dx**dim), fixed_volume]), dtype)
    x0 = np.asarray(scene.fluid_x, float)
    lo = np.minimum(x0.min(0), fixed.min(0) if len(fixed) else x0.min(0))
    hi = np.maximum(x0.max(0), fixed.max(0) if len(fixed) else x0.max(0))
    search = make_neighbor_search(lo, hi, kernel.support * h, 0.5 * dx, capacity_multiplier=1.3, n_rows=n)
    step_cap = options.max_move * dx
    # The air is a lid: it moves as one along -g, down while the water below it is less dense than
    # the lattice (mean rho / rho_lat over the particles whose support holds no air point) and up while
    # denser, so that the packed water fills the gaps along the walls with its own volume (the water
    # that fills them comes from the top), and the top row under it keeps its height relative to it
    # (moves across gravity only): the step holds every free-surface particle at one Dirichlet value,
    # so a row at uneven heights would start waves. (A lid moved by the water's push on it, against
    # the lattice fill's push at t = 0, left the packed water of the 3-D tank around a sphere 1.0 %
    # below the lattice density: the push sees only the top rows' spacing.)
    keep = np.ones((n, dim))
    g = np.asarray(scene.gravity, float)
    up = np.zeros(dim)
    top = np.zeros(n, bool)
    if n_air and np.linalg.norm(g) > 0:
        from scipy.spatial import cKDTree

        up = -g / np.linalg.norm(g)
        top = cKDTree(air).query(x0, distance_upper_bound=1.01 * dx)[0] <= 1.01 * dx
        keep[top] = 1.0 - np.abs(up)[None]  # axis-aligned gravity: that coordinate is held
    # the first guess: the surface lowered by the gap volume over its area, the water below it
    # compressed towards its lowest point in proportion
    drop, guess = 0.0, x0
    if top.any() and gap > 0:
        drop = gap / (top.sum() * dx ** (dim - 1))
        height = x0 @ up
        guess = x0 - drop * ((height - height.min()) / max(height.max() - height.min(), dx))[:, None] * up[None]
    keep = jnp.asarray(keep, dtype)
    up_j = jnp.asarray(up, dtype)
    top_j = jnp.asarray(top, dtype)[:, None]
    is_air_pt = jnp.asarray(np.r_[np.zeros(n, bool), np.ones(n_air, bool), np.zeros(len(fixed) - n_air, bool)])
    air0 = jnp.asarray(air, dtype)
    walls_j = jnp.asarray(fixed[n_air:], dtype)

    def points(x, lid):
        return jnp.concatenate([x, air0 + lid * up_j, walls_j], 0)

    w0 = kernel.w(jnp.zeros((), dtype), h)
    rho_lat = _lattice_density(kernel, h, dx, dim)
    column = float(np.ptp(x0 @ up)) + dx  # the water's height (m)

    def one(carry, _):
        x, lid, nbrs = carry
        pts = points(x, lid)
        nbrs = search.update(pts, nbrs)
        idx = nbrs.idx[:n]
        pr = ops.pairs(x, pts, idx, kernel, h)
        v = jnp.where(pr.mask, ops.gather(volumes, idx), 0.0)
        g = ops.concentration_gradient(pr, v)
        dr = -options.rate * h * h * g
        size = jnp.sqrt(jnp.sum(dr**2, -1, keepdims=True))
        dr = keep * dr * jnp.minimum(1.0, step_cap / jnp.maximum(size, 1e-30))
        if n_air:
            ratio, near_air = _density_ratio(pr, v, pr.mask & ops.gather(is_air_pt, idx), w0, rho_lat, dx**dim)
            inner = ~near_air
            mean = jnp.sum(jnp.where(inner, ratio, 0.0)) / jnp.maximum(jnp.sum(inner), 1)
            # a fraction of the move that would bring the mean to the lattice's at once
            dlid = jnp.clip(LID_RATE * (mean - 1.0) * column, -step_cap, step_cap)
        else:
            dlid = jnp.zeros((), dtype)
        return (x + dr + top_j * dlid * up_j, lid + dlid, nbrs), h * jnp.mean(jnp.sqrt(jnp.sum(g**2, -1)))

    chunk = 50

    @jax.jit
    def run(x, lid, nbrs):
        (x, lid, nbrs), res = jax.lax.scan(one, (x, lid, nbrs), None, length=chunk)
        return x, lid, nbrs, res

    x, lid = jnp.asarray(scene.fluid_x, dtype), jnp.zeros((), dtype)
    nbrs = search.allocate(points(x, lid), extra_capacity=8)
    g0 = _residual(x, points(x, lid), nbrs, n, kernel, h, volumes)
    err0 = density_error(x, points(x, lid), nbrs, n, n_air, kernel, h, volumes, dx)
    res0 = float(h * jnp.max(jnp.sqrt(jnp.sum(g0**2, -1))))
    res_mean0 = float(h * jnp.mean(jnp.sqrt(jnp.sum(g0**2, -1))))
    x, lid = jnp.asarray(guess, dtype), jnp.asarray(-drop, dtype)
    nbrs = search.allocate(points(x, lid), extra_capacity=8)
    done, res = 0, res_mean0
    while done < options.iterations and res > options.tol:
        x1, lid1, nbrs1, r = run(x, lid, nbrs)
        if bool(nbrs1.did_buffer_overflow):
            nbrs = search.allocate(points(x, lid), extra_capacity=16)
            continue
        x, lid, nbrs = x1, lid1, nbrs1
        done += chunk
        res = float(r[-1])
    xp = np.array(x, float)
    xp, put_back = _clear_of_walls(xp, scene.shapes, CLEARANCE * dx)
    x = jnp.asarray(xp, dtype)
    nbrs = search.allocate(points(x, lid), extra_capacity=8)
    g1 = _residual(x, points(x, lid), nbrs, n, kernel, h, volumes)
    err1 = density_error(x, points(x, lid), nbrs, n, n_air, kernel, h, volumes, dx)
    report = dict(iterations=done, residual_start=res0, residual_mean_start=res_mean0,
                  residual=float(h * jnp.max(jnp.sqrt(jnp.sum(g1**2, -1)))),
                  residual_mean=float(h * jnp.mean(jnp.sqrt(jnp.sum(g1**2, -1)))),
                  largest_move_dx=float(np.max(np.linalg.norm(xp - x0, axis=-1)) / dx), put_back=int(put_back.sum()),
                  density_error_start=err0, density_error=err1,
                  gap_start_dx=float(np.max(fill_gaps(x0, walls, dx, scene.gravity, scene.shapes), initial=0.0)) / dx,
                  gap_dx=float(np.max(fill_gaps(xp, walls, dx, scene.gravity, scene.shapes), initial=0.0)) / dx,
                  air_points=n_air, gap_volume=float(gap), surface_moved_dx=float(lid) / dx, seconds=time.perf_counter() - t0)
    return xp, report


def _clear_of_walls(x, shapes, clearance):
    """``x`` with every particle closer than ``clearance`` to a solid moved out along its normal (again,
    while one moved off one face is still too close to another: the corners of a box), and which moved."""
    x = np.array(x, float)
    moved_any = np.zeros(len(x), bool)
    for _ in range(3):
        moved = False
        for shape in shapes:
            phi, nrm = shape.distance(x)
            close = phi < clearance * (1.0 - 1e-9)
            x[close] += (clearance - phi[close])[:, None] * nrm[close]
            moved_any |= close
            moved |= bool(close.any())
        if not moved:
            break
    return x, moved_any


def pack(scene, walls, kernel, h, options: PackingOptions, images=None):
    """``scene`` with its fill packed (positions, and pressure moved hydrostatically), and the report
    (None when packing does not apply: mode "off", or "auto" with every wall on the grid)."""
    if options.mode == "off" or scene.n_fluid == 0:
        return scene, None
    if any(scene.periodic):  # the relaxation's search and pairs are not periodic
        if options.mode == "on":
            raise ValueError(f"scene {scene.name!r} is periodic: config.packing.mode must be \"auto\" or \"off\" (the "
                             f"packing does not wrap across periodic faces)")
        return scene, None
    if options.mode == "auto" and not needs_packing(scene, walls):
        return scene, None
    fixed, fixed_volume, n_air, gap = fixed_points(scene, walls, kernel, h, images)
    key = _cache_key(scene, fixed, fixed_volume, kernel.name, h, options)
    path = cache_dir() / f"{key}.npz"
    report = None
    if options.cache and path.exists():
        try:
            with np.load(path) as f:
                x = np.asarray(f["x"], float)
                report = dict(json.loads(str(f["report"])), cached=str(path))
        except (OSError, ValueError, KeyError):
            report = None
    if report is None or x.shape != np.shape(scene.fluid_x):
        x, report = relax(scene, walls, fixed, fixed_volume, n_air, gap, kernel, h, options)
        if options.cache:
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
                np.savez(tmp, x=x, report=json.dumps(report))
                os.replace(tmp, path)
            except OSError:
                pass  # a read-only home: pack again next time
        report = dict(report, cached=None)
    # hydrostatic with the moves: p += rho0 (g . dr + |g| dS), dS the free surface's move along -g
    g = np.asarray(scene.gravity, float)
    p = (np.asarray(scene.fluid_p, float) + float(scene.rho0) * (x - np.asarray(scene.fluid_x, float)) @ g
         + float(scene.rho0) * float(np.linalg.norm(g)) * report["surface_moved_dx"] * float(scene.dx))
    return dataclasses.replace(scene, fluid_x=x, fluid_p=p), report
