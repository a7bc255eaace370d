"""Walls felt where they are: the wall's solid on conforming layers (``geometry.wall_images``), the
body-fitted initial fill (``jisph.packing``), and still water off the wall grid resting where it
should: the bed layer half a spacing above the true floor."""
import math

import jax.numpy as jnp
import numpy as np
import pytest

import jisph
from jisph import packing
from jisph.geometry import body_clearance, fluid_clearance, inside_count, wall_images, wall_particles
from jisph.kernels import get_kernel
from jisph.neighbors import make_neighbor_search


def _walls(scene, layers=4):
    lo = np.asarray(scene.domain[0], float) - (layers + 1) * scene.dx
    hi = np.asarray(scene.domain[1], float) + (layers + 1) * scene.dx
    return wall_particles(scene.shapes, scene.dx, layers, lo, hi, scene.grid_origin)


def _band_volumes(walls, offsets, volumes, sel, dx):
    """Solid per band (k + 1/2) dx below the surface, k = 0, 1, 2, of the images of ``sel``."""
    depth = walls.depth[sel, None] - np.einsum("nkd,nd->nk", offsets[sel], walls.normal[sel])
    return [float(volumes[sel][np.abs(depth - (k + 0.5) * dx) < 1e-9].sum()) for k in range(3)]


@pytest.mark.parametrize("offset", [0.0, 0.1, 0.3, 0.5])
def test_an_off_grid_floor_reads_as_the_conforming_wall(offset):
    """Each of the first three layers below a plane floor holds dx of solid per unit length, whatever
    the floor's offset from the wall grid (the wall particles themselves lie 0.5..1.5 dx deep)."""
    dx = 0.01
    scene = jisph.scenes.hydrostatic_tank(dx=dx, offset=offset)
    w = _walls(scene)
    off, vol = wall_images(scene.shapes, w, dx)
    mid = (np.abs(w.normal[:, 1] - 1.0) < 1e-9) & (np.abs(w.x[:, 0] - (offset * dx + 0.2)) < 0.1 - 1e-9)
    bands = _band_volumes(w, off, vol, mid, dx)
    columns = len(np.unique(np.round(w.x[mid, 0] / dx, 6)))
    np.testing.assert_allclose(np.array(bands) / (columns * dx * dx), 1.0, atol=1e-9)
    if offset == 0.0:  # a conforming wall is left where it is
        assert np.abs(off[vol > 0]).max() < 1e-12


@pytest.mark.parametrize("slope", [45.0, 60.0])
def test_a_sloped_wall_reads_as_the_conforming_wall(slope):
    """Along a slope the grid points spread over every depth; binned by depth, the first two layers
    each hold dx of solid per unit length of the slope to 2 % (the third is cut by the wall's depth)."""
    dx = 0.01
    scene = jisph.scenes.hydrostatic_tank(dx=dx, offset=0.3, slope_deg=slope)
    w = _walls(scene)
    off, vol = wall_images(scene.shapes, w, dx)
    surf_y = w.x[:, 1] + w.depth * w.normal[:, 1]
    sel = (w.normal[:, 0] < -0.1) & (surf_y > 0.05) & (surf_y < 0.2)
    length = 0.15 / math.sin(math.radians(slope))
    bands = np.array(_band_volumes(w, off, vol, sel, dx)) / (length * dx)
    np.testing.assert_allclose(bands[:2], 1.0, atol=0.02)


def _density_ratio(x, scene, walls, h):
    """rho / rho_lattice over the fluid and the wall's images (no air)."""
    kernel = get_kernel("wendland_c2", scene.dim)
    fixed, fixed_volume, n_air, _ = packing.fixed_points(scene, walls, kernel, h)
    pts = jnp.asarray(np.concatenate([x, fixed[n_air:]]), jnp.float32)
    search = make_neighbor_search(np.asarray(pts.min(0)), np.asarray(pts.max(0)), 2 * h, 0.5 * scene.dx, 1.3,
                                  n_rows=len(x))
    nbrs = search.allocate(pts, extra_capacity=8)
    vol = jnp.asarray(np.concatenate([np.full(len(x), scene.dx**scene.dim), fixed_volume[n_air:]]), jnp.float32)
    ratio, _ = packing._density(jnp.asarray(x, jnp.float32), pts, nbrs, len(x), 0, kernel, h, vol, scene.dx)
    return ratio


