"""Solid geometry and wall particles (numpy, evaluated when a scene is built, never traced).

A *shape* answers ``distance(points) -> (phi, normal)``: the signed distance to the true surface
(phi < 0 inside the solid, > 0 in the fluid) and the unit surface normal at the closest surface point,
pointing from the solid into the fluid. Distances are exact (closest point on the surface), which is
what the virtual markers need: the marker of a wall particle at X with depth d = -phi lies at
X + s d n, s = 1 on the surface (MVMRG) and s = 2 at the mirror point (pseudo-Neumann).

Wall particles sit on a regular grid inside the solid (the grid need not conform to the surface:
"incompatible" walls), ``layers`` deep, enough for the kernel support of the largest h allowed.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from .validate import check_lattice


def _unit(v, eps=1e-300):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, eps)


class Shape:
    """Base class: subclasses implement ``distance``; ``dim`` is 2 or 3."""

    dim: int

    def distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Points inside the solid (phi < 0); shapes with a cheaper test override it."""
        return self.distance(points)[0] < 0


@dataclass(frozen=True)
class Tank(Shape):
    """Solid all around the open box [lo, hi] (the fluid may be anywhere inside it).

    Axis 1 (y) is vertical, up. The top is open: the fluid region extends upward without limit, and
    wall particles are generated only up to ``hi[1]`` (see ``bounds``); walls are ``thickness`` thick.
    """

    lo: tuple
    hi: tuple
    thickness: float

    @property
    def dim(self):
        return len(self.lo)

    def distance(self, points):
        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        hi_open = hi.copy()
        hi_open[1] = np.inf  # open top: the fluid region extends upward
        x = np.asarray(points, float)
        c = np.clip(x, lo, hi_open)
        outside = np.any(x != c, axis=-1)
        d_out = np.linalg.norm(c - x, axis=-1)
        n_out = _unit(c - x)
        # inside: nearest face
        dl = x - lo
        dh = hi_open - x
        dd = np.concatenate([dl, dh], axis=-1)
        k = np.argmin(dd, axis=-1)
        d_in = np.take_along_axis(dd, k[:, None], axis=-1)[:, 0]
        n_in = np.zeros_like(x)
        dim = x.shape[-1]
        axis = k % dim
        sign = np.where(k < dim, 1.0, -1.0)
        n_in[np.arange(len(x)), axis] = sign
        phi = np.where(outside, -d_out, d_in)
        normal = np.where(outside[:, None], n_out, n_in)
        return phi, normal

    def bounds(self):
        lo = np.asarray(self.lo, float) - self.thickness
        hi = np.asarray(self.hi, float) + self.thickness
        hi[1] = self.hi[1]
        return lo, hi


def _segment_closest(points, a, b):
    """Closest points on segments a->b (m segments) for each point: returns (n, m, dim)."""
    ab = b - a  # (m, d)
    ap = points[:, None, :] - a[None]  # (n, m, d)
    t = np.clip(np.sum(ap * ab[None], -1) / np.maximum(np.sum(ab * ab, -1), 1e-300)[None], 0.0, 1.0)
    return a[None] + t[..., None] * ab[None]


