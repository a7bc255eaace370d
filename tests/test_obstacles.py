"""Coarse 2-D flows over concave and convex solids (jisph.scenes.obstacle_dam_break, dx = 20 mm):
no fluid particle inside any solid at any snapshot, none lost, all finite."""
import numpy as np
import pytest

import jisph
from jisph.geometry import fluid_clearance


@pytest.mark.parametrize("obstacle", ["wedge", pytest.param("step", marks=pytest.mark.slow)])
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
    for snap in hist.snapshots:  # exact signed distance to the tank and the obstacle
        assert np.min(fluid_clearance(scene.shapes, snap["x"])) > -1e-6


def test_obstacle_scene_rejects_bad_input():
    with pytest.raises(ValueError, match="not one of"):
        jisph.scenes.obstacle_dam_break(obstacle="cone")
    with pytest.raises(ValueError, match="2-D only"):
        jisph.scenes.obstacle_dam_break(dim=3)
    with pytest.raises(ValueError, match="must fit"):
        jisph.scenes.obstacle_dam_break(water_height=0.6)
