"""Wall-particle coverage of curved mesh solids in 3-D: does a fluid point near the surface see a
complete kernel support of fluid + wall?

    python experiments/wall_coverage.py                  # icosphere r = 0.05 m at dx 10 mm; the bunny at 20 mm (3 min)
    python experiments/wall_coverage.py --cases bunny_10mm  # the bunny at 10 mm
    python experiments/wall_coverage.py --cases sphere   # the icosphere only (seconds)

At probe points s = 0.5, 1 and 1.5 dx out from the surface along its normal (from the face
centroids), the wall's kernel sum, sum_w V_w W(probe - x_w) over the wall's images
(``jisph.geometry.wall_images``: what the density, div r and the concentration gradient read), is
compared with the exact integral of W over the solid: for the sphere a 1-D integral over the ball
(exact), for the bunny a quadrature of dx/6 points on its signed distance. From that difference the
same difference of a grid-conforming plane wall at the same s is subtracted: a conforming wall's
layers at (k + 1/2) dx are a midpoint rule whose own deficit the fluid's lattice makes up, so 0 means
"as complete as the wall of the conforming tank", and a hole in the wall reads negative. Units: the
whole kernel mass (1 = a full support; 0.01 = 1 % of the density). The raw wall particles (at their
grid points with their cells' solid volume) are reported beside the images. Probes within 2h of
another solid (the bunny's base on the floor) are left out. Writes results/wall_coverage/summary.md
and summary.json.
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
from scipy.spatial import cKDTree

import jisph
from jisph import geometry as G
from jisph.kernels import get_kernel
from jisph.mesh import MeshSolid

HERE = os.path.dirname(os.path.abspath(__file__))
DISTANCES = (0.5, 1.0, 1.5)


_KERNEL = get_kernel("wendland_c2", 3)


def wendland3(r, h):
    """The step's Wendland C2 kernel (jisph.kernels), as numpy."""
    return np.asarray(_KERNEL.w(np.asarray(r, np.float32), h), float)


def kernel_sum(probes, pts, vol, h):
    tree = cKDTree(pts)
    out = np.zeros(len(probes))
    for i, j in enumerate(tree.query_ball_point(probes, 2.0 * h)):
        if j:
            out[i] = np.sum(wendland3(np.linalg.norm(pts[j] - probes[i], axis=1), h) * vol[j])
    return out


def ball_integral(dist, radius, h, n=4000):
    """Exact integral of W over a ball of ``radius`` for probes at ``dist`` from its centre: the
    kernel's shells of radius rho about the probe, each weighted by the part of its area in the ball."""
    rho = (np.arange(n) + 0.5) * (2.0 * h / n)
    d = np.asarray(dist, float)[:, None]
    cos0 = np.clip((d**2 + rho[None] ** 2 - radius**2) / (2.0 * d * rho[None]), -1.0, 1.0)
    return np.sum(wendland3(rho, h)[None] * 2.0 * np.pi * rho[None] ** 2 * (1.0 - cos0), 1) * (2.0 * h / n)


def sdf_integral(shape, probes, h, dx):
    """The integral of W over ``shape`` about each probe, by a dx/6 quadrature on its signed distance
    (exact distances on a dx/4 grid, interpolated), the stencil shifted at random per probe."""
    import jax.numpy as jnp

    grid = G.distance_grid(shape, dx / 4, 2.5 * h)
    q = dx / 6
    ax = np.arange(-2.0 * h, 2.0 * h + q / 2, q)
    st = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(0)
    out = np.empty(len(probes))
    for i, p in enumerate(probes):
        s = st + rng.uniform(-q / 2, q / 2, 3)
        w = wendland3(np.linalg.norm(s, axis=1), h) * q**3
        use = w > 0
        phi = np.asarray(G.sample_distance(grid, jnp.asarray(p + s[use]))[0])
        out[i] = np.sum(w[use] * (phi < 0))
    return out


def plane_deficit(s, h, dx, layers, n=4000):
    """(sum over a conforming plane wall's layers) - (exact half-space integral) at s dx above it,
    averaged over the probe's position across the lattice."""
    z = (np.arange(n) + 0.5) * (2.0 * h / n)
    r = (np.arange(n) + 0.5) * (2.0 * h / n)
    area = np.array([np.sum(wendland3(np.sqrt(r**2 + zz**2), h) * 2.0 * np.pi * r) * (2.0 * h / n) for zz in z])
    exact = np.sum(area[z > s * dx]) * (2.0 * h / n)
    i = np.arange(-4, 5) * dx
    sums = []
    for a, b in ((0.0, 0.0), (0.5, 0.5), (0.25, 0.0), (0.3, 0.1)):
        X, Y, K = np.meshgrid(i + a * dx, i + b * dx, np.arange(layers), indexing="ij")
        pts = np.stack([X.ravel(), Y.ravel(), -(K.ravel() + 0.5) * dx - s * dx], -1)
        sums.append(np.sum(wendland3(np.linalg.norm(pts, axis=1), h)) * dx**3)
    return float(np.mean(sums)) - exact


def surface_probes(shape: MeshSolid, s, dx, count, seed=0):
    """Points s dx out from the surface along its normal, from ``count`` face centroids."""
    tri = shape.vertices[shape.faces]
    cen = tri.mean(1)
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.linalg.norm(fn, axis=1)[:, None]
    pick = np.random.default_rng(seed).choice(len(cen), min(count, len(cen)), replace=False)
    p = cen[pick] + s * dx * fn[pick]
    dist, cp, _ = shape.closest(p)
    return cp + (p - cp) / np.maximum(dist, 1e-12)[:, None] * s * dx


