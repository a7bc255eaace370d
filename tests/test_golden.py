"""Golden results that pin the step's behaviour across restructuring: final State and stacked
Diagnostics of short runs compared with what the step computed when they were recorded
(tests/golden/*.npz, on the CPU by ``python tests/test_golden.py --record``; re-record only for a
change meant to alter the physics, and say why in the commit). Floating-point fields agree to 1e-5 of
their largest magnitude (a reordered sum moves the last bits, and 40 steps of a dam break carry that
to about 1e-7 m), integer and boolean fields exactly. The float64 gradients wrt h/dx and marker
distance are pinned the same way in tests/test_gradients.py (golden/gradient_still_tank_*.npz,
recorded with that test's loss).

These are regression pins, not physics checks: the physics is asserted against theory, experiment
and finite differences elsewhere (test_hydrostatic, test_dam_break, test_gradients, ...).
On XLA:CPU the same code and compiler settings (tests/conftest.py: XLA_TEST_FLAGS) reproduce them bit
for bit; scatter-adds on GPUs are unordered.
"""
import os
import sys

if __name__ == "__main__":  # recording: under the compiler settings the tests run with
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import conftest  # noqa: F401

import jax
import numpy as np
import pytest

import jisph

GOLDEN = os.path.join(os.path.dirname(__file__), "golden")


def _tank2d(**kw):
    return jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.12, width=0.2, offset=0.3, **kw)


# name -> (scene builder, Config keyword arguments, steps); marker_scale from the treatment's default
CASES = {
    "tank2d_mvmrg": (_tank2d, dict(), 30),
    "tank2d_pseudo_neumann": (_tank2d, dict(boundary="pseudo_neumann"), 30),
    "tank2d_pseudo_neumann_plain_slip_jacobi": (
        _tank2d, dict(boundary={"name": "pseudo_neumann", "marker": "plain"}, walls={"velocity": "slip"},
                      ppe={"preconditioner": "jacobi"}), 30),
    "tank2d_mvmrg_lagged": (_tank2d, dict(boundary={"name": "mvmrg", "lagged": True, "sweeps": 0}), 30),
    "slope2d_mvmrg": (lambda: jisph.scenes.hydrostatic_tank(dim=2, dx=0.02, depth=0.12, width=0.2, slope_deg=60.0),
                      dict(), 30),
    "dam_break2d_10mm": (lambda: jisph.scenes.lobovsky_dam_break(dim=2, dx=0.01, water_height=0.3), dict(), 40),
    "cylinder2d": (lambda: jisph.scenes.obstacle_dam_break(dx=0.02, obstacle="cylinder"), dict(), 40),
    "tank3d": (lambda: jisph.scenes.hydrostatic_tank(dim=3, dx=0.04, depth=0.16, width=0.2, breadth=0.16), dict(), 20),
}
STATE_FIELDS = ("x", "u", "p", "p_wall", "t", "step", "surface")


def _config(kw, **extra):
    return jisph.Config(**{**kw, **extra})


def run_case(name):
    build, kw, n = CASES[name]
    scene = build()
    cfg = _config(kw)
    params = jisph.default_params(scene, boundary=kw.get("boundary", "mvmrg"))
    solver = jisph.make_solver(scene, cfg, params)
    state = solver.reallocate(solver.init(params), params, extra_capacity=8)
    state, diag = jax.jit(lambda s, p: jisph.rollout(solver.step, s, p, n))(state, params)
    out = {f"state.{k}": np.asarray(getattr(state, k)) for k in STATE_FIELDS}
    out.update({f"diag.{k}": np.asarray(v) for k, v in vars(diag).items() if v is not None})
    return out


def _compare(name, got):
    ref = np.load(os.path.join(GOLDEN, f"{name}.npz"))
    assert sorted(ref.files) == sorted(got), f"{name}: fields {sorted(ref.files)} against {sorted(got)}"
    for k in ref.files:
        a, b = ref[k], got[k]
        assert a.shape == b.shape and a.dtype == b.dtype, f"{name}: {k}: {a.shape} {a.dtype} against {b.shape} {b.dtype}"
        if np.issubdtype(a.dtype, np.floating):
            scale = float(np.nanmax(np.abs(a))) if a.size else 0.0
            same = np.allclose(a, b, rtol=0.0, atol=1e-5 * scale, equal_nan=True)
        else:
            same = np.array_equal(a, b)
        if not same:
            diff = np.max(np.abs(a.astype(float) - b.astype(float)))
            raise AssertionError(f"{name}: {k} differs from the golden result (largest difference {diff:.3g})")


@pytest.mark.parametrize("name", list(CASES))
def test_short_runs_are_unchanged(name):
    _compare(name, run_case(name))


def record():
    os.makedirs(GOLDEN, exist_ok=True)
    for name in CASES:
        np.savez(os.path.join(GOLDEN, f"{name}.npz"), **run_case(name))
        print("recorded", name)


if __name__ == "__main__":
    if "--record" in sys.argv:
        record()
