"""The wall guard (docs/method.md step 6b): a fluid particle that ends a step inside a solid is put
back on its surface and its approach velocity removed."""
from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from . import operators as ops
from .geometry import sample_distance
from .space import displacement


@dataclass(frozen=True)
class GuardOptions:
    """enabled: put particles found inside a solid back (counted per step in
    ``Diagnostics.wall_corrections``); False only reports the depth (``Diagnostics.penetration``)."""

    enabled: bool = True

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise ValueError(f"guard.enabled must be true or false, got {self.enabled!r}")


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


class Guard:
    """The guard of one solver: the wall geometry and each wall particle's cell reach."""

    def __init__(self, options: GuardOptions, geom, reach, dx, space=None):
        self.options, self.geom, self.dx, self.space = options, geom, dx, space
        self.reach_lo, self.reach_hi = (jnp.asarray(r, geom.dtype) for r in reach)

    def __call__(self, x_new, u_new, table, n_pair, t_new):
        """(x, u, inside, penetration): the guarded positions and velocities, the particles found
        inside a solid, and each one's depth there before the guard."""
        geom, dx, enabled = self.geom, self.dx, self.options.enabled
        xw1, uw1, _ = geom.state(t_new)  # walls at the step's end
        # (on the wall table: rows without a wall neighbour are not moved)
        sp_pair = table.at_walls(xw1 + geom.surface_offset if geom.any_moving else geom.surface_points)
        xw_pair = table.at_walls(xw1)
        # the cell reaches out along the normal to the surface when the surface lies beyond the cell
        # face (an off-grid wall: the surface of a first-layer particle can be up to dx from it)
        tol = 0.5 * dx * (1 + 1e-4)
        reach_hi_pair = table.at_walls(self.reach_hi)
        reach_lo_pair = table.at_walls(self.reach_lo)

        def plane_guard(x_all, u_all, walls_j):
            """(x, u, inside, depth): particles put back on the surface plane of the wall particles
            ``walls_j`` (a mask on the wall table) they are inside of. The cell test (|x - X_w| <= dx/2
            per axis, reaching out to the surface) keeps convex solid corners right, where the nearest
            wall particle's plane alone would also claim fluid beside the corner."""
            x_new, u_new = table.at_rows(x_all), table.at_rows(u_all)
            off_new = displacement(self.space, x_new[:, None, :], xw_pair)
            in_cell = walls_j & jnp.all((off_new <= tol + reach_hi_pair) & (-off_new <= tol + reach_lo_pair), axis=-1)
            behind = -jnp.sum(n_pair * displacement(self.space, x_new[:, None, :], sp_pair), -1)  # > 0: behind the surface plane
            behind_all = behind
            behind = jnp.where(in_cell, behind, -jnp.inf)
            # a row's walls may span several pieces of the table: the deepest over the row, taken
            # from the first piece that holds it
            k_in = jnp.argmax(behind, axis=1)
            depth_piece = jnp.take_along_axis(behind, k_in[:, None], 1)[:, 0]
            depth_in = table.over_row(depth_piece)
            inside = depth_in > 0
            win = table.first_of_row(depth_piece == depth_in)
            # The tip of a sharp convex corner lies in no wall particle's cell (a 90-degree wedge at dx
            # 20 mm: the top half spacing of its apex; a particle ended a step 0.27 mm inside it). There
            # the solid is the intersection of the faces' half-planes: a particle behind the surface
            # plane of every wall particle within 2 dx of it, whose normals differ by more than 60
            # degrees (a corner, not a curved face: on a curve of radius R they differ by about 2 dx / R
            # there), is inside; it goes out through the plane it is least behind.
            near_w = walls_j & (jnp.sum(off_new**2, -1) < (2.0 * dx) ** 2)
            n_mean = table.row_sum(ops.pair_sum(near_w.astype(n_pair.dtype), n_pair))
            n_mean = n_mean / jnp.sqrt(jnp.sum(n_mean**2, -1, keepdims=True) + 1e-12)
            corner = jnp.any(near_w & (jnp.sum(n_pair * n_mean[:, None, :], -1) < math.cos(math.radians(30.0))), axis=1)
            row_any = lambda v: table.over_row(v.astype(jnp.int32)) > 0  # noqa: E731
            tip_inside = (row_any(corner) & ~inside & ~row_any(~jnp.all(~near_w | (behind_all > 0), axis=1))
                          & row_any(jnp.any(near_w, axis=1)))
            least = jnp.where(near_w, behind_all, jnp.inf)
            k_tip = jnp.argmin(least, axis=1)
            tip_piece = jnp.take_along_axis(least, k_tip[:, None], 1)[:, 0]
            depth_tip = table.over_row(tip_piece, "min")
            win = jnp.where(tip_inside, table.first_of_row(tip_piece == depth_tip), win)
            k_in = jnp.where(tip_inside, k_tip, k_in)
            depth_in = jnp.where(tip_inside, depth_tip, depth_in)
            inside = (inside | tip_inside) & win  # on the one piece that moves the row
            depth_in = jnp.where(inside, depth_in, 0.0)  # no -inf in the branch not taken
            n_in = jnp.take_along_axis(n_pair, k_in[:, None, None], 1)[:, 0]
            uw1_in = ops.gather(uw1, jnp.take_along_axis(table.idx, k_in[:, None], 1)[:, 0])
            u_rel_n = jnp.sum((u_new - uw1_in) * n_in, -1)
            if enabled:
                x_all = x_all + table.to_rows(depth_in[:, None] * n_in)
                u_all = u_all + table.to_rows(jnp.where((inside & (u_rel_n < 0))[:, None], -(u_rel_n[:, None] * n_in), 0.0))
            return x_all, u_all, table.to_rows(inside.astype(jnp.int32)) > 0, table.to_rows(depth_in)

        x_new, u_new, inside, pen = plane_guard(x_new, u_new, table.real)  # pen: before the wall guard
        if not enabled:
            return x_new, u_new, inside, pen
        x_new, u_new, inside, pen = self._curved(x_new, u_new, inside, pen)
        # Each pass puts a particle back through one plane, the one it is deepest behind; in a concave
        # corner it can be behind two (three at a 3-D vertex) and stayed behind the shallower one (the
        # 3-D bunny run: 10 um inside the tank at a vertical edge). And the curved push may go into a
        # flat solid: in the crease between the bunny's overhanging base and the floor its outward
        # normal points down, and a particle 1.9 mm from the bunny was pushed 1.4 mm into the floor
        # (3-D drop, t = 0.41 s). So the flat solids' planes are applied dim - 1 times more.
        flat_j = table.real & ~table.at_walls(geom.curved_resting)
        for _ in range(geom.dim - 1):
            x_new, u_new, inside_k, _ = plane_guard(x_new, u_new, flat_j)
            inside = inside | inside_k
        return x_new, u_new, inside, pen

    def _curved(self, x_new, u_new, inside, pen):
        """Curved solids at rest: the cells and planes of the wall particles follow the surface only to
        within a spacing's curvature (the 3-D bunny at dx 20 mm, still water: particles 0.7 and 1.3 mm
        inside it after 0.6 s). Their interpolated exact distance (grid dx/4) puts a particle found
        closer than 0.1 dx to the surface, or inside, back out to 0.1 dx along the distance's
        gradient. On a smooth convex surface the interpolation reads at most (dx/4)^2 / (4 R) high; at
        the bunny's creases and the cracks of its mesh (where the sign of the distance jumps) inside
        points read up to 2.8 mm (99.9 %) high at dx 20 mm."""
        margin = 0.1 * self.dx
        for grid in self.geom.curved_grids:
            phi_c, dphi, _ = sample_distance(grid, x_new)
            n_c = dphi / jnp.sqrt(jnp.sum(dphi**2, -1, keepdims=True) + 1e-12)
            bad = phi_c < margin
            x_new = jnp.where(bad[:, None], x_new + (margin - phi_c)[:, None] * n_c, x_new)
            un_c = jnp.sum(u_new * n_c, -1)
            u_new = jnp.where((bad & (un_c < 0))[:, None], u_new - un_c[:, None] * n_c, u_new)
            inside = inside | (phi_c < 0)
            pen = jnp.maximum(pen, jnp.where(phi_c < 0, -phi_c, 0.0))
        return x_new, u_new, inside, pen