@dataclass(frozen=True)
class Polygon(Shape):
    """2-D polygon (vertices counter-clockwise or not). ``solid_inside`` says which side is solid.

    With ``solid_inside=False`` the polygon is a container: fluid inside, solid outside it within
    ``thickness``. Edges listed in ``open_edges`` (index i: vertex i to i+1) are not walls (an open top).
    """

    vertices: tuple
    solid_inside: bool = True
    thickness: float = 0.0
    open_edges: tuple = ()

    dim = 2

    def _inside(self, x):
        v = np.asarray(self.vertices, float)
        w = np.roll(v, -1, axis=0)
        # winding number by crossings
        y = x[:, 1][:, None]
        cond = (v[None, :, 1] <= y) != (w[None, :, 1] <= y)
        xint = v[None, :, 0] + (y - v[None, :, 1]) * (w[None, :, 0] - v[None, :, 0]) / np.where(
            w[None, :, 1] - v[None, :, 1] == 0, 1e-300, w[None, :, 1] - v[None, :, 1]
        )
        crossings = np.sum(cond & (x[:, 0][:, None] < xint), axis=1)
        return crossings % 2 == 1

    def distance(self, points):
        x = np.asarray(points, float)
        v = np.asarray(self.vertices, float)
        w = np.roll(v, -1, axis=0)
        keep = np.array([i not in self.open_edges for i in range(len(v))])
        cp = _segment_closest(x, v[keep], w[keep])
        d = np.linalg.norm(cp - x[:, None, :], axis=-1)
        k = np.argmin(d, axis=1)
        dist = d[np.arange(len(x)), k]
        closest = cp[np.arange(len(x)), k]
        inside = self._inside(x)
        in_solid = inside if self.solid_inside else ~inside
        if self.open_edges and not self.solid_inside:
            # outside the container but beyond an opening (above an open top) is not solid: keep only
            # points on the outer side of their nearest wall edge
            area2 = np.sum(v[:, 0] * w[:, 1] - w[:, 0] * v[:, 1])
            e = (w[keep] - v[keep])[k]
            n_out = _unit(np.stack([e[:, 1], -e[:, 0]], -1)) * (1.0 if area2 > 0 else -1.0)
            in_solid &= np.sum((x - closest) * n_out, -1) >= 0
        phi = np.where(in_solid, -dist, dist)
        # normal from the solid towards the fluid
        to_pt = _unit(x - closest)
        normal = np.where(in_solid[:, None], -to_pt, to_pt)
        # points exactly on the surface: use the edge normal
        on = dist < 1e-12
        if np.any(on):
            e = (w[keep] - v[keep])[k[on]]
            en = _unit(np.stack([e[:, 1], -e[:, 0]], -1))  # right-hand normal
            # orient towards fluid: test a small step
            probe = x[on] + 1e-9 * en
            pin = self._inside(probe)
            fluid = ~pin if self.solid_inside else pin
            normal[on] = np.where(fluid[:, None], en, -en)
        return phi, normal

    def bounds(self):
        v = np.asarray(self.vertices, float)
        return v.min(0) - self.thickness, v.max(0) + self.thickness


@dataclass(frozen=True)
class HalfSpace(Shape):
    """Solid on the side of the plane opposite to ``normal``: phi = (x - point) . normal."""

    point: tuple
    normal: tuple

    @property
    def dim(self):
        return len(self.point)

    def distance(self, points):
        n = np.asarray(self.normal, float)
        n = n / np.linalg.norm(n)
        phi = (np.asarray(points, float) - np.asarray(self.point, float)) @ n
        return phi, np.broadcast_to(n, np.shape(points)).copy()

    def bounds(self):
        return None


@dataclass(frozen=True)
class Box(Shape):
    """A solid box [lo, hi] (a gate, a step, a plate)."""

    lo: tuple
    hi: tuple

    @property
    def dim(self):
        return len(self.lo)

    def distance(self, points):
        lo, hi = np.asarray(self.lo, float), np.asarray(self.hi, float)
        x = np.asarray(points, float)
        c = np.clip(x, lo, hi)
        outside = np.any(x != c, axis=-1)
        d_out = np.linalg.norm(x - c, axis=-1)
        n_out = _unit(x - c)
        dd = np.concatenate([x - lo, hi - x], axis=-1)
        k = np.argmin(dd, axis=-1)
        d_in = np.take_along_axis(dd, k[:, None], axis=-1)[:, 0]
        dim = x.shape[-1]
        n_in = np.zeros_like(x)
        n_in[np.arange(len(x)), k % dim] = np.where(k < dim, -1.0, 1.0)
        return np.where(outside, d_out, -d_in), np.where(outside[:, None], n_out, n_in)

    def bounds(self):
        return np.asarray(self.lo, float), np.asarray(self.hi, float)


@dataclass(frozen=True)
class Sphere(Shape):
    """A solid disc (2-D) or ball (3-D)."""

    center: tuple
    radius: float

    @property
    def dim(self):
        return len(self.center)

    def distance(self, points):
        v = np.asarray(points, float) - np.asarray(self.center, float)
        r = np.linalg.norm(v, axis=-1)
        return r - self.radius, _unit(v)

    def bounds(self):
        c = np.asarray(self.center, float)
        return c - self.radius, c + self.radius


