"""Triangle meshes as solids (jisph.mesh): loading and repair of the shipped bunny and of a broken mesh,
distances and normals against an analytic sphere, wall particles from a mesh, clear errors."""
import os

import numpy as np
import pytest
import trimesh

from jisph.geometry import wall_particles
from jisph.mesh import MeshError, load_mesh, solid_from_arrays

R = 0.1


def sphere(subdivisions=4):
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=R)


def test_sphere_distance_and_normals_match_the_analytic_sphere():
    s = solid_from_arrays(sphere().vertices, sphere().faces)
    q = np.random.default_rng(1).uniform(-2 * R, 2 * R, (4000, 3))
    phi, n = s.distance(q)
    r = np.linalg.norm(q, axis=1)
    # the icosphere's chord sag (edge ~ 0.008 m at subdivision 4) bounds the difference
    assert np.max(np.abs(phi - (r - R))) < 2e-3 * R
    np.testing.assert_array_equal(phi < 0, s.winding(q) > 0.5)
    far = np.abs(r - R) > 0.05 * R
    assert np.max(np.abs(np.sum(n[far] * q[far] / r[far, None], 1) - 1)) < 1e-2  # outward, radial


def test_exact_closest_point_search_agrees_with_brute_force(shared_data):
    s = load_mesh(os.path.join(shared_data, "stanford_bunny", "bun_zipper_res3.ply"))
    from jisph.mesh import _closest_on_triangles

    lo, hi = s.bounds()
    q = np.random.default_rng(2).uniform(lo - 0.05, hi + 0.05, (300, 3))
    d, _, _ = s.closest(q)
    tri = s.vertices[s.faces]
    brute = np.sqrt(np.min(np.sum((_closest_on_triangles(q, tri[:, 0], tri[:, 1], tri[:, 2]) - q[:, None]) ** 2, -1), 1))
    np.testing.assert_allclose(d, brute, rtol=1e-12, atol=1e-15)


def test_the_shipped_bunny_loads_repaired_and_has_an_inside(shared_data):
    s = load_mesh(os.path.join(shared_data, "stanford_bunny", "bun_zipper_res3.ply"))
    text = " ".join(s.repairs)
    assert "duplicate faces" in text  # the data README: duplicate faces, open base
    lo, hi = s.bounds()
    np.testing.assert_allclose(hi - lo, [0.155, 0.15, 0.12], atol=0.01)  # README: about 0.155 x 0.15 x 0.12 m
    body = np.array([[-0.02, 0.08, 0.0]])  # inside the body
    assert s.distance(body)[0][0] < 0 and s.distance(np.array([[0.3, 0.3, 0.3]]))[0][0] > 0
    w = s.winding(np.random.default_rng(0).uniform(lo, hi, (2000, 3)))
    assert np.mean(np.abs(w - 0.5) < 0.2) < 0.02  # inside/outside are clean despite the open base


def test_a_broken_mesh_is_repaired(tmp_path):
    m = sphere(3)
    f = m.faces.copy()
    f[::7] = f[::7, ::-1]  # inconsistent winding
    f = np.concatenate([f, f[:20]])  # duplicate faces
    f = np.delete(f, [5, 6], axis=0)  # a hole
    path = tmp_path / "broken.stl"
    trimesh.Trimesh(m.vertices, f, process=False).export(path)
    s = load_mesh(path)  # STL also splits shared vertices
    text = " ".join(s.repairs)
    assert "duplicate faces" in text and "winding" in text and "merged" in text
    q = np.random.default_rng(3).uniform(-2 * R, 2 * R, (2000, 3))
    phi, _ = s.distance(q)
    r = np.linalg.norm(q, axis=1)
    assert np.max(np.abs(phi - (r - R))) < 1e-2 * R + 0.01 * R  # within the chord sag of subdivision 3


def test_wall_particles_of_a_mesh_have_the_true_depth_and_normal():
    s = solid_from_arrays(sphere().vertices, sphere().faces)
    dx = 0.02
    w = wall_particles([s], dx, 2, [-0.15] * 3, [0.15] * 3)
    r = np.linalg.norm(w.x, axis=1)
    assert len(w.x) > 50 and np.all(r < R)
    np.testing.assert_allclose(w.depth, R - r, atol=2e-3 * R)
    assert np.max(np.abs(np.sum(w.normal * w.x / r[:, None], 1) - 1)) < 1e-2
    assert np.all(w.depth <= 2 * dx + 1e-9)


