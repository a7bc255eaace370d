"""Coarse 2-D flows over concave and convex solids (jisph.scenes.obstacle_dam_break, dx = 20 mm):
no fluid particle inside any solid at any snapshot, none lost, all finite, no kicks; thin solids refused."""
import numpy as np
import pytest

import jisph
from jisph.geometry import fluid_clearance


# the wall guard's cells leave a gap near the wedge's apex (docs/method.md, known limits): between the
# inelastic collision and the wall fix for spray one particle ended a step 0.08 mm inside it here
# the cylinder2d golden runs an obstacle scene by default; the runs over each obstacle under -m slow
@pytest.mark.parametrize("obstacle", [pytest.param("wedge", marks=pytest.mark.slow), pytest.param("cylinder", marks=pytest.mark.slow),
                                      pytest.param("step", marks=pytest.mark.slow)])
def test_a_water_column_runs_over_the_obstacle_without_entering_it(obstacle):
    scene = jisph.scenes.obstacle_dam_break(dx=0.02, obstacle=obstacle)
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(), params)
    # the front passes the obstacle (x = 0.5 m) by t = 0.3 s and hits the far wall; without the
    # particle collision effect the wedge run stopped at 0.59 s (corner clumps)
    n = int(1.0 / solver.dt)
    state, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=50, snapshot_every=1)
    assert np.all(hist.array("finite")) and state.x.shape[0] == scene.n_fluid
    assert max(float(np.max(s["x"][:, 0])) for s in hist.snapshots) > 0.6  # the water went past it
    # no kicks: the largest speed stays below 3 sqrt(2 g H) (the cylinder's jet, pulled by the wall term
    # of receding pairs, went to 13 m/s at 0.94 s before that term became one-sided for fast spray)
    assert float(np.max(hist.array("max_speed"))) < 3 * np.sqrt(2 * 9.81 * 0.2)
    for snap in hist.snapshots:  # exact signed distance to the tank and the obstacle
        assert np.min(fluid_clearance(scene.shapes, snap["x"])) > -1e-6


def test_obstacle_scene_rejects_bad_input():
    with pytest.raises(ValueError, match="not one of"):
        jisph.scenes.obstacle_dam_break(obstacle="cone")
    with pytest.raises(ValueError, match="2-D only"):
        jisph.scenes.obstacle_dam_break(dim=3)
    with pytest.raises(ValueError, match="must fit"):
        jisph.scenes.obstacle_dam_break(water_height=0.6)
    with pytest.raises(ValueError, match="cusp_fill must be >= 0"):
        jisph.scenes.obstacle_dam_break(obstacle="cylinder", cusp_fill=-1.0)


@pytest.mark.parametrize("fill", [1.0, 2.0])
def test_the_cylinders_cusps_are_solid_where_the_gap_is_below_the_fill(fill):
    """The box under the disc ends where the gap between the floor (y = 0) and the disc (centre
    (0.5, 0.05), radius 0.05) is fill * dx: points of the cusp below it are inside a solid, points
    of the gap just beyond it are not; fill 0 leaves the tangent disc."""
    dx = 0.01
    scene = jisph.scenes.obstacle_dam_break(dx=dx, obstacle="cylinder", cusp_fill=fill)
    assert [b.name for b in scene.bodies] == ["tank", "cylinder", "cusp fill"]
    gap = lambda x: 0.05 - np.sqrt(0.05**2 - (x - 0.5) ** 2)  # noqa: E731
    edge = 0.5 + np.sqrt(fill * dx * (0.1 - fill * dx))
    assert gap(edge) == pytest.approx(fill * dx, rel=1e-9)
    for side in (-1.0, 1.0):
        inside = np.array([[0.5 + side * (edge - 0.5) * f, 0.5 * gap(0.5 + (edge - 0.5) * f)] for f in (0.3, 0.9)])
        outside = np.array([[0.5 + side * (edge - 0.5 + 0.2 * dx), 0.5 * gap(edge + 0.2 * dx)]])
        assert np.all(fluid_clearance(scene.shapes, inside) < 0)
        assert np.all(fluid_clearance(scene.shapes, outside) > 0)
    assert len(jisph.scenes.obstacle_dam_break(dx=dx, obstacle="cylinder", cusp_fill=0.0).bodies) == 2


def test_a_solid_thinner_than_the_kernel_support_is_rejected_before_compiling():
    """The 30 mm plate at dx = 20 mm: a wall needs (2 x 1.6 - 0.5) dx = 54 mm of solid behind its surface
    (Config.h_over_dx_max 1.6), so the fluid on both sides would see each other through it."""
    with pytest.raises(ValueError, match=r"body 'plate' is thinner than the 54\.0 mm .* too few wall layers.*dx <= 0\.01"):
        jisph.make_solver(jisph.scenes.obstacle_dam_break(obstacle="plate", dx=0.02))
    jisph.make_solver(jisph.scenes.obstacle_dam_break(obstacle="plate", dx=0.01))  # 30 mm >= 27 mm: accepted


