"""Triangle meshes as solids (3-D): loading, checking and repair, exact signed distance.

``load_mesh(path, scale=1, translate=0, rotate=None)`` reads PLY, STL or OBJ (trimesh), repairs what can
be repaired (duplicate and degenerate faces, unreferenced and duplicate vertices, inconsistent
winding, small holes) and returns a ``MeshSolid``, a ``jisph.geometry.Shape``:

* inside/outside by the generalised winding number w(x) = sum over faces of the solid angle / 4 pi
  (Jacobson et al. 2013): 1 inside and 0 outside a closed mesh, and still a clean 1/2 threshold for a
  mesh with holes (the shipped bunny's open base), so a mesh need not be watertight;
* distance to the closest point on the triangles (exact, brute force in blocks: meshes of a few
  thousand faces and wall layers of ~1e5 points take seconds), normal from the closest point towards
  the fluid (the face normal, oriented by w, where the point is on the surface).

What cannot be used raises ``MeshError`` naming the file and the problem: missing or unreadable
file, no faces, faces that are all degenerate, a mesh that encloses no volume (a flat sheet: no
point of its bounding box has w > 1/2), or a 2-D scene.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .geometry import Shape, _unit


class MeshError(ValueError):
    pass


def _closest_on_triangles(p, a, b, c, pairwise=False):
    """Closest points on triangles (a, b, c) (each (F, 3)) to points p (P, 3): returns (P, F, 3), or
    with ``pairwise`` (P = F) point i against triangle i only, (P, 1, 3). Ericson, Real-Time
    Collision Detection, 5.1.5 (vectorised)."""
    if pairwise:
        p, a, b, c = p[:, None, :], a[:, None, :], b[:, None, :], c[:, None, :]
        return _closest_core(p, a, b, c)
    return _closest_core(p[:, None, :], a[None], b[None], c[None])


def _closest_core(p, a, b, c, np=np):
    ab, ac = b - a, c - a
    ap = p - a
    d1, d2 = np.sum(ab * ap, -1), np.sum(ac * ap, -1)
    bp = p - b
    d3, d4 = np.sum(ab * bp, -1), np.sum(ac * bp, -1)
    cp = p - c
    d5, d6 = np.sum(ab * cp, -1), np.sum(ac * cp, -1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    A, B, C = np.broadcast_to(a, ap.shape), np.broadcast_to(b, ap.shape), np.broadcast_to(c, ap.shape)
    safe = lambda d: np.where(d == 0, 1.0, d)  # noqa: E731  (0/0 only where the branch is not taken)
    denom = va + vb + vc
    v = vb / safe(denom)
    w = vc / safe(denom)
    out = A + ab * v[..., None] + ac * w[..., None]  # interior of the face
    # edges
    t_ab = d1 / safe(d1 - d3)
    t_ac = d2 / safe(d2 - d6)
    t_bc = (d4 - d3) / safe((d4 - d3) + (d5 - d6))
    e_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    e_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    e_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    out = np.where(e_bc[..., None], B + (C - B) * t_bc[..., None], out)
    out = np.where(e_ac[..., None], A + ac * t_ac[..., None], out)
    out = np.where(e_ab[..., None], A + ab * t_ab[..., None], out)
    # vertices
    out = np.where(((d6 >= 0) & (d5 <= d6))[..., None], C, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[..., None], B, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[..., None], A, out)
    return out


def _closest_tri_sel(p, a, b, c):
    """As _closest_on_triangles with per-point candidate faces a, b, c of shape (P, K, 3)."""
    P, K, _ = a.shape
    out = _closest_on_triangles(np.repeat(p, K, axis=0), a.reshape(-1, 3), b.reshape(-1, 3), c.reshape(-1, 3),
                                pairwise=True)
    return out.reshape(P, K, 3)


def _winding_block(p, tri):
    import jax.numpy as jnp

    r = tri[None] - p[:, None, None, :]  # (P, F, 3, 3)
    n = jnp.sqrt(jnp.sum(r * r, -1))
    a, b, c = r[..., 0, :], r[..., 1, :], r[..., 2, :]
    la, lb, lc = n[..., 0], n[..., 1], n[..., 2]
    det = jnp.sum(a * jnp.cross(b, c), -1)
    den = la * lb * lc + jnp.sum(a * b, -1) * lc + jnp.sum(b * c, -1) * la + jnp.sum(c * a, -1) * lb
    return jnp.sum(2.0 * jnp.arctan2(det, den), -1) / (4.0 * jnp.pi)


def winding_number(points, vertices, faces, block=256):
    """Generalised winding number of each point (van Oosterom-Strackee solid angles; XLA on the
    default device, blocks of ``block`` points, float32: about 1e-6 of a turn)."""
    import jax
    import jax.numpy as jnp

    pts = np.asarray(points, np.float32)
    if len(pts) == 0:
        return np.zeros(0)
    n = len(pts)
    pad = (-n) % block
    pts = np.concatenate([pts, np.zeros((pad, 3), np.float32)]).reshape(-1, block, 3)
    tri = jnp.asarray(np.asarray(vertices, np.float32)[faces])
    f = jax.jit(lambda ps: jax.lax.map(lambda p: _winding_block(p, tri), ps))
    return np.asarray(f(jnp.asarray(pts))).reshape(-1)[:n].astype(float)


@dataclass(frozen=True, eq=False)
class MeshSolid(Shape):
    """A closed or nearly closed triangle mesh as a solid (the solid is inside: winding number > 1/2)."""

    vertices: np.ndarray  # (V, 3) m
    faces: np.ndarray  # (F, 3) int, consistently wound, outward
    name: str = "mesh"
    repairs: tuple = field(default=())  # what load_mesh repaired, one line each

    @property
    def dim(self):
        return 3

    def inside(self, points):
        x = np.asarray(points, float)
        lo, hi = self.bounds()
        out = np.zeros(len(x), bool)
        inbox = np.all((x >= lo) & (x <= hi), axis=1)
        out[inbox] = self.winding(x[inbox]) > 0.5
        return out

    def winding(self, points):
        return winding_number(np.asarray(points, float), self.vertices, self.faces)

    def closest(self, points, ks=(16, 128, 1024), block=65536):
        """(distance, closest point, face) for each point, exact. Candidates are the k faces with the
        nearest centroids; a point whose best distance is not provably below that of every other face
        (|x - k-th centroid| - the largest face radius) is retried with the next k, then against all."""
        from scipy.spatial import cKDTree

        x = np.asarray(points, float)
        tri = self.vertices[self.faces]
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        cen = tri.mean(1)
        rad = float(np.max(np.linalg.norm(tri - cen[:, None], axis=-1)))
        tree = cKDTree(cen)
        dist, cp, face = np.full(len(x), np.inf), np.empty_like(x), np.zeros(len(x), int)
        todo = np.arange(len(x))
        for k in ks + (len(cen),):
            k = min(k, len(cen))
            if len(todo) == 0:
                break
            if k == len(cen):
                dk, ik = np.full((len(todo), 1), np.inf), np.broadcast_to(np.arange(k), (len(todo), k))
            else:
                dk, ik = tree.query(x[todo], k=k)
                dk, ik = dk.reshape(len(todo), k), ik.reshape(len(todo), k)
            step = max(1, block // k)
            for s in range(0, len(todo), step):
                ids, sel = todo[s:s + step], ik[s:s + step]
                q = _closest_tri_sel(x[ids], a[sel], b[sel], c[sel])
                d2 = np.sum((q - x[ids, None, :]) ** 2, -1)
                j = np.argmin(d2, axis=1)
                r = np.arange(len(ids))
                dist[ids], cp[ids], face[ids] = np.sqrt(d2[r, j]), q[r, j], sel[r, j]
            todo = todo[dist[todo] > dk[:, -1] - rad]
        return dist, cp, face

    def distance(self, points):
        x = np.asarray(points, float)
        tri = self.vertices[self.faces]
        fn = _unit(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
        dist, cp, face = self.closest(x)
        inside = self.inside(x)  # outside the bounding box nothing is inside
        phi = np.where(inside, -dist, dist)
        to_cp = cp - x
        n = np.where(inside[:, None], to_cp, -to_cp)  # from the solid into the fluid
        on_surface = dist < 1e-9 * max(1.0, float(np.ptp(self.vertices)))
        n = np.where(on_surface[:, None], fn[face], n)
        return phi, _unit(n)

    def bounds(self):
        return self.vertices.min(0), self.vertices.max(0)


def load_mesh(path, scale=1.0, translate=(0.0, 0.0, 0.0), rotate=None, name=None) -> MeshSolid:
    """Read and repair a triangle mesh, then scale (a number, or one per axis) about the origin, rotate
    (a 3x3 matrix) and translate it. Raises ``MeshError`` naming the problem when it cannot be used."""
    import trimesh

    path = os.fspath(path)
    if os.path.isdir(path):
        raise MeshError(f"mesh file {path!r} is a folder, not a mesh file (PLY, STL, OBJ)")
    if not os.path.isfile(path):
        raise MeshError(f"mesh file {path!r} does not exist")
    try:
        m = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many kinds
        raise MeshError(f"mesh file {path!r} could not be read: {e}") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise MeshError(f"mesh file {path!r} holds no triangles")
    return solid_from_arrays(m.vertices, m.faces, scale, translate, rotate, name or os.path.basename(path), source=path)


def solid_from_arrays(vertices, faces, scale=1.0, translate=(0.0, 0.0, 0.0), rotate=None, name="mesh",
                      source="mesh") -> MeshSolid:
    """``MeshSolid`` from vertex and face arrays, with the repairs of ``load_mesh``."""
    import trimesh

    v = np.asarray(vertices, float)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"{source}: vertices must be (V, 3), got {v.shape} (meshes are 3-D solids)")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise MeshError(f"{source}: faces must be a non-empty (F, 3) array of vertex indices, got {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(f"{source}: face indices outside [0, {len(v)})")
    if not np.all(np.isfinite(v)):
        raise MeshError(f"{source}: vertices hold NaN or inf")
    m = trimesh.Trimesh(v, f, process=False)
    repairs = []
    n0v = len(m.vertices)
    m.merge_vertices()
    if len(m.vertices) < n0v:
        repairs.append(f"merged {n0v - len(m.vertices)} duplicate vertices")
    keep = m.unique_faces()
    if keep.sum() < len(m.faces):
        repairs.append(f"removed {len(m.faces) - int(keep.sum())} duplicate faces")
        m.update_faces(keep)
    keep = m.nondegenerate_faces()
    if keep.sum() < len(m.faces):
        repairs.append(f"removed {len(m.faces) - int(keep.sum())} degenerate faces")
        m.update_faces(keep)
    if len(m.faces) == 0:
        raise MeshError(f"{source}: every face is degenerate (zero area)")
    m.remove_unreferenced_vertices()
    if not m.is_winding_consistent:
        trimesh.repair.fix_winding(m)
        repairs.append("made the winding consistent" + ("" if m.is_winding_consistent else " (partly: non-manifold edges)"))
    if not m.is_watertight:
        n_before = len(m.faces)
        trimesh.repair.fill_holes(m)
        if len(m.faces) > n_before:
            repairs.append(f"filled holes with {len(m.faces) - n_before} faces")
        if not m.is_watertight:
            repairs.append("still open (holes left): inside/outside by the winding number, which tolerates them")
    with np.errstate(invalid="ignore", divide="ignore"):
        vol = float(m.volume)
    if vol < 0:  # inward normals
        m.invert()
        repairs.append("turned inward-facing faces outward")
    s = np.broadcast_to(np.asarray(scale, float), (3,))
    if not np.all(s > 0):
        raise MeshError(f"{source}: scale must be positive, got {scale}")
    v = np.asarray(m.vertices, float) * s
    if rotate is not None:
        R = np.asarray(rotate, float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise MeshError(f"{source}: rotate must be a 3x3 rotation matrix")
        v = v @ R.T
    v = v + np.asarray(translate, float)
    solid = MeshSolid(v, np.asarray(m.faces, int), name=name, repairs=tuple(repairs))
    lo, hi = solid.bounds()
    ext = hi - lo
    if ext.min() <= 1e-9 * ext.max():
        raise MeshError(f"{source}: the mesh encloses no volume (it is flat: extent {ext.tolist()})")
    probe = lo + (hi - lo) * np.stack(np.meshgrid(*[np.linspace(0.1, 0.9, 7)] * 3, indexing="ij"), -1).reshape(-1, 3)
    if not np.any(solid.winding(probe) > 0.5):
        raise MeshError(f"{source}: the mesh encloses no volume (no point of its bounding box is inside; an open "
                        "sheet or a surface with most of it missing)")
    return solid