class WallParticles(NamedTuple):
    """Wall particles at rest (t = 0): positions, depth d below the true surface, surface normal n,
    the index of the body each belongs to, and the volume of solid each one stands for."""

    x: np.ndarray  # (n, dim)
    depth: np.ndarray  # (n,)
    normal: np.ndarray  # (n, dim)
    body: np.ndarray  # (n,) int
    volume: np.ndarray  # (n,) m^dim
    # the volume split between the depth bands [k dx, (k + 1) dx] below the particle's surface plane,
    # k = layer0 + 0, 1, 2 (``solid_volumes``); sums to ``volume``
    layer_volume: np.ndarray | None = None  # (n, 3) m^dim
    layer0: np.ndarray | None = None  # (n,) int


def lattice(lo, hi, dx, origin=None):
    """Points origin + (k + 1/2) dx of the regular grid that lie in the box [lo, hi]."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    origin = np.zeros_like(lo) if origin is None else np.asarray(origin, float)
    ks = []
    for a in range(len(lo)):
        k0 = np.ceil((lo[a] - origin[a]) / dx - 0.5 - 1e-9)
        k1 = np.floor((hi[a] - origin[a]) / dx - 0.5 + 1e-9)
        ks.append((k0, k1))
    check_lattice(float(np.prod([max(k1 - k0 + 1, 0.0) for k0, k1 in ks])), len(lo), dx)  # before numpy allocates it
    axes = [origin[a] + (np.arange(k0, k1 + 1) + 0.5) * dx for a, (k0, k1) in enumerate(ks)]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=-1)


def wall_particles(shapes: Sequence[Shape], dx: float, layers: int, lo, hi, grid_origin=None) -> WallParticles:
    """Grid points inside any solid, at most ``layers * dx`` below its surface.

    A grid point inside several solids belongs to the one whose surface is nearest. ``lo, hi`` bound
    the region searched (it should cover the solids' walls near the fluid).
    """
    pts = lattice(lo, hi, dx, grid_origin)
    best_phi = np.full(len(pts), np.inf)
    best_n = np.zeros_like(pts)
    best_b = np.full(len(pts), -1)
    phi_min = np.full(len(pts), np.inf)
    depth_max = layers * dx
    for b, s in enumerate(shapes):
        phi, n = s.distance(pts)
        phi_min = np.minimum(phi_min, phi)
        take = (phi < 0) & (-phi < np.abs(best_phi))
        best_phi = np.where(take, phi, best_phi)
        best_n = np.where(take[:, None], n, best_n)
        best_b = np.where(take, b, best_b)
    keep = (best_b >= 0) & (-best_phi <= depth_max + 1e-9)
    depth, normal = -best_phi[keep], best_n[keep]
    vol, layers, layer0 = solid_volumes(shapes, pts, phi_min, keep, dx, depth, normal)
    return WallParticles(pts[keep], depth, normal, best_b[keep].astype(np.int32), vol, layers, layer0)


def _tangents(n):
    """dim - 1 unit vectors orthogonal to each normal (n, dim)."""
    if n.shape[1] == 2:
        return [np.stack([-n[:, 1], n[:, 0]], -1)]
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = _unit(np.cross(n, a))
    return [t1, np.cross(n, t1)]


def on_faces(shapes: Sequence[Shape], walls: WallParticles, dx: float, probe: float = 0.1):
    """The wall particles whose closest surface point lies on a face, not on a convex edge or corner
    of the solid (there the closest point stays put when the particle moves ``probe * dx`` sideways)."""
    x, depth, n = (np.asarray(a, float) for a in (walls.x, walls.depth, walls.normal))
    s = x + depth[:, None] * n
    face = np.ones(len(x), bool)
    eps = probe * dx
    for b, shape in enumerate(shapes):
        sel = np.nonzero(walls.body == b)[0]
        if len(sel) == 0:
            continue
        for t in _tangents(n[sel]):
            moves = np.zeros(len(sel), bool)
            for sign in (1.0, -1.0):  # either way: a particle at the border of an edge's region is on the face
                q = x[sel] + sign * eps * t
                phi, nq = shape.distance(q)
                moves |= np.linalg.norm(q - phi[:, None] * nq - s[sel], axis=-1) > 0.5 * eps
            face[sel] &= moves
    return face


def conforming_depths(depth, dx):
    """(k + 1/2) dx for depths in (k dx, (k + 1) dx], k >= 0: the layers of a wall lattice whose
    surface lies half a spacing above its first layer (the grid-conforming wall)."""
    k = np.maximum(np.ceil(np.asarray(depth, float) / dx - 1e-6) - 1.0, 0.0)
    return (k + 0.5) * dx


def _corner_shifts(walls: WallParticles, face, dx):
    """For the particles off the faces (at a convex edge or corner of the solid): the move that puts
    each on the conforming layer of every face it lies behind, from the planes of the face particles
    of its body within 2.5 dx (normals more than 10 degrees apart), least-norm (n,dim) (0 where fewer
    than two faces were found)."""
    from scipy.spatial import cKDTree

    x, depth, n = (np.asarray(a, float) for a in (walls.x, walls.depth, walls.normal))
    shifts = np.zeros_like(x)
    corner = np.nonzero(~face)[0]
    fid = np.nonzero(face)[0]
    if len(corner) == 0 or len(fid) == 0:
        return shifts, np.zeros(len(x), bool)
    tree = cKDTree(x[fid])
    done = np.zeros(len(x), bool)
    surf = x + depth[:, None] * n
    for i, near in zip(corner, tree.query_ball_point(x[corner], 3.5 * dx)):
        planes = []
        for j in fid[near]:
            if walls.body[j] != walls.body[i]:
                continue
            d = float((surf[j] - x[i]) @ n[j])  # depth of particle i behind face j's plane
            if d <= 0 or any(float(p[0] @ n[j]) > np.cos(np.radians(10)) for p in planes):
                continue
            planes.append((n[j], d))
        if len(planes) < 2:
            continue
        N = np.stack([p[0] for p in planes[:x.shape[1]]])
        delta = np.array([p[1] for p in planes[:x.shape[1]]])
        delta = delta - conforming_depths(delta, dx)
        shifts[i] = N.T @ np.linalg.solve(N @ N.T, delta)
        done[i] = True
    return shifts, done


def _face_shifts(walls: WallParticles, face, dx, reach=3.5, spread=0.05):
    """The move along its plane that puts a plane face's particles on the layers of its neighbouring
    faces too: a conforming lattice lines every face of a box at (k + 1/2) dx from each of its
    neighbours, while the wall grid off the surface lines them at some other fraction of dx, and at an
    edge of the box that left the face's first row 0.3 dx too close to the neighbour's (3-D offset tank:
    rho/rho_lat 1.04 at one edge, 0.93 at the other). One move for the whole face (faces: the face
    particles grouped by body, normal and plane), from each neighbouring face whose particles lie
    within ``reach`` dx: the median of (snapped - actual) distance to its plane, taken only where it is
    the same for all (spread below ``spread`` dx: faces aligned with the grid; a slope beside a floor
    gives none). (n, dim) moves, zero off the faces."""
    from scipy.spatial import cKDTree

    x, depth, n = (np.asarray(a, float) for a in (walls.x, walls.depth, walls.normal))
    out = np.zeros_like(x)
    fid = np.nonzero(face)[0]
    if len(fid) == 0:
        return out
    surf = x + depth[:, None] * n
    key = np.c_[walls.body[fid], np.round(n[fid], 3), np.round(np.sum(n[fid] * surf[fid], 1) / (1e-3 * dx))]
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.ravel()
    members = [fid[group == g] for g in range(group.max() + 1)]
    planes = [(n[m[0]], surf[m[0]]) for m in members]
    trees = [cKDTree(x[m]) for m in members]
    for g, m in enumerate(members):
        if len(m) < 8:  # a curved surface: every particle its own plane
            continue
        n_p = planes[g][0]
        move, used = np.zeros(x.shape[1]), []
        for q, mq in enumerate(members):
            n_q, s_q = planes[q]
            if q == g or len(mq) < 8 or abs(n_q @ n_p) > 0.99 or any(abs(n_q @ u) > 0.99 for u in used):
                continue
            close = trees[q].query(x[m], distance_upper_bound=reach * dx)[0] < np.inf
            if not close.any():
                continue
            e = (x[m][close] - s_q) @ n_q  # in front of the neighbour's plane
            r = (np.maximum(np.round(e / dx - 0.5), 0.0) + 0.5) * dx - e
            if np.ptp(r) > spread * dx:
                continue
            t = n_q - (n_q @ n_p) * n_p  # along the face's own plane
            move += float(np.median(r)) * t / max(float(t @ n_q), 1e-12)
            used.append(n_q)
        out[m] = move
    return out


def wall_images(shapes: Sequence[Shape], walls: WallParticles, dx: float):
    """Where the wall's kernel mass sits for the sums that set the fluid's spacing (density, div r,
    the concentration gradient): (offsets (n, 3, dim) from each wall particle, volumes (n, 3)).


    A wall grid off the surface leaves a gap of up to a spacing between its first layer and the
    fluid. Each wall particle's solid is instead put on the layers a grid-conforming wall would have,
    depths (k + 1/2) dx below the surface for the band [k dx, (k + 1) dx] (``solid_volumes``), along
    its normal: a plane face at any offset or angle then reads as the conforming wall, and a grid-
    conforming one is unchanged. A particle whose closest surface point is a convex edge or corner of
    the solid (``on_faces`` False) has no one normal; it moves whole onto the conforming layer of each
    face it lies behind (``_corner_shifts``), or stays where it is where fewer than two are near."""
    depth, n = np.asarray(walls.depth, float), np.asarray(walls.normal, float)
    m = len(depth)
    offsets = np.zeros((m, 3, n.shape[1]))
    volumes = np.zeros((m, 3))
    volumes[:, 0] = walls.volume
    if walls.layer_volume is None or m == 0:
        return offsets, volumes
    face = on_faces(shapes, walls, dx)
    corner_shift, corner = _corner_shifts(walls, face, dx)
    k = walls.layer0[:, None] + np.arange(3)[None]
    shift = depth[:, None] - (k + 0.5) * dx
    offsets[face] = shift[face][..., None] * n[face][:, None, :] + _face_shifts(walls, face, dx)[face][:, None, :]
    volumes[face] = walls.layer_volume[face]
    offsets[corner, 0] = corner_shift[corner]
    return offsets, volumes


def thin_solid_spots(shapes: Sequence[Shape], walls: WallParticles, dx: float, needed: float, domain,
                     samples: int = 16):
    """Where a solid is thinner than ``needed`` (m) behind its surface: the first-layer wall particles
    (depth <= dx) whose surface point, moved ``needed`` into the solid along -n, comes out into fluid
    region inside ``domain`` (lo, hi): fluid on the other side lies within the kernel support there.
    Returns (wall particle indices, local thickness (m): where the march along -n leaves the solid)."""
    first = np.nonzero(walls.depth <= dx * (1 + 1e-9))[0]
    if len(first) == 0:
        return first, np.zeros(0)
    n = walls.normal[first]
    s = walls.x[first] + walls.depth[first, None] * n
    q = s - needed * n
    lo, hi = (np.asarray(v, float) for v in domain)
    in_domain = np.all((q >= lo - 1e-9) & (q <= hi + 1e-9), axis=1)
    thin = in_domain & (fluid_clearance(shapes, q) > 1e-9)
    ids = first[thin]
    if len(ids) == 0:
        return ids, np.zeros(0)
    t = np.linspace(0.0, needed, samples + 1)[1:]
    pts = s[thin][:, None, :] - t[None, :, None] * n[thin][:, None, :]
    out = fluid_clearance(shapes, pts.reshape(-1, pts.shape[-1])).reshape(len(ids), samples) > 1e-9
    return ids, t[np.argmax(out, axis=1)]


def _in_solid(shapes, pts):
    inside = np.zeros(len(pts), bool)
    for s in shapes:
        inside |= s.inside(pts)
    return inside


def solid_volumes(shapes, pts, phi, keep, dx, depth, normal, sub=None):
    """Volume of solid each wall particle stands for, so that kernel sums over wall particles see the
    true surface, not the grid's staircase; and how that volume splits between the depth bands below
    the particle's surface plane. Returns (volume (n,), layer volumes (n, 3), layer0 (n,)).

    Each grid cell's solid fraction f is measured by 2^sub samples (128 in 2-D, 256 in 3-D). A wall particle keeps the solid
    part of its own cell (f dx^dim: < dx^dim when the surface cuts its cell); the solid part of a cell
    whose centre lies in the fluid goes to the nearest wall particles. On a plane the surface passes at
    depth d of the top layer: the top layer then stands for a slab of thickness d + dx/2 (0.5..1.5 dx),
    exactly the solid between the surface and the next layer. (Each sample of such a cell goes to its
    own nearest wall particle.)

    The layers: each solid sample's depth below the particle's surface plane (depth + (x_w - s) . n)
    falls in a band [k dx, (k + 1) dx]; the cells tile the solid, so along a plane face every band
    receives exactly dx of solid per unit area whatever the face's angle to the grid
    (``wall_images`` puts a wall's kernel mass on those bands).
    """
    from scipy.stats import qmc

    dim = pts.shape[1]
    xw = pts[keep]
    n_w = len(xw)
    # a scrambled Sobol net (fixed seed): a regular sub-grid's rows line up with a 45-degree slope and
    # binned the solid by depth 2 % off; the net is stratified in every direction
    offs = (qmc.Sobol(dim, scramble=True, seed=0).random_base2(sub or (7 if dim == 2 else 8)) - 0.5) * dx
    dv = dx**dim / len(offs)
    layer0 = np.maximum(np.ceil(depth / dx - 1e-6) - 2, 0).astype(np.int32)
    layers = np.zeros((n_w, 3))

    def deposit(w, samples, solid):
        """Add the solid samples (m, S, dim) (mask (m, S)) to wall particles w's bands."""
        dep = depth[w][:, None] + np.einsum("msd,md->ms", xw[w][:, None, :] - samples, normal[w])
        k = np.clip(np.floor(dep / dx).astype(int) - layer0[w][:, None], 0, 2)
        for j in range(3):
            np.add.at(layers[:, j], w, np.sum(solid & (k == j), axis=1) * dv)

    near = np.abs(phi) < 0.5 * np.sqrt(dim) * dx + 1e-12  # cells the surface may cut
    cand = np.nonzero(near & (keep | (phi >= 0)))[0]
    wall_index = -np.ones(len(pts), int)
    wall_index[np.nonzero(keep)[0]] = np.arange(n_w)
    inside = np.zeros((len(cand), len(offs)), bool)
    for start in range(0, len(cand), 4096):
        c = cand[start:start + 4096]
        inside[start:start + 4096] = _in_solid(shapes, (pts[c][:, None, :] + offs[None]).reshape(-1, dim)).reshape(len(c), -1)
    cut = np.zeros(n_w, bool)
    own = wall_index[cand] >= 0
    cut[wall_index[cand[own]]] = True
    full = np.nonzero(~cut)[0]  # cells wholly inside the solid
    for start in range(0, len(full), 4096):
        w = full[start:start + 4096]
        deposit(w, xw[w][:, None, :] + offs[None], np.ones((len(w), len(offs)), bool))
    w = wall_index[cand[own]]
    deposit(w, xw[w][:, None, :] + offs[None], inside[own])
    # the solid part of a cell whose centre lies in the fluid: each sample to its nearest wall
    # particle (in a corner the cell's solid is L-shaped, and each arm belongs to its own face)
    give = np.nonzero((~own) & inside.any(1))[0]
    if len(give):
        from scipy.spatial import cKDTree

        samples = (pts[cand[give]][:, None, :] + offs[None]).reshape(-1, dim)[inside[give].reshape(-1)]
        nearest = cKDTree(xw).query(samples)[1]
        deposit(nearest, samples[:, None, :], np.ones((len(samples), 1), bool))
    return layers.sum(1), layers, layer0


def fluid_clearance(shapes: Sequence[Shape], points) -> np.ndarray:
    """min over solids of the signed distance (negative: the point is inside a solid)."""
    pts = np.asarray(points, float)
    out = np.full(len(pts), np.inf)
    for s in shapes:
        out = np.minimum(out, s.distance(pts)[0])
    return out


# A particle counts as inside a solid when it lies more than this behind the surface: the wall guard
# puts a particle exactly on the surface, and in float32 a coordinate of 1.61 m rounds to 1.6100000143,
# 1.4e-8 m behind a wall at 1.61 (no physical penetration).
INSIDE_TOLERANCE = 1e-6  # m


def body_clearance(bodies, points, t: float = 0.0) -> np.ndarray:
    """Signed distance of each point to the nearest of ``bodies`` (``jisph.scene.Body``), each moved by
    its motion to time ``t`` (negative: inside that solid). A ``Tank``'s walls end at its top
    ``hi[1]``: spray thrown over a wall is above it, not inside it (``Tank.distance`` extends the walls
    upward, which is what building wall particles and filling water need)."""
    pts = np.asarray(points, float)
    out = np.full(len(pts), np.inf)
    for b in bodies:
        off = np.zeros(pts.shape[-1]) if b.motion is None else np.asarray(b.motion(t)[0], float)
        q = pts - off[None]
        phi = b.shape.distance(q)[0]
        if isinstance(b.shape, Tank):
            phi = np.where(q[:, 1] > b.shape.hi[1], np.inf, phi)
        out = np.minimum(out, phi)
    return out


def over_the_walls(bodies, points) -> int:
    """Points above a ``Tank``'s top and outside its walls' span (thrown over a wall)."""
    pts = np.asarray(points, float)
    over = np.zeros(len(pts), bool)
    for b in bodies:
        if isinstance(b.shape, Tank):
            lo, hi = np.asarray(b.shape.lo, float), np.asarray(b.shape.hi, float)
            beside = np.delete((pts < lo) | (pts > hi), 1, axis=-1)  # outside the span in x (and z)
            over |= (pts[:, 1] > hi[1]) & np.any(beside, axis=-1)
    return int(over.sum())


def inside_count(clearance) -> tuple[int, float]:
    """(particles inside a solid, deepest of them in m) from signed distances (``body_clearance``),
    with ``INSIDE_TOLERANCE``."""
    c = np.asarray(clearance, float)
    inside = c < -INSIDE_TOLERANCE
    return int(inside.sum()), float(-c[inside].min()) if inside.any() else 0.0


class DistanceGrid(NamedTuple):
    """The signed distance of one solid sampled on a regular grid (``values[i, j(, k)]`` at
    ``origin + (i, j(, k)) * spacing``), for the wall guard of curved solids (``sample_distance``)."""

    origin: np.ndarray  # (dim,) m
    spacing: float  # m
    values: np.ndarray  # (n_0, ..., n_dim-1) m, < 0 inside


def distance_grid(shape: Shape, spacing: float, margin: float) -> DistanceGrid:
    """``shape``'s exact signed distance on a grid over its bounding box grown by ``margin``."""
    lo, hi = (np.asarray(v, float) for v in shape.bounds())
    lo, hi = lo - margin, hi + margin
    n = np.maximum(2, np.ceil((hi - lo) / spacing).astype(int) + 1)
    axes = [lo[a] + spacing * np.arange(n[a]) for a in range(len(lo))]
    pts = np.stack([m.ravel() for m in np.meshgrid(*axes, indexing="ij")], -1)
    phi = shape.distance(pts)[0].reshape(tuple(n))
    return DistanceGrid(lo, float(spacing), phi)


def sample_distance(grid: DistanceGrid, x):
    """Multilinear interpolation of a ``DistanceGrid`` at points x (n, dim) (jax): (phi, gradient,
    inside_grid). Outside the grid phi reads 1e3 m (finite, so that derivatives through a
    ``where`` on it stay finite)."""
    import itertools

    import jax.numpy as jnp

    dim = x.shape[-1]
    n = np.asarray(grid.values.shape)
    vals = jnp.asarray(grid.values, x.dtype).reshape(-1)
    rel = (x - jnp.asarray(grid.origin, x.dtype)) / grid.spacing
    in_grid = jnp.all((rel >= 0) & (rel <= n - 1), axis=-1)
    i0 = jnp.clip(jnp.floor(rel), 0, n - 2).astype(jnp.int32)
    f = jnp.clip(rel - i0, 0.0, 1.0)
    strides = np.r_[np.cumprod(n[::-1])[::-1][1:], 1]  # row-major strides
    phi = jnp.zeros(x.shape[:-1], x.dtype)
    grad = jnp.zeros_like(x)
    for c in itertools.product((0, 1), repeat=dim):
        c = np.asarray(c)
        idx = jnp.sum((i0 + c) * strides, axis=-1)
        v = vals[idx]
        w_ax = jnp.where(c == 1, f, 1.0 - f)  # (n, dim)
        phi = phi + v * jnp.prod(w_ax, axis=-1)
        for a in range(dim):
            others = jnp.prod(jnp.where(np.arange(dim) == a, 1.0, w_ax), axis=-1)
            grad = grad.at[..., a].add(v * others * (1.0 if c[a] else -1.0) / grid.spacing)
    return jnp.where(in_grid, phi, 1e3), jnp.where(in_grid[..., None], grad, 0.0), in_grid
