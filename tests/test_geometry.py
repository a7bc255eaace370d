import math

import numpy as np

from jisph.geometry import Polygon, Sphere, Tank, wall_particles

DX = 0.01


def test_sloped_wall_distance_and_normal_against_the_plane():
    ang = math.radians(60)
    run = 0.3 / math.tan(ang)
    poly = Polygon(((0, 0), (0.4, 0), (0.4 + run, 0.3), (0, 0.3)), solid_inside=False, open_edges=(2,))
    # the sloped edge: through (0.4, 0) with inward (fluid-side) normal n
    n = np.array([-math.sin(ang), math.cos(ang)])
    t = np.array([math.cos(ang), math.sin(ang)])
    rng = np.random.default_rng(0)
    s = rng.uniform(0.05, 0.3, 50)
    off = rng.uniform(-0.03, 0.03, 50)
    pts = np.array([0.4, 0.0]) + s[:, None] * t + off[:, None] * n
    phi, nrm = poly.distance(pts)
    np.testing.assert_allclose(phi, off, atol=1e-12)
    np.testing.assert_allclose(nrm, np.broadcast_to(n, nrm.shape), atol=1e-9)


def test_tank_and_sphere_distances():
    tank = Tank((0.0, 0.0), (0.4, 0.3), 0.0)
    phi, n = tank.distance(np.array([[0.2, -0.013], [-0.003, -0.004], [0.1, 0.05]]))
    np.testing.assert_allclose(phi, [-0.013, -0.005, 0.05])
    np.testing.assert_allclose(n[0], [0, 1]) and np.testing.assert_allclose(n[1], [0.6, 0.8])
    sph = Sphere((0.0, 0.0, 0.0), 0.1)
    p = np.array([[0.0, 0.05, 0.0], [0.3, 0.0, 0.4]])
    phi, n = sph.distance(p)
    np.testing.assert_allclose(phi, [-0.05, 0.4])
    np.testing.assert_allclose(n[1], [0.6, 0.0, 0.8])


def test_wall_particles_depth_normal_and_volume_on_an_offset_floor():
    off = 0.3 * DX
    tank = Tank((off, off), (0.4 + off, 0.3), 0.0)
    w = wall_particles([tank], DX, 3, np.array([-0.05, -0.05]), np.array([0.45, 0.3]))
    mid = np.abs(w.x[:, 0] - 0.205) < 0.4 * DX  # one grid column in the middle of the floor
    depths = np.sort(w.depth[mid])
    np.testing.assert_allclose(depths, (np.arange(3) + 0.8) * DX, atol=1e-12)
    np.testing.assert_allclose(w.normal[mid], np.broadcast_to([0.0, 1.0], w.normal[mid].shape))
    top = mid & (w.depth < DX)
    # the top layer stands for the slab between the surface and the next layer: d + dx/2 = 1.3 dx
    # (to the 128-sample quadrature of the cut cells: 0.24 % here)
    np.testing.assert_allclose(w.volume[top], 1.3 * DX * DX, rtol=5e-3)
    # no wall particle deeper than the layers asked for, none in the fluid
    assert w.depth.max() <= 3 * DX + 1e-12 and w.depth.min() > 0


def test_open_top_of_a_polygon_container_is_not_solid():
    poly = Polygon(((0, 0), (0.4, 0), (0.5, 0.3), (0, 0.3)), solid_inside=False, open_edges=(2,))
    phi, _ = poly.distance(np.array([[0.01, 0.35], [0.45, 0.32], [-0.01, 0.1], [0.2, -0.01]]))
    assert phi[0] > 0 and phi[1] > 0  # above the opening
    assert phi[2] < 0 and phi[3] < 0  # beside and below the walls


def test_inside_count_moves_bodies_and_ignores_float32_rounding_on_a_surface():
    from jisph.geometry import Box, body_clearance, inside_count
    from jisph.scene import Body
    from jisph.scenes import gate_lift

    tank = Body(Tank((0.0, 0.0), (1.61, 0.6), thickness=0.0), "tank")
    gate = Body(Box((0.6, 0.0), (0.62, 0.4)), "gate", gate_lift(1.0, 0.5, 2))
    # on the right wall as the wall guard leaves it, in float32 (1.6100000143 m); 2 mm behind it; in
    # the gate at rest; in water where the gate was at t = 0 (lifted 0.3 m by t = 0.3 s)
    x = np.array([[np.float32(1.61), 0.1], [1.612, 0.1], [0.61, 0.2], [0.61, 0.05]])
    k, deepest = inside_count(body_clearance([tank, gate], x, 0.0))
    assert k == 3 and abs(deepest - 0.01) < 1e-9
    k, deepest = inside_count(body_clearance([tank, gate], x, 0.3))
    assert k == 1 and abs(deepest - 0.002) < 1e-9


def test_spray_over_a_tank_wall_is_above_it_not_inside_it():
    from jisph.geometry import body_clearance, inside_count, over_the_walls
    from jisph.scene import Body

    tank = Body(Tank((0.0, 0.0), (1.61, 0.6), thickness=0.0), "tank")
    x = np.array([[1.617, 1.24], [1.617, 0.5], [0.8, 1.0], [-0.01, 0.7]])
    assert inside_count(body_clearance([tank], x))[0] == 1  # only the point beside the wall, below its top
    assert over_the_walls([tank], x) == 2


def test_sampled_distance_of_a_ball_against_the_exact_one():
    """The curved-wall guard's grid (dx/4) against |x - c| - R within 10 mm of the surface: above it
    (chords of a convex distance lie above it) by at most the multilinear bound s^2/8 times the sum
    of the second derivatives, 2/r at radius r >= R - 10 mm; normals radial."""
    import jax.numpy as jnp

    from jisph.geometry import Sphere, distance_grid, sample_distance

    ball = Sphere((0.1, 0.2, 0.15), 0.06)
    s = 0.005
    grid = distance_grid(ball, s, 0.02)
    x = np.random.default_rng(0).uniform([0.02, 0.12, 0.07], [0.18, 0.28, 0.23], (4000, 3))
    phi, grad, ing = (np.asarray(v) for v in sample_distance(grid, jnp.asarray(x)))
    exact, normal = ball.distance(x)
    near = ing & (np.abs(exact) < 0.01)
    assert near.sum() > 500
    assert np.all(phi[near] - exact[near] > -1e-6)
    assert np.all(phi[near] - exact[near] < s**2 / (4 * (0.06 - 0.01)))
    n = grad[near] / np.linalg.norm(grad[near], axis=1, keepdims=True)
    assert np.min(np.sum(n * normal[near], 1)) > 0.99
    far = np.array([[1.0, 1.0, 1.0]])
    assert float(sample_distance(grid, jnp.asarray(far))[0][0]) > 1.0  # outside the grid: far away