def test_packed_sloped_tank_fills_the_gaps_and_rests_at_the_lattice_density(tmp_path, monkeypatch):
    """60-degree slope, dx 10 mm: the lattice fill leaves gaps of 0.76 dx along the slope; packed, no
    gap is wider than 0.6 dx, nothing is inside a solid, the packed water more than 2h below its
    surface is at the lattice's density in the mean (its own volume fills the gaps: -0.01 %; a lid
    moved by the water's push on it left it at -0.38 %), and after 0.5 s at rest its density is within
    1 % of the lattice's at 99 % of the particles (the worst, +1.1 %, sits in the floor's corner)."""
    monkeypatch.setenv("JISPH_CACHE", str(tmp_path))
    dx = 0.01
    scene = jisph.scenes.hydrostatic_tank(dx=dx, offset=0.3, slope_deg=60.0)
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(), params)
    rep = solver.packing
    assert rep is not None and rep["cached"] is None
    assert rep["gap_start_dx"] > 0.7 and rep["gap_dx"] < 0.6, rep
    # the mean residual after the last move (particles within packing.CLEARANCE of the slope moved out
    # to it): 0.26 of the fill's, 0.11 with no particle moved (the clearance at dx/4)
    assert rep["residual_mean"] < 0.3 * rep["residual_mean_start"], rep
    assert inside_count(body_clearance(scene.bodies, solver.scene.fluid_x))[0] == 0
    assert fluid_clearance(scene.shapes, solver.scene.fluid_x).min() > (packing.CLEARANCE - 1e-6) * dx
    x0 = np.asarray(solver.scene.fluid_x, float)
    packed = _density_ratio(x0, scene, solver.walls, 1.3 * dx)[x0[:, 1] < x0[:, 1].max() - 2.6 * dx]
    assert abs(np.mean(packed) - 1.0) < 1e-3, np.mean(packed)
    state, _ = jisph.simulate(solver, solver.init(params), params, 400, chunk=50)
    x = np.asarray(state.x, float)
    ratio = _density_ratio(x, scene, solver.walls, 1.3 * dx)
    inner = x[:, 1] < x[:, 1].max() - 2.6 * dx
    err = np.abs(ratio[inner] - 1.0)
    assert np.percentile(err, 99) < 0.01 and err.max() < 0.02, (np.percentile(err, 99), err.max())


def test_packing_is_cached_reported_and_only_where_needed(tmp_path, monkeypatch):
    monkeypatch.setenv("JISPH_CACHE", str(tmp_path))
    dx = 0.02
    slope = jisph.scenes.hydrostatic_tank(dx=dx, depth=0.12, width=0.2, offset=0.3, slope_deg=60.0)
    first = jisph.make_solver(slope).packing
    again = jisph.make_solver(slope).packing
    assert first["cached"] is None and again["cached"] is not None
    assert {k: v for k, v in again.items() if k != "cached"} == {k: v for k, v in first.items() if k != "cached"}
    assert len(list(tmp_path.rglob("*.npz"))) == 1
    for key in ("iterations", "residual", "density_error", "gap_dx", "seconds"):
        assert key in first
    assert jisph.make_solver(slope, jisph.Config(packing={"mode": "off"})).packing is None
    # the lattice already lines a plane wall, on or off the grid: nothing to pack
    for offset in (0.0, 0.3):
        tank = jisph.scenes.hydrostatic_tank(dx=dx, depth=0.12, width=0.2, offset=offset)
        assert jisph.make_solver(tank).packing is None
    with pytest.raises(ValueError, match="packing.mode"):
        jisph.Config(packing={"mode": "always"})


@pytest.mark.parametrize("offset", [pytest.param(0.1, marks=pytest.mark.slow), 0.3, pytest.param(0.5, marks=pytest.mark.slow)])
def test_off_grid_tank_bed_layer_rests_half_a_spacing_above_the_floor(offset):
    """Still water 0.12 m deep at dx = 20 mm, the tank offset from the wall grid: after 0.6 s the bed
    layer over the middle of the floor rests at dx/2 +- 0.1 dx above the true floor, the floor reads
    rho g H within 0.5 %, and nothing is inside a solid. (Before the wall's solid was put on conforming
    layers the 0.3-dx floor's bed settled to 0.37 dx at dx 10 mm and the floor read -1.0 %.)"""
    dx = 0.02
    scene = jisph.scenes.hydrostatic_tank(dx=dx, depth=0.12, width=0.2, offset=offset)
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(), params)
    state, hist = jisph.simulate(solver, solver.init(params), params, int(0.6 / solver.dt / 50 + 1) * 50, chunk=50)
    x = np.asarray(state.x, float)
    floor = scene.info["floor_y"]
    mid = (np.abs(x[:, 0] - (floor + 0.1)) < 0.05) & (x[:, 1] - floor < dx)
    bed = float(np.mean(x[mid, 1] - floor)) / dx
    assert abs(bed - 0.5) < 0.1, bed
    t = hist.array("t")
    bottom = float(hist.array("sensors")[t >= t[-1] - 0.2, 0].mean())
    assert abs(bottom / (scene.rho0 * 9.81 * scene.info["depth_volume"]) - 1.0) < 0.005
    assert all(inside_count(body_clearance(scene.bodies, s["x"]))[0] == 0 for s in hist.snapshots)


def _coverage_module():
    import importlib.util
    import os

    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "experiments", "wall_coverage.py")
    spec = importlib.util.spec_from_file_location("wall_coverage", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_curved_mesh_wall_covers_its_surface_without_holes():
    """The icosphere (r = 0.05 m, dx 10 mm) of the 3-D sphere tank: half a spacing out from its
    surface, the wall images' kernel sum matches the exact integral of W over the ball to what a
    grid-conforming plane wall's layers give, in the mean within 1 % of a full support and nowhere
    (at 99 % of 120 probes) more than 3 % short; the raw wall particles, at their grid points, miss
    by more than 2 % at a quarter of the probes (experiments/wall_coverage.py)."""
    cov = _coverage_module()
    scene = jisph.scenes.hydrostatic_tank(dx=0.01, dim=3, offset=0.3, width=0.2, sphere_radius=0.05)
    r = cov.coverage(scene, "sphere", count=120, exact="ball")
    near = r[0.5]
    assert abs(near["images"]["mean"]) < 0.01 and near["images"]["p1"] > -0.03, near
    assert near["raw"]["over_2pct"] > 0.25, near
    assert abs(r[1.0]["images"]["mean"]) < 0.01 and r[1.0]["images"]["p1"] > -0.02, r[1.0]
