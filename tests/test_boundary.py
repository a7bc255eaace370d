"""The wall treatments (jisph.boundary) simulated against theory, and the protocol used from outside
the package: a treatment defined here, registered, runs through make_solver and a scene file."""
import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import jax
import numpy as np
import pytest

import jisph
from jisph.boundary import BOUNDARIES, PseudoNeumann, register
from jisph.boundary.pseudo_neumann import ExplicitWall
from jisph.geometry import fluid_clearance
from jisph.scenefile import build, load_scene_file
from jisph.sensors import wall_surface_pressure

# The still 2-D tank, 0.2 m deep, dx = 20 mm, 0.6 s. The fluid's bottom sensor (mean over the last
# 0.2 s) against rho g H, H the physical depth, and the floor's wall pressure (State.p_wall of the
# first-layer floor particles of the middle half, carried to their surface points) against the same:
# the corrected markers and the generalised wall are exact for hydrostatics, so both read within the
# lattice's error (docs/results.md, hydrostatic tank: -0.06 % at dx = 10 mm); the seed paper's plain
# pseudo-Neumann marker reads the wall low (its Fig. 7-8; METHOD.md: 2.3-3.0 % low at wall sensors).
TANK = dict(dim=2, dx=0.02, depth=0.2, width=0.2)
FLOOR_WALL = {  # treatment -> (least, largest) floor wall pressure error against rho g H
    "mvmrg": (-0.005, 0.005),
    "pseudo_neumann": (-0.005, 0.005),
    "generalised_wall": (-0.005, 0.005),
    "pseudo_neumann_plain": (-0.10, -0.01),
}


def _treatment(name):
    return PseudoNeumann(marker="plain") if name == "pseudo_neumann_plain" else BOUNDARIES[name]()


def _still_tank(treatment, t_end=0.6):
    scene = jisph.scenes.hydrostatic_tank(**TANK)
    params = jisph.default_params(scene, boundary=treatment)
    solver = jisph.make_solver(scene, jisph.Config(boundary=treatment), params)
    n = int(math.ceil(t_end / solver.dt / 50)) * 50
    state, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=50, snapshot_every=0)
    return scene, solver, state, hist


@pytest.mark.parametrize("name", list(FLOOR_WALL))
def test_each_treatment_holds_the_still_tank_at_its_documented_error(name):
    scene, solver, state, hist = _still_tank(_treatment(name))
    t = hist.array("t")
    late = t > t[-1] - 0.2
    rho_g_h = scene.rho0 * 9.81 * scene.info["depth"]
    bottom = float(np.mean(hist.array("sensors")[late, 0])) / rho_g_h - 1.0
    w, dx = solver.walls, scene.dx
    floor = (w.depth <= dx) & (w.normal[:, 1] > 0.999) & (np.abs(w.x[:, 0] - 0.1) < 0.05)
    p_floor = wall_surface_pressure(np.asarray(state.p_wall)[floor], w.depth[floor], w.normal[floor], scene.rho0,
                                    scene.gravity)
    wall = float(np.mean(p_floor)) / rho_g_h - 1.0
    lo, hi = FLOOR_WALL[name]
    assert lo < wall < hi and abs(bottom) < 0.005, f"{name}: floor wall {100 * wall:+.2f} %, bottom {100 * bottom:+.2f} %"
    x, p = np.asarray(state.x), np.asarray(state.p)
    ref = scene.rho0 * 9.81 * (scene.info["surface_y"] - x[:, 1])
    assert np.sqrt(np.mean((p - ref) ** 2)) / rho_g_h < 0.01  # every particle
    assert hist.array("max_speed")[late].max() < 0.05  # m/s, against sqrt(2 g H) = 2 m/s
    assert np.all(fluid_clearance(scene.shapes, x) > -1e-6) and len(x) == scene.n_fluid
    assert np.all(hist.array("cg_residual") < 1e-3)


# MVMRG by default; the other treatments' dam breaks under -m slow (their still tanks run above)
@pytest.mark.parametrize("name", [n if n == "mvmrg" else pytest.param(n, marks=pytest.mark.slow) for n in sorted(BOUNDARIES)])
def test_each_treatment_runs_a_short_dam_break_behind_the_ritter_front(name):
    """The 2-D Lobovsky dam break without gate, dx = 20 mm, to t* = 1.5: finite, no particle inside a
    solid, and the front behind the shallow-water (Ritter) front x0 + 2 sqrt(gH) t, which neglects
    the vertical acceleration of the collapsing column and the bed's friction, but past half its run
    (measured at this resolution: 0.56 of Ritter's run under each treatment)."""
    H = 0.3
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=0.02, water_height=H, gate_speed=None)
    treatment = BOUNDARIES[name]()
    params = jisph.default_params(scene, boundary=treatment)
    solver = jisph.make_solver(scene, jisph.Config(boundary=treatment, h_over_dx_max=1.4), params)
    T = scene.info["time_scale"]
    n = int(math.ceil(1.5 * T / solver.dt / 50)) * 50
    state, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=50, snapshot_every=0)
    x = np.asarray(state.x)
    assert np.all(np.isfinite(x)) and np.all(fluid_clearance(scene.shapes, x) > -1e-6)
    x0 = float(np.max(scene.fluid_x[:, 0]))
    ritter = 2.0 * math.sqrt(9.81 * H) * float(state.t)
    run = float(np.max(x[:, 0])) - x0
    assert 0.5 * ritter < run < ritter, (run, ritter)


