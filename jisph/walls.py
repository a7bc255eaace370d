"""The wall data every wall treatment shares (docs/method.md, "Particles and walls" and step 4).

- ``WallOptions``: the wall velocity condition (slip / no-slip) and when a marker is dry.
- ``WallGeometry``: the wall particles as JAX arrays and their kinematics at time t (``state``), built
  once per solver.
- ``wall_table``: the rows that list a wall neighbour and those walls, with gathers and scatters
  between rows and walls; every wall-pair-only quantity is computed over it.
- ``images``: the wall pairs with each wall particle's solid on the layers of a grid-conforming wall
  (``geometry.wall_images``), for the sums that set where the fluid rests (``surface``);
- ``markers``: each wall particle's marker weights, completeness and dry flag, and ``marker_shepard``,
  the one Shepard sum at the markers (marker pressure, marker velocity, wall velocity).
- ``pair_kinematics`` and ``neumann_data``: the per-pair data of the wall's Neumann condition, the
  hydrostatic offset H_iw and the no-penetration term N_iw.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import operators as ops
from .geometry import Sphere, distance_grid, wall_images
from .space import displacement

WALL_VELOCITIES = ("slip", "no_slip")


@dataclass(frozen=True)
class WallOptions:
    """velocity: ``"no_slip"`` (the wall velocity seen by viscosity is 2U - u' with u' the fluid
    velocity at the marker) or ``"slip"`` (only the normal part of u' - U is mirrored).
    dry_threshold: a marker whose kernel completeness is below this is dry (no fluid says what the
    pressure there is: wall pressure 0, and only the Neumann part of H_iw for its pairs)."""

    velocity: str = "no_slip"
    dry_threshold: float = 0.1

    def __post_init__(self):
        if self.velocity not in WALL_VELOCITIES:
            raise ValueError(f"walls.velocity = {self.velocity!r} is not one of {list(WALL_VELOCITIES)}")
        if not 0.0 < self.dry_threshold < 1.0:
            raise ValueError(f"walls.dry_threshold must be in (0, 1), got {self.dry_threshold}")


class WallGeometry:
    """The wall particles of a scene as arrays of ``dtype``, and the bodies' motions."""

    def __init__(self, scene, walls, dx, dtype):
        from .mesh import MeshSolid

        self.n = len(walls.x)
        self.dim = scene.dim
        self.x0 = jnp.asarray(walls.x, dtype)
        self.depth = jnp.asarray(walls.depth, dtype)
        self.normal = jnp.asarray(walls.normal, dtype)
        self.surface_offset = self.depth[:, None] * self.normal  # wall particle -> its surface point
        self.surface_points = self.x0 + self.surface_offset  # at rest (moving bodies add their offset)
        self.body = jnp.asarray(walls.body)
        self.volume = jnp.asarray(walls.volume, dtype)
        # each wall particle's solid on the layers a grid-conforming wall would have (three images,
        # ``geometry.wall_images``): the kernel sums that set the fluid's spacing (density, div r, the
        # concentration gradient) see the surface where it is
        offset, volume = wall_images(scene.shapes, walls, dx)
        self.image_offset = jnp.asarray(offset, dtype)  # (n, 3, dim)
        self.image_volume = jnp.asarray(volume, dtype)  # (n, 3)
        # each image's mirror point X + 2 d n from its wall particle's, X_w + 2 d_w n: the image offset
        # reflected in the surface plane (the viscous wall term, ``StepContext.image_velocity``)
        n = np.asarray(walls.normal, float)[:, None, :]
        self.image_mirror_offset = jnp.asarray(offset - 2.0 * np.sum(offset * n, -1, keepdims=True) * n, dtype)
        self.dtype = dtype
        self.motions = [b.motion for b in scene.bodies]
        self.any_moving = any(m is not None for m in self.motions)
        # curved solids (meshes, discs, balls; moving or not): N_iw at their wall particles uses the
        # fluid velocity at the marker (``neumann_data``)
        curved_all = [i for i, b in enumerate(scene.bodies) if isinstance(b.shape, (MeshSolid, Sphere))]
        curved = np.isin(walls.body, curved_all)
        self.has_curved = bool(curved.any())
        self.curved = jnp.asarray(curved)
        # those at rest: their exact signed distance on a grid of dx/4, for the wall guard's second pass
        resting = [i for i in curved_all if scene.bodies[i].motion is None]
        self.curved_grids = [distance_grid(scene.bodies[i].shape, dx / 4, dx) for i in resting]
        self.curved_resting = jnp.asarray(np.isin(walls.body, resting))

    def state(self, t):
        """Wall particle positions, velocities and accelerations at time t."""
        if not self.any_moving:
            z = jnp.zeros_like(self.x0)
            return self.x0, z, z
        offs, vels, accs = [], [], []
        for m in self.motions:
            if m is None:
                z = jnp.zeros((self.dim,), self.dtype)
                offs.append(z), vels.append(z), accs.append(z)
            else:
                o, v, a = m(t)
                offs.append(jnp.asarray(o, self.dtype)), vels.append(jnp.asarray(v, self.dtype))
                accs.append(jnp.asarray(a, self.dtype))
        offs, vels, accs = jnp.stack(offs), jnp.stack(vels), jnp.stack(accs)
        return self.x0 + offs[self.body], vels[self.body], accs[self.body]

    def markers(self, xw, marker_scale):
        """X'_w = X_w + s d n (s = Params.marker_scale)."""
        return xw + marker_scale * self.depth[:, None] * self.normal


class WallTable(NamedTuple):
    """The rows that list a wall neighbour (``rows``, R pieces, padded with n_fluid) and those walls
    (``idx`` into the wall arrays, (R, Kw), padding n_wall): a row with more walls than the width Kw
    spans consecutive pieces (``jisph.neighbors.split_wall_rows``). Everything that concerns wall pairs
    only runs over it instead of over every row's K slots (2-D dam break at dx 5 mm: 702 of 7200 rows
    list a wall, 6210 wall pairs against 288k slots). Sums over a row's walls go through ``to_rows``
    (or ``row_sum``), its max or min through ``over_row``."""

    rows: jnp.ndarray  # (R,)
    real: jnp.ndarray  # (R, Kw) a wall pair, not padding
    idx: jnp.ndarray  # (R, Kw) index into the wall arrays (n_wall: padding)
    x_rows: jnp.ndarray  # (R, dim)
    pairs: ops.Pairs  # row-wall pair geometry
    volume: jnp.ndarray  # (R, Kw) V_w of the pair's wall particle (0 outside the support)
    n_fluid: int
    n_wall: int

    def at_rows(self, v):
        """Row values for the table's rows."""
        return ops.gather(v, self.rows)

    def to_rows(self, row_values):
        """The table's per-row values added back into the fluid rows."""
        return jax.ops.segment_sum(row_values, self.rows, num_segments=self.n_fluid + 1, indices_are_sorted=True)[:self.n_fluid]

    def at_walls(self, v):
        """Wall values for the table's pairs."""
        return ops.gather(v, self.idx)

    def over_row(self, piece_values, how="max"):
        """Each piece's row's max (or "min") of per-piece values (R,): a row may span several pieces."""
        reduce = jax.ops.segment_max if how == "max" else jax.ops.segment_min
        return reduce(piece_values, self.rows, num_segments=self.n_fluid + 1, indices_are_sorted=True)[self.rows]

    def row_sum(self, piece_values):
        """Each piece's row's sum of per-piece values (R, ...)."""
        return self.at_rows(self.to_rows(piece_values))  # padding pieces (row n_fluid) read zero

    def first_of_row(self, chosen):
        """The first piece of each row among the pieces ``chosen`` (R,) bool."""
        j = jnp.arange(self.rows.shape[0])
        return chosen & (self.over_row(jnp.where(chosen, j, j.shape[0]), "min") == j)

    def to_walls(self, pair_values):
        """Sums over the table's pairs of each wall particle."""
        flat = pair_values.reshape((-1,) + pair_values.shape[2:])
        return jax.ops.segment_sum(flat, self.idx.reshape(-1), num_segments=self.n_wall + 1)[:self.n_wall]


def wall_table(nbrs, x, points, n_fluid, n_wall, kernel, h, wall_volume, space=None) -> WallTable:
    rows = nbrs.wall_rows
    real = nbrs.wall_idx < n_fluid + n_wall
    idx = jnp.where(real, nbrs.wall_idx - n_fluid, n_wall)
    x_rows = ops.gather(x, rows)
    pairs = ops.pairs(x_rows, points, nbrs.wall_idx, kernel, h, valid=real, space=space)
    volume = jnp.where(pairs.mask, ops.gather(wall_volume, idx), 0.0)
    return WallTable(rows, real, idx, x_rows, pairs, volume, n_fluid, n_wall)


class Images(NamedTuple):
    """The table's row-wall pairs with each wall particle's three images (``WallGeometry``) in its
    slot's place: slot (i, 3 k + j) is image j of the wall in slot (i, k)."""

    pairs: ops.Pairs  # (R, 3 Kw)
    volume: jnp.ndarray  # (R, 3 Kw) the images' volumes (0 outside the support)
    wet: jnp.ndarray  # (R, 3 Kw) the image's wall particle has a wet marker


def images(table: WallTable, xw, geom: WallGeometry, dry, kernel, h, space=None) -> Images:
    n_img = geom.image_offset.shape[1]
    pts = (xw[:, None, :] + geom.image_offset).reshape(-1, xw.shape[-1])
    real = jnp.repeat(table.real, n_img, axis=1)
    idx = jnp.where(real, (table.idx[:, :, None] * n_img + jnp.arange(n_img)).reshape(table.idx.shape[0], -1),
                    pts.shape[0])
    pairs = ops.pairs(table.x_rows, pts, idx, kernel, h, valid=real, space=space)
    volume = jnp.where(pairs.mask, ops.gather(geom.image_volume.reshape(-1), idx), 0.0)
    wet = jnp.repeat(table.at_walls(~dry), n_img, axis=1)
    return Images(pairs, volume, wet)


class Markers(NamedTuple):
    """Kernel weights of the fluid at each wall particle's marker, on the wall table."""

    weight: jnp.ndarray  # (R, Kw) W(|X'_w - x_i|) V
    completeness: jnp.ndarray  # (n_wall,) sum of the weights
    dry: jnp.ndarray  # (n_wall,) completeness below WallOptions.dry_threshold
    completeness_safe: jnp.ndarray  # (n_wall,) completeness, 1 where dry (no 0/0 in the derivative)
    offset: jnp.ndarray = None  # (R, Kw, dim) x_i - X'_w (for ``marker_linear``)


def markers(table: WallTable, x_markers, kernel, h, volume, dx, dry_threshold, space=None) -> Markers:
    """The fluid seen by the marker of wall w are the fluid rows that list w as a neighbour (within
    cutoff + skin of X_w); their kernel weights at X'_w are scattered to w. This keeps markers out of
    the neighbour list (in 3-D corners many markers coincide)."""
    d_m = displacement(space, ops.gather(x_markers, table.idx), table.x_rows[:, None, :])
    r_m = jnp.sqrt(jnp.sum(d_m**2, -1) + (1e-6 * dx) ** 2)
    w_m = jnp.where(table.real, kernel.w(r_m, h), 0.0) * volume
    compl = table.to_walls(w_m)
    dry = compl < dry_threshold
    # a dry marker's completeness may be 0: divide by 1 there (its value is replaced), so that no 0/0
    # enters the derivative (in float32 a floor of 1e-30 squares to 0)
    return Markers(w_m, compl, dry, jnp.where(dry, 1.0, compl), -d_m)


def marker_linear(mk: Markers, table: WallTable, row_values, dx, ridge=1e-2, slope=False):
    """The linear moving-least-squares value at each marker of fluid row values (n_fluid, dim): the
    constant a of the weighted fit v_i ~ a + b . (x_i - X'), exact for linear fields where the
    Shepard value is not (beside a wall the support is one-sided, and the Shepard value reads the
    field of the fluid's centroid, up to a spacing away). ``ridge`` (times the weights' sum, the
    offsets in spacings) pulls b towards 0 where the fluid around the marker is too thin to fix a
    slope, so the value falls back towards the Shepard one there; a dry marker's system is made
    regular (its value is replaced by the caller)."""
    d = mk.offset / dx  # (R, Kw, dim), in spacings
    dim = d.shape[-1]
    w = mk.weight
    v = table.at_rows(row_values)  # (R, dim)
    dry = jnp.where(mk.dry, 1.0, 0.0)
    # the normal equations [[S, s^T], [s, M]] [a; b] = [r; R] by their Schur complement
    # C = M - s s^T / S, a dim x dim inverse in closed form: the batched LU of the (1 + dim) system it
    # replaces cost the dam break's step 12-17 % (2-D, dx 5 mm) and 6-11 % (3-D, dx 20 mm)
    S = mk.completeness + dry  # = sum of the weights (+1 where dry: a regular system)
    s_ = table.to_walls(w[..., None] * d)  # (n_wall, dim)
    M = table.to_walls(w[..., None, None] * d[..., :, None] * d[..., None, :])
    M = M + (ridge * mk.completeness_safe + dry)[:, None, None] * jnp.eye(dim, dtype=d.dtype)
    r = table.to_walls(w[..., None] * v[:, None, :])  # (n_wall, dim_v)
    R = table.to_walls(w[..., None, None] * d[..., :, None] * v[:, None, None, :])  # (n_wall, dim, dim_v)
    C = M - s_[:, :, None] * s_[:, None, :] / S[:, None, None]
    b = jnp.einsum("nij,njk->nik", ops.small_inv(C), R - s_[:, :, None] * r[:, None, :] / S[:, None, None])
    a = (r - jnp.einsum("ni,nik->nk", s_, b)) / S[:, None]  # the value at the marker, then the slope per spacing
    return (a, b / dx) if slope else a


def marker_shepard(mk: Markers, table: WallTable, row_values, pair_offset=None):
    """The Shepard value at each marker of fluid row values (n_fluid,) or (n_fluid, dim), optionally
    plus a per-pair offset (R, Kw) added to each row's value before weighting."""
    v = table.at_rows(row_values)
    if v.ndim == 1:
        v = v[:, None] if pair_offset is None else v[:, None] + pair_offset
        return table.to_walls(mk.weight * v) / mk.completeness_safe
    return table.to_walls(mk.weight[..., None] * v[:, None, :]) / mk.completeness_safe[:, None]


def mirrored(um, wall_u, wall_n, dry, options: WallOptions):
    """The wall value of a fluid velocity ``um`` read at a mirror point: no-slip 2U - u' (the linear
    extrapolation through the surface), slip mirrors the normal part of u' - U only; a dry one takes U
    (shapes broadcast: (n, dim) or (n, k, dim) with ``dry`` of the leading shape)."""
    if options.velocity == "no_slip":
        uw = 2.0 * wall_u - um
    else:
        uw = um - 2.0 * jnp.sum((um - wall_u) * wall_n, -1, keepdims=True) * wall_n
    return jnp.where(dry.reshape(dry.shape + (1,) * (um.ndim - dry.ndim)), wall_u, uw)


class PairKinematics(NamedTuple):
    """Per wall pair (R, Kw): the wall's normal and velocity, u^n relative to it, and whether that
    is faster than sqrt(g dx) (Froude number on dx above 1)."""

    normal: jnp.ndarray  # (R, Kw, dim)
    wall_u: jnp.ndarray  # (R, Kw, dim)
    u_rel: jnp.ndarray  # (R, Kw, dim)
    fast: jnp.ndarray  # (R, Kw)
    wet: jnp.ndarray  # (R, Kw) the wall's marker is wet


def pair_kinematics(table: WallTable, mk: Markers, u, wall_u, wall_n, g_mag, dx) -> PairKinematics:
    n_pair = table.at_walls(wall_n)
    uw_pair = table.at_walls(wall_u)
    ui_rel = table.at_rows(u)[:, None, :] - uw_pair
    fast = jnp.sum(ui_rel**2, -1) > g_mag * dx
    return PairKinematics(n_pair, uw_pair, ui_rel, fast, table.at_walls(~mk.dry))


class NeumannData(NamedTuple):
    """Per wall pair (R, Kw) data of the wall condition dp/dn = rho0 (g - a_w).n + (rho0/dt)(u* - U).n.

    hydro: H_iw = rho0 (g - a_w).(x_w - x_i); hydro_elim: what the per-pair elimination of the wall
    pressure adds to p_i (H_iw, or its normal part where the marker cannot say better); hydro_marker:
    the offset of each row's value in the marker's corrected Shepard sum; no_pen: N_iw; dry: the
    pair's marker is dry; one_sided: N_iw only holds approaching fluid back."""

    hydro: jnp.ndarray
    hydro_elim: jnp.ndarray
    hydro_marker: jnp.ndarray
    no_pen: jnp.ndarray
    dry: jnp.ndarray
    one_sided: jnp.ndarray


def neumann_data(table: WallTable, mk: Markers, kin: PairKinematics, geom: WallGeometry, u, wall_u, wall_a,
                 surface, ratio_wet, rho0, g, g_mag, dt) -> NeumannData:
    aw_pair = table.at_walls(wall_a)
    n_pair = kin.normal
    xw_minus_xi = -table.pairs.xij
    hydro = rho0 * jnp.sum((g - aw_pair) * xw_minus_xi, -1)  # H_iw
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
    dry_pair = table.at_walls(mk.dry)
    hydro_normal = rho0 * jnp.sum((g - aw_pair) * n_pair, -1) * jnp.sum(n_pair * xw_minus_xi, -1)
    surface_r = table.at_rows(surface)
    water_body_pair = ~kin.fast & table.at_rows(ratio_wet >= 0.5)[:, None]
    hydro_elim = jnp.where(dry_pair & ~water_body_pair, hydro_normal, hydro)
    # The same extrapolation from a fast free-surface particle (spray, a sheet running up a wall:
    # its pressure is the surface value, not a hydrostatic field) into a wet marker: only the
    # Neumann part. Slow surface rows keep the full offset (a still tank's waterline: with the
    # Neumann part alone for every surface row its corners moved at 0.026 m/s against < 0.014).
    # "Fast" uses u^n relative to the wall (u^n, not u*: the body-force part of u* is already in
    # H_iw, dp/dn = (rho0/dt)(u* - U^{n+1}).n).
    fast_surface_pair = surface_r[:, None] & kin.fast
    hydro_marker = jnp.where(fast_surface_pair, hydro_normal, hydro)
    # A ceiling (a wall whose normal has the effective gravity's direction: a lid, an overhang)
    # does not hold free-surface water up: a surface row sees it at its own pressure (no offset),
    # and N_iw holds it back only when it approaches (docs/method.md step 4).
    ceiling = jnp.sum((g - aw_pair) * n_pair, -1) > 0.1 * g_mag
    ceiling_surface_pair = surface_r[:, None] & ceiling
    hydro_elim = jnp.where(ceiling_surface_pair, 0.0, hydro_elim)
    hydro_marker = jnp.where(ceiling_surface_pair, 0.0, hydro_marker)

    # N_iw, the wall flux of u*. A wall receding from the fluid (the bottom of a lifting gate,
    # U_w.n_w < 0) holds back approaching fluid only and does not suck fluid after it (two-sided, the
    # gate threw spray 0.2 m high); nor does any wall pull a fast free-surface row (spray or a jet,
    # faster than sqrt(g dx) relative to the wall: over a curved wall its pairs ahead approach and
    # behind recede, a net tangential kick; two-sided, the jet off the cylinder gained 3 m/s in a step
    # and stopped the run at 0.94 s). Slow surface rows and interior rows keep the two-sided term,
    # which steadies the still tanks (one-sided at every surface row, the incompatible tank's corners
    # moved at 0.41 m/s instead of 0.02; one-sided everywhere, the sloped tank 1.5 m/s).
    u_n = jnp.sum(kin.u_rel * n_pair, -1)
    if geom.has_curved:
        # At the wall particles of curved solids (meshes, discs, balls) the fluid's normal velocity
        # at the marker (Shepard over the fluid that sees it), not row i's velocity projected on
        # every wall normal in its support: over a curved wall a particle sliding along it has
        # u_i . n_w > 0 ahead (the wall turns away) and < 0 behind, so N_iw lowered the pressure
        # ahead and raised it behind, a push along its motion that grew (2-D disc in still water,
        # dx 10 mm: 2 m/s within 1 s; with the marker velocity 0.008 m/s at 1.5 s). Dry markers and
        # fast surface pairs keep the row's own velocity, and so do flat walls, where every pair of a
        # row has the same normal and the row's velocity damps the still tanks' surface modes
        # (docs/method.md step 4).
        u_mk = marker_shepard(mk, table, u)
        un_mk = table.at_walls(jnp.sum((u_mk - wall_u) * geom.normal, -1))
        use_mk = ~(dry_pair | fast_surface_pair)
        use_mk = use_mk & table.at_walls(geom.curved)
        u_n = jnp.where(use_mk, un_mk, u_n)
    receding = jnp.sum(kin.wall_u * n_pair, -1) < 0.0
    one_sided = receding | (surface_r[:, None] & kin.fast) | ceiling_surface_pair
    u_n = jnp.where(one_sided, jnp.minimum(u_n, 0.0), u_n)
    no_pen = (rho0 / dt) * u_n * jnp.sum(n_pair * xw_minus_xi, -1)  # N_iw
    return NeumannData(hydro, hydro_elim, hydro_marker, no_pen, dry_pair, one_sided)


def marker_pressure(mk: Markers, table: WallTable, p, hydro_marker, plain: bool = False, plain_offset=None):
    """P_w at each marker from the fluid pressure p: the hydrostatically corrected Shepard value
    sum_k S_k [p_k + rho0 (g - a_w).(X_w - x_k)] (exact for hydrostatics), or with ``plain`` the
    Shepard value of p_k plus ``plain_offset``, the hydrostatic offset from marker to wall particle
    (the seed paper's marker). Dry markers read 0."""
    if plain:
        pw = marker_shepard(mk, table, p) + plain_offset
    else:
        pw = marker_shepard(mk, table, p, hydro_marker)
    return jnp.where(mk.dry, 0.0, pw)