def test_thin_spots_of_a_slab_and_a_thin_fin_on_a_block():
    import dataclasses
    import warnings

    from jisph.geometry import Box, Polygon, thin_solid_spots, wall_particles

    dx = 0.01
    base = jisph.scenes.obstacle_dam_break(dx=dx, obstacle="step")
    tank = base.bodies[0]
    # a free-standing slab 25 mm thick: thin everywhere for a 30 mm requirement, 25 mm measured
    slab = Box((0.5, -0.04), (0.525, 0.1))
    walls = wall_particles([tank.shape, slab], dx, 4, np.array([-0.06, -0.06]), np.array([0.86, 0.56]))
    ids, th = thin_solid_spots([tank.shape, slab], walls, dx, 0.03, base.domain)
    on_slab = walls.body[ids] == 1
    assert on_slab.sum() >= 10 and not np.any(walls.body[ids] == 0)  # the tank is never thin
    np.testing.assert_allclose(th[on_slab], 0.025, atol=0.03 / 16 + 1e-9)
    # a thick block with a 15 mm fin on top: the fin is a small part of the body's surface -> a warning
    fin = Polygon(((0.4, -0.04), (0.6, -0.04), (0.6, 0.06), (0.5075, 0.06), (0.5075, 0.1), (0.4925, 0.1),
                   (0.4925, 0.06), (0.4, 0.06)))
    scene = dataclasses.replace(base, bodies=(tank, jisph.Body(fin, "finned_block")), sensors=())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jisph.make_solver(scene)
    msgs = [str(w.message) for w in caught if "finned_block" in str(w.message)]
    assert len(msgs) == 1 and "thin feature" in msgs[0]
    # a solid narrower than the grid spacing may hold no wall particle at all: rejected by name
    sliver = Box((0.5 - 0.004, 0.0), (0.5 + 0.004, 0.1))
    scene = dataclasses.replace(base, bodies=(tank, jisph.Body(sliver, "sliver")), sensors=())
    with pytest.raises(ValueError, match="body 'sliver' holds no wall particle"):
        jisph.make_solver(scene)


def test_the_curved_guard_does_not_push_a_particle_into_the_floor_in_a_crease():
    """A disc seated 10 mm into the floor (the bunny's base is seated so too): in the crease between
    them the disc's outward normal points down. A particle 0.5 mm above the floor and 0.5 mm from the
    disc is within the curved guard's 0.1 dx margin and is pushed out along that normal, which took a
    particle of the 3-D bunny run 1.4 mm into the floor; the flat walls' planes are applied again
    after that push, so it ends on or above the floor and outside the disc."""
    import dataclasses

    from jisph.geometry import Sphere
    from jisph.scene import Body

    dx, R, seat = 0.02, 0.06, 0.01
    base = jisph.scenes.hydrostatic_tank(dim=2, dx=dx, depth=0.1, width=0.5)
    disc = Sphere((0.25, R - seat), R)
    bodies = base.bodies + (Body(disc, "disc"),)
    x0 = 0.25 + np.sqrt(R**2 - (R - seat) ** 2)  # where the disc meets the floor
    # 0.5 mm above the floor, 0.5 mm outside the disc: on the circle of radius R + 0.5 mm
    y = 0.0005
    xp = 0.25 + np.sqrt((R + 0.0005) ** 2 - (y - (R - seat)) ** 2)
    assert xp > x0
    x = np.array([[xp, y], [xp + dx, y], [xp + 2 * dx, y]])
    scene = dataclasses.replace(base, bodies=bodies, fluid_x=x, fluid_u=np.zeros_like(x), fluid_p=np.zeros(3), sensors=())
    solver = jisph.make_solver(scene, jisph.Config())
    params = jisph.default_params(scene)
    state, _ = jisph.simulate(solver, solver.init(params), params, 1, chunk=1, snapshot_every=0)
    xn = np.asarray(state.x, float)
    assert disc.distance(xn[:1])[0][0] > -1e-6, disc.distance(xn[:1])[0]  # not into the disc
    assert xn[0, 1] > -1e-6, xn[0]  # nor into the floor (before: y = -0.7 mm)


def test_a_particle_behind_both_walls_of_a_tank_corner_is_put_back_inside():
    """One pass of the wall guard puts a particle back through the plane it is deepest behind; in a
    concave corner it can be behind two (the 3-D bunny run: 10 um inside the tank at a vertical edge,
    left behind the shallower wall). The flat walls' planes are applied again (dim - 1 more passes)."""
    import dataclasses

    base = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.1, width=0.4)
    x = np.array([[-0.0002, -0.0006], [0.3, 0.05], [0.3, 0.07]])  # 0.2 mm behind the side wall, 0.6 mm below the floor
    scene = dataclasses.replace(base, fluid_x=x, fluid_u=np.zeros_like(x), fluid_p=np.zeros(3), sensors=())
    solver = jisph.make_solver(scene, jisph.Config())
    params = jisph.default_params(scene)
    state, _ = jisph.simulate(solver, solver.init(params), params, 1, chunk=1, snapshot_every=0)
    assert np.min(fluid_clearance(scene.shapes, np.asarray(state.x[:1], float))) > -1e-6, state.x[0]