# ---------------------------------------------------------------------------------------------------- the protocol

@register
@dataclass(frozen=True)
class SurfaceMarkerExplicit(ExplicitWall):
    """A treatment defined outside the package: explicit wall values from the corrected marker, with
    the marker on the wall surface by default (pseudo-Neumann's solve with MVMRG's marker)."""

    plain: bool = False

    name: ClassVar[str] = "test_surface_marker_explicit"
    default_marker_scale: ClassVar[float] = 1.0

    def wall_pressure(self, inputs, p):
        return inputs.marker_pressure(p, self.plain)


def test_a_treatment_registered_outside_the_package_runs_through_make_solver_and_a_scene_file(tmp_path):
    f = tmp_path / "tank.toml"
    f.write_text('scene = "hydrostatic"\nend_time = 0.1\n[parameters]\ndx = 0.02\ndepth = 0.12\nwidth = 0.2\n'
                 '[config]\nboundary = "test_surface_marker_explicit"\n')
    spec = load_scene_file(str(f))
    assert spec.config.boundary == SurfaceMarkerExplicit() and spec.params["marker_scale"] == 1.0
    solver, params = build(spec)
    run = jax.jit(lambda s, p: jisph.rollout(solver.step, s, p, 20))
    state, diag = run(solver.reallocate(solver.init(params), params), params)
    # the same solve and marker as pseudo-Neumann at marker_scale 1: the same numbers, bit for bit
    ref_solver = jisph.make_solver(spec.scene, dataclasses.replace(spec.config, boundary=PseudoNeumann()), params)
    ref, _ = jax.jit(lambda s, p: jisph.rollout(ref_solver.step, s, p, 20))(
        ref_solver.reallocate(ref_solver.init(params), params), params)
    np.testing.assert_array_equal(np.asarray(state.p), np.asarray(ref.p))
    np.testing.assert_array_equal(np.asarray(state.x), np.asarray(ref.x))
    assert bool(np.all(diag.finite))
    with pytest.raises(ValueError, match="no option 'sweeps'"):
        jisph.Config(boundary={"name": "test_surface_marker_explicit", "sweeps": 1})


def test_a_treatment_must_be_a_frozen_dataclass_with_the_protocol():
    class NotADataclass:
        name = "x"

    with pytest.raises(TypeError, match="frozen dataclass"):
        register(NotADataclass)

    @dataclass(frozen=True)
    class NoSolve:
        name: ClassVar[str] = "y"
        default_marker_scale: ClassVar[float] = 1.0

    with pytest.raises(TypeError, match="'wall_diagonal'"):
        register(NoSolve)
    assert "y" not in BOUNDARIES


@pytest.mark.parametrize("dim", [2, 3])
def test_the_mirror_point_fit_is_exact_for_a_linear_field(dim):
    """walls.marker_linear (the closed-form Schur-complement solve of the weighted linear fit at each
    wall particle's mirror point) returns a linear field's value and slope there, to round-off, at
    every wet marker of a tank 0.3 dx off the grid; the ridge is off (it pulls the slope to 0)."""
    from jax import numpy as jnp

    from jisph import walls as wl
    from jisph.kernels import get_kernel

    with jax.enable_x64(True):
        dx = 0.05
        scene = jisph.scenes.hydrostatic_tank(dim=dim, dx=dx, offset=0.3)
        params = jisph.default_params(scene)
        solver = jisph.make_solver(scene, jisph.Config(dtype="float64"), params)
        state = solver.init(params)
        geom = wl.WallGeometry(scene, solver.walls, dx, jnp.float64)
        x = state.x
        pts = jnp.concatenate([x, geom.x0])
        n_f, n_w = scene.n_fluid, geom.n
        kernel, h = get_kernel(solver.config.kernel, dim), 1.3 * dx
        table = wl.wall_table(state.nbrs, x, pts, n_f, n_w, kernel, h, geom.volume)
        xm = geom.markers(geom.x0, 2.0)
        mk = wl.markers(table, xm, kernel, h, dx**dim, dx, 0.5)
        A = jnp.asarray(np.arange(1.0, 1.0 + dim * dim).reshape(dim, dim) / 7.0)
        c = jnp.arange(dim) + 0.5
        value, slope = wl.marker_linear(mk, table, x @ A.T + c, dx, ridge=0.0, slope=True)
        wet = ~np.asarray(mk.dry)
        assert wet.sum() > 10
        np.testing.assert_allclose(np.asarray(value)[wet], np.asarray(xm @ A.T + c)[wet], atol=1e-9)
        np.testing.assert_allclose(np.asarray(slope)[wet], np.broadcast_to(np.asarray(A.T), (int(wet.sum()), dim, dim)),
                                   atol=1e-8)
