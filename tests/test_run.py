"""The run loop: neighbour-list overflow is repaired by re-allocation, never by dropping neighbours;
float64 is available and agrees with float32."""
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jisph


def _small_tank():
    return jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.12, width=0.2)


def test_overflow_reallocates_and_matches_an_ample_list():
    scene = _small_tank()
    solver = jisph.make_solver(scene, jisph.Config())
    params = jisph.default_params(scene)
    ref, _ = jisph.simulate(solver, solver.init(params), params, 40, chunk=20, snapshot_every=0)
    # a list sized for a sparser cloud (points spread 2x): too small for the real particles
    st = solver.init(params)
    xw, *_ = solver.wall_state(st.t)
    spread = jnp.concatenate([st.x * 2.0, xw * 2.0])
    small = st.replace(nbrs=solver.neighbor_search.allocate(spread))
    assert small.nbrs.idx.shape[1] < st.nbrs.idx.shape[1]
    out, hist = jisph.simulate(solver, small, params, 40, chunk=20, snapshot_every=0)
    assert hist.reallocations >= 1
    np.testing.assert_allclose(np.asarray(out.x), np.asarray(ref.x), atol=1e-6)
    np.testing.assert_allclose(np.asarray(out.p), np.asarray(ref.p), rtol=1e-4, atol=1e-2)


@pytest.mark.slow  # float64 steps run by default in the gradient checks (test_gradients.py)
def test_float64_matches_float32():
    scene = _small_tank()
    p32 = jisph.default_params(scene)
    s32 = jisph.make_solver(scene, jisph.Config(), p32)
    out32, _ = jisph.simulate(s32, s32.init(p32), p32, 30, chunk=30, snapshot_every=0)
    jax.config.update("jax_enable_x64", True)
    try:
        p64 = jisph.default_params(scene)
        s64 = jisph.make_solver(scene, jisph.Config(dtype="float64", ppe={"tol": 1e-10}), p64)
        st = s64.init(p64)
        assert st.x.dtype == jnp.float64
        out64, _ = jisph.simulate(s64, st, p64, 30, chunk=30, snapshot_every=0)
        assert out64.p.dtype == jnp.float64
        scale = scene.rho0 * 9.81 * scene.info["depth"]
        assert np.max(np.abs(np.asarray(out64.p) - np.asarray(out32.p))) < 2e-3 * scale
    finally:
        jax.config.update("jax_enable_x64", False)


def test_bad_config_is_rejected_with_the_key_named():
    import pytest

    with pytest.raises(ValueError, match="boundary"):
        jisph.Config(boundary="neumann")
    with pytest.raises(ValueError, match="h_over_dx_max"):
        jisph.Config(h_over_dx_max=3.0)
    with pytest.raises(TypeError, match="negative_pressure removed"):  # a switch of an earlier version
        jisph.Config(negative_pressure="keep")
    with pytest.raises(TypeError, match="moved to config.boundary.correction_gain"):
        jisph.Config(mvmrg_correction_gain=0.5)
    with pytest.raises(ValueError, match="correction_gain"):
        jisph.Config(boundary=jisph.boundary.MVMRG(correction_gain=0.0))
    with pytest.raises(ValueError, match="no option 'sweeps'"):
        jisph.Config(boundary={"name": "pseudo_neumann", "sweeps": 2})
    with pytest.raises(ValueError, match="ppe.tol"):
        jisph.Config(ppe={"tol": 0.0})
    scene = _small_tank()
    with pytest.raises(ValueError, match="sound_speed"):
        jisph.default_params(scene, sound_speed=0.0)
    with pytest.raises(ValueError, match="h_over_dx"):
        jisph.make_solver(scene, jisph.Config(), jisph.default_params(scene, h_over_dx=1.9))
    with pytest.raises(ValueError, match="dx"):
        jisph.scenes.hydrostatic_tank(dx=-0.01)


def test_unconverged_pressure_solve_is_reported():
    scene = _small_tank()
    solver = jisph.make_solver(scene, jisph.Config(ppe={"maxiter": 2}))
    params = jisph.default_params(scene)
    _, hist = jisph.simulate(solver, solver.init(params), params, 20, chunk=10, snapshot_every=0)
    assert any("CG relative residual" in w for w in hist.warnings)


def test_a_run_gone_unstable_stops_with_step_time_and_particle_named():
    import pytest

    scene = _small_tank()
    solver = jisph.make_solver(scene, jisph.Config())
    params = jisph.default_params(scene)
    st = solver.init(params)
    # one particle kicked to 6 m/s, four times the scene's velocity scale sqrt(2 g H) = 1.53 m/s
    # (Courant number 0.78: below the Courant guard)
    st = st.replace(u=st.u.at[5].set(jnp.asarray([0.0, 6.0])))
    with pytest.raises(jisph.RunFailed, match=r"unstable: speed .* at step \d+ \(t = .*fluid particle \d+") as e:
        jisph.simulate(solver, st, params, 40, chunk=10)
    assert len(e.value.history.snapshots) == 0 and int(e.value.state.step) == 0  # kept up to the last good chunk
    # the same kick passes with the check off
    out, _ = jisph.simulate(solver, st, params, 10, chunk=10, speed_limit=None)
    assert int(out.step) == 10


