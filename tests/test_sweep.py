"""Batched sweeps (jisph.sweep): vmap over parameter sets, sharded over two (forced) CPU devices,
agree with separate unbatched runs."""
import os
import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import jax, numpy as np, jisph
    from jisph.sweep import sweep, unstack
    assert len(jax.devices()) == 2, jax.devices()
    scene = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.12, width=0.2)
    solver = jisph.make_solver(scene, jisph.Config())
    sets = [jisph.default_params(scene, h_over_dx=h) for h in (1.2, 1.3, 1.45)]  # 3 on 2 devices: padded
    states, diags = sweep(solver, sets, 30)
    assert states.x.shape[0] == 3 and diags.max_speed.shape == (3, 30)
    print("sharding", states.x.sharding)
    run = jax.jit(lambda st, prm: jisph.rollout(solver.step, st, prm, 30))  # one compilation for the three
    for k, prm in enumerate(sets):
        ref, dref = run(solver.init(prm, extra_capacity=16), prm)
        np.testing.assert_allclose(np.asarray(states.x[k]), np.asarray(ref.x), rtol=0, atol=1e-6)
        np.testing.assert_allclose(np.asarray(states.p[k]), np.asarray(ref.p), rtol=1e-4, atol=1e-2)
        np.testing.assert_allclose(np.asarray(diags.sensors[k]), np.asarray(dref.sensors), rtol=1e-4, atol=1e-2)
    # the members differ: h/dx changes the bottom pressure
    assert abs(float(diags.sensors[0, -1, 0]) - float(diags.sensors[2, -1, 0])) > 1.0
    print("OK")
""")


def test_sharded_sweep_matches_unbatched_runs():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]
    assert "OK" in out.stdout
