"""Runs against exact solutions, short and small: the Taylor-Green vortex (periodic box, no free
surface; experiments/taylor_green.py runs it by resolution) and the start-up of Poiseuille flow
between walls off the grid (experiments/poiseuille.py)."""
import pytest
import jax.numpy as jnp
import numpy as np

import jisph
from jisph import exact


def test_taylor_green_decays_at_the_exact_rate():
    """n = 50 (2500 particles), Re 100, to t = 1 L/U: the kinetic energy's decay rate within 5 % of
    8 pi^2 nu / L^2 and the velocity within 5 % (L2) of the exact field at the particles (measured:
    -1.6 %, 1.7 %). The window is the whole t = 1: the start-up from the lattice first gains kinetic
    energy (+6 % over the exact at t 0.2 at this n, docs/results.md), so a shorter one reads low."""
    sc = jisph.scenes.taylor_green(n=50)
    prm = jisph.default_params(sc, relaxation_time=0.1)
    solver = jisph.make_solver(sc, jisph.Config(ppe={"preconditioner": "jacobi"}), prm)
    s0 = solver.init(prm)
    steps = int(round(1.0 / solver.dt))
    s, hist = jisph.simulate(solver, s0, prm, steps, chunk=steps)
    assert int(np.max(hist.array("n_surface"))) == 0  # a closed domain: no free-surface rows
    assert not any("free-surface" in w for w in hist.warnings)  # and no warning that it has none
    assert 0.0 < hist.compile_time < hist.wall_time
    nu, t = sc.info["nu"], float(s.t)
    ke = lambda st: float(jnp.mean(jnp.sum(st.u**2, -1)))
    rate = -0.5 * np.log(ke(s) / ke(s0)) / t
    assert abs(rate / exact.taylor_green_decay_rate(nu=nu) - 1) < 0.05
    u_ex, _ = exact.taylor_green(np.asarray(s.x), t, nu=nu)
    assert np.sqrt(np.sum((np.asarray(s.u) - u_ex) ** 2) / np.sum(u_ex**2)) < 0.05
    # the particles stay in the box
    assert float(jnp.min(s.x)) >= 0.0 and float(jnp.max(s.x)) < 1.0


@pytest.mark.parametrize("offset", [0.0, 0.3])
def test_poiseuille_start_up_follows_the_series_with_the_walls_off_the_grid(offset):
    """20 particles across, periodic along x, to t = 0.1 s (the centreline at 61 % of its steady
    speed): the profile within 1 % of U of the exact series at every particle layer, on the grid and
    0.3 dx off it (measured: RMS 0.18 % both; before the viscous wall term moved onto the wall
    images, 0.3 dx off the grid read 2 % at t 0.1 s and 1.7 % at rest, 40 across)."""
    sc = jisph.scenes.poiseuille(n=20, offset=offset)
    prm = jisph.default_params(sc)
    solver = jisph.make_solver(sc, jisph.Config(ppe={"preconditioner": "jacobi"}), prm)
    n = int(round(0.1 / solver.dt))
    s, _ = jisph.simulate(solver, solver.init(prm), prm, n, chunk=n)
    U = sc.info["speed"]
    y, u = np.asarray(s.x)[:, 1], np.asarray(s.u)
    ue = exact.poiseuille(y, float(s.t), sc.info["width"], sc.info["force"], sc.info["nu"])
    layer = np.round(y / sc.dx - 0.5).astype(int)
    worst = max(abs(u[layer == k, 0].mean() - ue[layer == k].mean()) / U for k in range(20))
    assert worst < 0.01
    assert np.max(np.abs(u[:, 1])) < 0.01 * U  # no flow across the channel
    assert 0.55 < ue.max() / U < 0.65  # still starting up
