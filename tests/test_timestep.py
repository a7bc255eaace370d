"""The adaptive time step (jisph.timestep): a run to a time whose dt follows the flow's speed, ends
on the time asked, keeps every chunk's Courant number bounded, and gives the physics of a fixed run."""
import math

import numpy as np
import pytest

import jisph
from jisph.timestep import Adaptive, TimeStepOptions, with_dt


def test_options_are_checked_with_the_key_named():
    for kw, what in ((dict(growth=1.0), "time_step.growth"), (dict(redo=0.5), "time_step.redo"),
                     (dict(max_ratio=0.5), "time_step.max_ratio"), (dict(adaptive="yes"), "time_step.adaptive")):
        with pytest.raises(ValueError, match=what):
            TimeStepOptions(**kw)
    assert jisph.Config().updated({"time_step.adaptive": True}).time_step.adaptive


def _tank(adaptive=False):
    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=0.04, depth=0.16, width=0.2)
    params = jisph.default_params(scene)
    cfg = jisph.Config(time_step=TimeStepOptions(adaptive=adaptive))
    return jisph.make_solver(scene, cfg, params), params


def test_a_new_step_counts_its_times_from_the_state_it_starts_at():
    solver, params = _tank()
    run = jisph.run.make_chunk(solver.step, 3)
    state, diag = run(solver.init(params), params)
    np.testing.assert_allclose(np.asarray(diag.t), np.arange(1, 4) * solver.dt, rtol=1e-6)
    t3 = float(state.t)
    state, diag = run(with_dt(state, 0.5 * solver.dt), params)  # no recompilation: dt is traced
    np.testing.assert_allclose(np.asarray(diag.t), t3 + 0.5 * solver.dt * np.arange(1, 4), rtol=1e-6)
    assert int(state.step) == 6 and run._cache_size() == 1


def test_the_chooser_follows_speed_and_solids_and_fits_the_end():
    solver, params = _tank(adaptive=True)
    h = 1.3 * solver.scene.dx
    ch = Adaptive(solver, h, 10)
    cfl = solver.config.cfl
    assert ch.dt_max == pytest.approx(min(2.0 * solver.dt, 0.25 * math.sqrt(h / 9.81)))
    # at rest: the largest step; fast water: the Courant number cfl; growth bounded per chunk
    assert ch.proposal(0.0, 0.0, ch.dt_max) == pytest.approx(ch.dt_max)
    assert ch.proposal(0.0, 5.0, ch.dt_max) == pytest.approx(cfl * h / 5.0)
    assert ch.proposal(0.0, 0.0, 0.1 * ch.dt_max) == pytest.approx(0.125 * ch.dt_max)
    # the last one or two chunks end exactly on the end time
    dt = 0.9 * ch.dt_max
    assert ch.fitted(0.0, dt, 1.0) == dt
    span = 1.5 * 10 * dt
    fitted = ch.fitted(0.0, dt, span)
    assert fitted <= dt and (span / (10 * fitted)) == pytest.approx(round(span / (10 * fitted)))
    assert ch.too_fast(cfl * h / dt * 1.6, dt) and not ch.too_fast(cfl * h / dt * 1.4, dt)


def test_a_gated_dam_break_runs_with_fewer_steps_to_the_time_asked_and_its_front_arrives_as_in_a_fixed_run():
    """2-D Lobovský, dx = 40 mm, to t* = 3.2 (past the first impact on the far wall): the adaptive run
    ends on the time asked, its dt stays within [cfl h / (1.5 |u|max) .. max_ratio x the fixed dt], and
    the front loads the far wall's lowest sensor within 0.1 t* of the fixed-step run."""
    arrivals, steps = {}, {}
    for adaptive in (False, True):
        scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=0.04, water_height=0.3)
        params = jisph.default_params(scene)
        solver = jisph.make_solver(scene, jisph.Config(h_over_dx_max=1.4, time_step={"adaptive": adaptive}), params)
        T = scene.info["time_scale"]
        state, hist = jisph.simulate(solver, solver.init(params), params, chunk=20, until=3.2 * T,
                                     output_interval=0.5 * T)
        t = hist.array("t").astype(float)
        assert float(state.t) == pytest.approx(3.2 * T, rel=1e-5) or not adaptive
        p_star = hist.array("sensors")[:, 0] / (scene.rho0 * 9.81 * 0.3)
        arrivals[adaptive] = t[np.nonzero(p_star > 0.3)[0][0]] / T
        steps[adaptive] = len(t)
        if adaptive:
            dts = np.diff(np.concatenate([[0.0], t]))
            h = 1.3 * scene.dx
            courant = hist.array("max_speed") * dts / h
            assert dts.max() <= solver.config.time_step.max_ratio * solver.dt * (1 + 1e-5)
            assert courant.max() <= solver.config.time_step.redo * solver.config.cfl + 1e-6
            # a snapshot at the first chunk end at or after each 0.5 t* (a chunk spans at most 0.5 t*),
            # and at the end
            snap = np.array([s["t"] for s in hist.snapshots]) / T
            assert snap[-1] == pytest.approx(3.2, rel=1e-5)
            for k in range(1, 7):
                assert np.any((snap >= 0.5 * k - 1e-5) & (snap <= 0.5 * k + 0.5 + 1e-5)), (k, snap)
    assert steps[True] < steps[False]
    assert abs(arrivals[True] - arrivals[False]) < 0.1, arrivals