def coverage(scene, body: str, h_over_dx=1.3, h_max=1.4, count=300, exact="sdf"):
    """Coverage errors of ``body``'s wall (images and raw) at DISTANCES: dict s -> arrays."""
    dx = float(scene.dx)
    h = h_over_dx * dx
    layers = jisph.Config().updated({"h_over_dx_max": h_max}).wall_layers()
    lo = np.asarray(scene.domain[0], float) - (layers + 1) * dx
    hi = np.asarray(scene.domain[1], float) + (layers + 1) * dx
    t0 = time.perf_counter()
    walls = G.wall_particles(scene.shapes, dx, layers, lo, hi, scene.grid_origin)
    offset, volume = G.wall_images(scene.shapes, walls, dx)
    b = next(i for i, s in enumerate(scene.shapes) if getattr(s, "name", None) == body)
    shape = scene.shapes[b]
    mine = walls.body == b
    img_x = (walls.x[mine][:, None, :] + offset[mine]).reshape(-1, 3)
    img_v = volume[mine].reshape(-1)
    out = dict(body=body, dx=dx, wall_particles=int(mine.sum()), layers=layers, setup_s=time.perf_counter() - t0)
    for s in DISTANCES:
        p = surface_probes(shape, s, dx, count)
        others = [o for i, o in enumerate(scene.shapes) if i != b]
        if others:
            clear = np.min(np.stack([o.distance(p)[0] for o in others]), 0) > 2.0 * h + dx
            p = p[clear]
        if exact == "ball":
            centre = shape.vertices.mean(0)
            radius = float((3.0 * abs(_mesh_volume(shape)) / (4.0 * np.pi)) ** (1.0 / 3.0))
            ref = ball_integral(np.linalg.norm(p - centre, axis=1), radius, h)
        else:
            ref = sdf_integral(shape, p, h, dx)
        base = plane_deficit(s, h, dx, layers)
        img = kernel_sum(p, img_x, img_v, h) - ref - base
        raw = kernel_sum(p, walls.x[mine], walls.volume[mine], h) - ref - base
        out[s] = dict(probes=len(p), solid_mass=float(np.mean(ref)), plane_deficit=base,
                      images=_stats(img), raw=_stats(raw))
    out["seconds"] = time.perf_counter() - t0
    return out


def _mesh_volume(shape: MeshSolid):
    tri = shape.vertices[shape.faces]
    return float(np.sum(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) / 6.0)


def _stats(e):
    return dict(mean=float(np.mean(e)), p1=float(np.percentile(e, 1)), p99=float(np.percentile(e, 99)),
                worst=float(e[np.argmax(np.abs(e))]), over_2pct=float(np.mean(np.abs(e) > 0.02)))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", default=["sphere", "bunny_20mm"],
                    choices=["sphere", "bunny_20mm", "bunny_10mm"])
    ap.add_argument("--probes", type=int, default=300, help="face centroids sampled per distance")
    ap.add_argument("--out", default=os.path.join(HERE, "..", "results", "wall_coverage"))
    a = ap.parse_args()
    rows = []
    for case in a.cases:
        if case == "sphere":
            scene = jisph.scenes.hydrostatic_tank(dx=0.01, dim=3, offset=0.3, width=0.2, sphere_radius=0.05)
            r = coverage(scene, "sphere", count=a.probes, exact="ball")
        else:
            scene = jisph.scenes.bunny_drop(dx=0.02 if case == "bunny_20mm" else 0.01, at_rest=True)
            body = next(s.name for s in scene.shapes if isinstance(s, MeshSolid))
            r = coverage(scene, body, count=a.probes)
        r["case"] = case
        rows.append(r)
        for s in DISTANCES:
            c = r[s]
            print(f"{case:11s} s = {s:.1f} dx ({c['probes']} probes, solid mass {c['solid_mass']:.3f}): images "
                  f"mean {c['images']['mean']:+.4f} p1 {c['images']['p1']:+.4f} p99 {c['images']['p99']:+.4f} "
                  f"|e|>0.02 {100 * c['images']['over_2pct']:.1f} %;  raw mean {c['raw']['mean']:+.4f} "
                  f"p1 {c['raw']['p1']:+.4f} p99 {c['raw']['p99']:+.4f} |e|>0.02 {100 * c['raw']['over_2pct']:.1f} %",
                  flush=True)
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "summary.json"), "w") as f:
        json.dump([{str(k): v for k, v in r.items()} for r in rows], f, indent=1)
    with open(os.path.join(a.out, "summary.md"), "w") as f:
        f.write("| case | wall particles | s (dx) | probes | solid's kernel mass | images: mean / p1 / p99 | "
                "images: share over 0.02 | raw: mean / p1 / p99 | raw: share over 0.02 |\n"
                "|---|---|---|---|---|---|---|---|---|\n")
        for r in rows:
            for s in DISTANCES:
                c = r[s]
                f.write(f"| {r['case']} | {r['wall_particles']} | {s:.1f} | {c['probes']} | {c['solid_mass']:.3f} | "
                        f"{c['images']['mean']:+.4f} / {c['images']['p1']:+.4f} / {c['images']['p99']:+.4f} | "
                        f"{100 * c['images']['over_2pct']:.1f} % | {c['raw']['mean']:+.4f} / {c['raw']['p1']:+.4f} / "
                        f"{c['raw']['p99']:+.4f} | {100 * c['raw']['over_2pct']:.1f} % |\n")
    print(f"wrote {os.path.join(a.out, 'summary.md')}")


if __name__ == "__main__":
    main()
