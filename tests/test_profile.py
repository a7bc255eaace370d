"""The step's stages are named in its compiled program, and experiments/profile_step.py sums a traced
chunk's thunk time by them."""
import importlib.util
import os

import jax
import jax.numpy as jnp
import pytest

import jisph
from jisph.run import make_chunk
from jisph.step import STAGES, Stages

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _profile_module():
    spec = importlib.util.spec_from_file_location("profile_step", os.path.join(ROOT, "experiments", "profile_step.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _dam_break():
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=0.04, water_height=0.3)
    params = jisph.default_params(scene)
    solver = jisph.make_solver(scene, jisph.Config(h_over_dx_max=1.4), params)
    return solver, solver.init(params), params


def test_every_stage_is_named_in_the_compiled_step():
    solver, state, params = _dam_break()
    text = jax.jit(solver.step).lower(state, params).as_text(debug_info=True)
    missing = [s for s in STAGES if f"stage_{s}/" not in text]
    assert not missing, f"stages without an operation in the lowered step: {missing}"


def test_stages_reject_unknown_names_and_close_on_an_error():
    with pytest.raises(ValueError, match="unknown stage 'solver'"):
        Stages()("solver")
    with pytest.raises(RuntimeError):
        with Stages() as stage:
            stage("solve")
            raise RuntimeError("inside a stage")
    # the scope was closed: a later trace is not named under it
    text = jax.jit(lambda v: jnp.sin(v) * 2.0).lower(jnp.ones(3)).as_text(debug_info=True)
    assert "stage_solve" not in text


def test_the_profile_sums_a_traced_chunk_by_stage(tmp_path):
    prof = _profile_module()
    solver, state, params = _dam_break()
    run = make_chunk(solver.step, 3)
    state, _ = jax.block_until_ready(run(state, params))  # compiled, and a few steps into the run
    by_stage, by_op = prof.profile_chunk(run, state, params, 3, str(tmp_path / "trace"))
    total = sum(by_stage.values())
    assert total > 0
    assert by_stage["solve"] > 0 and by_stage["neighbours"] > 0 and by_stage["pairs"] > 0, dict(by_stage)
    # almost every thunk is attributed to a stage (the chunk's own loop and copies are not); a
    # thunk's time swells when the other worker takes its core, so each stage's least of two traces
    again, _ = prof.profile_chunk(run, state, params, 3, str(tmp_path / "again"))
    least = {k: min(by_stage.get(k, 0.0), again.get(k, 0.0)) for k in set(by_stage) | set(again)}
    assert least.get("(outside)", 0.0) < 0.2 * sum(least.values()), (dict(by_stage), dict(again))
    assert set(by_stage) <= set(STAGES) | {"(outside)"}
    assert abs(sum(sum(c.values()) for c in by_op.values()) - total) < 1e-6 * total