def test_unusable_meshes_are_rejected_with_the_problem_named(tmp_path):
    with pytest.raises(MeshError, match="does not exist"):
        load_mesh(tmp_path / "missing.ply")
    bad = tmp_path / "garbage.ply"
    bad.write_text("this is not a mesh\n")
    with pytest.raises(MeshError, match="could not be read|no triangles"):
        load_mesh(bad)
    sheet_v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]])
    with pytest.raises(MeshError, match="encloses no volume"):
        solid_from_arrays(sheet_v, [[0, 1, 2], [0, 2, 3]])
    with pytest.raises(MeshError, match="3-D"):
        solid_from_arrays(sheet_v[:, :2], [[0, 1, 2]])
    with pytest.raises(MeshError, match="degenerate"):
        solid_from_arrays(sheet_v, [[0, 0, 1]])
    with pytest.raises(MeshError, match="scale must be positive"):
        solid_from_arrays(sphere().vertices, sphere().faces, scale=-1.0)


def test_the_bunny_scene_places_the_repaired_bunny_on_the_floor(shared_data):
    import jisph
    from jisph.geometry import fluid_clearance

    scene = jisph.scenes.bunny_drop(dx=0.04)
    lo, hi = (np.asarray(v) for v in scene.info["bunny_bounds"])
    assert abs(lo[1] + 0.008) < 1e-9 and hi[1] < scene.info["gate_level"]  # 8 mm into the floor, under the gates
    # seated so: no sliver of "fluid" under the open, uneven base. Just above the floor, under the
    # middle of the base (the centre 60 x 40 mm of the footprint), all but a corner are inside the bunny
    bunny = scene.bodies[1].shape
    g = np.stack(np.meshgrid(np.linspace(0.22, 0.28, 7), [0.0005], np.linspace(0.13, 0.17, 5), indexing="ij"), -1)
    assert np.mean(bunny.inside(g.reshape(-1, 3))) > 0.95
    unseated = jisph.scenes.bunny_drop(dx=0.04, seat=0.0).bodies[1].shape  # as it was: most of them outside
    assert np.mean(unseated.inside(g.reshape(-1, 3))) < 0.5
    np.testing.assert_allclose(0.5 * (lo + hi)[[0, 2]], [0.25, 0.15], atol=1e-9)  # at the centre
    assert "duplicate faces" in " ".join(scene.info["mesh_repairs"])
    assert np.min(fluid_clearance(scene.shapes, scene.fluid_x)) >= 0.5 * scene.dx - 1e-9
    assert np.all(scene.fluid_x[:, 1] > scene.info["gate_level"])  # the water starts on the gates
    with pytest.raises(MeshError, match="does not exist"):
        jisph.scenes.bunny_drop(dx=0.04, mesh="no/such/bunny.ply")
    with pytest.raises(ValueError, match=r"seat must be in \[0, "):
        jisph.scenes.bunny_drop(dx=0.04, seat=-0.01)
    closed = jisph.scenes.bunny_drop(dx=0.04, lid=True)
    assert [b.name for b in closed.bodies][-1] == "lid" and closed.domain[1][1] == 1.0
    assert closed.bodies[-1].shape.distance(np.array([[0.25, 0.999, 0.15]]))[0][0] > 0  # under the lid: fluid
    rest = jisph.scenes.bunny_drop(dx=0.04, at_rest=True)  # the state the drop should end in
    layer = 0.5 * 0.3 / 0.04**2  # particles in one lattice layer of the tank
    assert scene.n_fluid <= rest.n_fluid < scene.n_fluid + layer
    assert rest.fluid_x[:, 1].max() < rest.info["gate_level"] and np.min(fluid_clearance(rest.shapes, rest.fluid_x)) >= 0.5 * rest.dx - 1e-9
    np.testing.assert_allclose(rest.fluid_p, rest.rho0 * 9.81 * (rest.fluid_x[:, 1].max() + 0.02 - rest.fluid_x[:, 1]))