def test_a_non_finite_run_stops_naming_step_and_particles_and_keeps_the_good_chunks():
    """A position set to NaN after 20 good steps: the run stops in the next chunk, names its first bad
    step and the particles, and keeps the 20-step state and its history."""
    import pytest

    scene = _small_tank()
    solver = jisph.make_solver(scene, jisph.Config())
    params = jisph.default_params(scene)
    st, _ = jisph.simulate(solver, solver.init(params), params, 20, chunk=10, snapshot_every=0)
    st = st.replace(x=st.x.at[3].set(jnp.nan))
    with pytest.raises(jisph.RunFailed, match=r"non-finite values at step 21 \(t = .*fluid particle\(s\) non-finite "
                                              r"after that step, e.g. .*3 \(last at \[nan, nan\]\)") as e:
        jisph.simulate(solver, st, params, 20, chunk=10)
    assert int(e.value.state.step) == 20 and not e.value.interrupted


def test_a_time_step_above_the_limit_is_rejected_and_a_courant_number_above_one_stops_the_run():
    import pytest

    scene = _small_tank()
    dt = jisph.make_solver(scene, jisph.Config(cfl=0.5)).dt  # at the limit: accepted
    with pytest.raises(ValueError, match=r"time step .* exceeds the stability limit"):
        jisph.make_solver(scene, jisph.Config(dt=1.5 * dt))
    with pytest.raises(ValueError, match=r"Config.cfl must be in \(0, 0.5\]"):
        jisph.Config(cfl=0.8)
    solver = jisph.make_solver(scene, jisph.Config())
    params = jisph.default_params(scene)
    st = solver.init(params)
    h = 1.3 * scene.dx
    st = st.replace(u=st.u.at[5].set(jnp.asarray([0.0, 1.5 * h / solver.dt])))  # 1.5 h per step
    with pytest.raises(jisph.RunFailed, match=r"Courant number .* above 1 at step 1 "):
        jisph.simulate(solver, st, params, 10, chunk=10, speed_limit=None)


def test_config_rejects_a_neighbour_capacity_below_one_and_a_gradient_gain_below_one():
    import pytest

    with pytest.raises(ValueError, match=r"Config.neighbor_capacity must be >= 1, got 0.9"):
        jisph.Config(neighbor_capacity=0.9)
    with pytest.raises(ValueError, match=r"Config.max_gradient_gain must be >= 1 or None, got 0.5"):
        jisph.Config(max_gradient_gain=0.5)


def test_simulate_runs_exactly_the_steps_asked_for():
    """A run of 25 steps in chunks of 10 is 10 + 10 + 5 steps, not 30: a failure after the requested
    end (the 5 mm dam break was kicked at step 4059 of 4039) must not count against the run."""
    scene = _small_tank()
    solver = jisph.make_solver(scene, jisph.Config())
    params = jisph.default_params(scene)
    out, hist = jisph.simulate(solver, solver.init(params), params, 25, chunk=10, snapshot_every=1)
    assert int(out.step) == 25 and len(hist.array("t")) == 25 and len(hist.snapshots) == 3
    np.testing.assert_allclose(hist.snapshots[-1]["t"], 25 * solver.dt, rtol=1e-6)


def test_the_compilation_cache_keeps_a_compiled_program_for_the_next_process(tmp_path):
    """enable_compilation_cache: a first process writes its compiled program to the directory, a
    second one computes the same value with it there; JISPH_COMPILATION_CACHE=off leaves it off."""
    code = ("import jax, jax.numpy as jnp, jisph; ev = []; "
            "jax.monitoring.register_event_listener(lambda name, **kw: ev.append(name)); "
            "d = jisph.enable_compilation_cache(%r, min_compile_seconds=0); "
            "print(d, float(jax.jit(lambda x: jnp.sin(x) * jnp.cos(x) + 2.0)(0.7)), "
            "'/jax/compilation_cache/cache_hits' in ev)")
    env = {k: v for k, v in os.environ.items() if k != "JISPH_COMPILATION_CACHE"}
    run = lambda c, e: subprocess.run([sys.executable, "-c", c], capture_output=True, text=True, check=True, env=e).stdout.split()
    first = run(code % str(tmp_path), env)
    kept = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert first[0] == str(tmp_path) and kept and first[2] == "False"
    second = run(code % str(tmp_path), env)
    assert second[:2] == first[:2] and second[2] == "True"  # the same value, loaded from the cache
    off = run("import jisph; print(jisph.enable_compilation_cache())", {**env, "JISPH_COMPILATION_CACHE": "off"})
    assert off == ["None"]
