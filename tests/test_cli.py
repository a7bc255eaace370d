"""The ``jisph`` command line, in-process: scenes, a tiny run to files, plots, errors; and the pieces of
jisph.driver it uses (chunk choice, walls in the snapshots, the progress line, a failed run)."""
import io as _io
import math
import os
import types

import numpy as np
import pytest

import jisph
from jisph import driver
from jisph.cli import main
from jisph.io import read_run, read_sensors_csv
from jisph.scenefile import build, load_scene_file

from conftest import run_interrupted

DEPTH = 0.2
END = 0.05
SENSOR_INTERVAL = 0.013
TINY = ["parameters.dx=0.05", f"parameters.depth={DEPTH}", "parameters.width=0.2", f"end_time={END}",
        "output_interval=0.025", f"sensor_interval={SENSOR_INTERVAL}"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("cli") / "run")
    # the scene after --set (which takes several values) is still found
    rc = main(["run", "--set", *TINY, "hydrostatic", "--out", out, "--quiet"])
    assert rc == 0
    return out


def test_scenes_lists_the_scenes_config_and_effects(capsys):
    assert main(["scenes"]) == 0
    out = capsys.readouterr().out
    for word in ("hydrostatic", "lobovsky", "water_height", "gate_speed", "boundary", "h_over_dx_max",
                 "laminar_viscosity", "particle_shifting", "relaxation_time"):
        assert word in out


@pytest.mark.xdist_group("cli_tiny_run")  # shares the module fixture tiny_run (pyproject: --dist loadgroup)
def test_run_writes_the_files(tiny_run):
    for f in ("run.h5", "run.xdmf", "sensors.csv", "scene.toml"):
        assert os.path.getsize(os.path.join(tiny_run, f)) > 0
    # the copied scene file reproduces the run's scene
    spec = load_scene_file(os.path.join(tiny_run, "scene.toml"))
    assert spec.scene.dx == pytest.approx(0.05) and spec.end_time == pytest.approx(END)


@pytest.mark.xdist_group("cli_tiny_run")
def test_run_output_has_fluid_and_walls_and_sampled_sensors(tiny_run):
    run = read_run(tiny_run)
    meta = run["metadata"]
    assert meta["status"] == "completed" and meta["scene"] == "hydrostatic"
    snaps = run["snapshots"]
    assert snaps[0]["t"] == 0.0 and snaps[-1]["t"] >= END - 1e-6 and len(snaps) >= 3
    n_fluid = jisph.scenes.hydrostatic_tank(dx=0.05, depth=DEPTH, width=0.2).n_fluid
    for s in snaps:
        assert np.sum(s["kind"] == 0) == n_fluid
        assert np.sum(s["kind"] == 1) == meta["n_wall"] > 0
        assert np.all(np.isfinite(s["p"]))
    walls = snaps[-1]["kind"] == 1
    assert np.max(snaps[-1]["p"][walls]) > 0  # wall pressure written for the last snapshot
    sens = run["sensors"]
    assert sens["names"] == ["bottom"]
    t, dt = sens["t"], meta["dt"]
    # one sample every sensor_interval (to the step), covering the run
    assert np.all(np.abs(np.diff(t) - SENSOR_INTERVAL) <= 0.5 * dt + 1e-9)
    assert t[0] <= SENSOR_INTERVAL + dt and t[-1] >= END - SENSOR_INTERVAL
    assert len(t) == sens["p"].shape[0] >= math.floor(END / SENSOR_INTERVAL)
    names, tc, pc = read_sensors_csv(tiny_run)
    assert names == ["bottom"] and np.allclose(tc, t) and np.allclose(pc, sens["p"])
    # still water: the bottom sensor reads rho g depth
    rho_g_h = 997.0 * 9.81 * DEPTH
    assert abs(np.mean(sens["p"][:, 0]) / rho_g_h - 1) < 0.10
    assert meta["parameters"]["dx"] == 0.05 and meta["config"]["boundary"]["name"] == "mvmrg"
    assert "scene = \"hydrostatic\"" in meta["scene_toml"]


@pytest.mark.xdist_group("cli_tiny_run")
def test_plot_writes_the_figures(tiny_run, capsys):
    assert main(["plot", tiny_run]) == 0
    for f in ("sensors.png", "snapshots.png", "speed.png"):
        with open(os.path.join(tiny_run, f), "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    assert main(["plot", os.path.join(tiny_run, "nothing_here")]) != 0
    # the hydrostatic theory line: rho g H_v at the bottom sensor (H_v the depth the water settles to)
    from jisph.io import read_run
    from jisph.plotting import _hydrostatic_theory

    meta = read_run(tiny_run)["metadata"]
    ref = _hydrostatic_theory(meta, ["bottom"])["bottom"]
    assert ref == pytest.approx(997.0 * 9.81 * meta["scene_info"]["depth_volume"], rel=1e-9)


def test_impact_peaks_above_the_axis_are_marked():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from jisph.plotting import mark_clipped

    t = np.linspace(0.0, 7.0, 701)
    p = 0.5 + 4.0 * np.exp(-((t - 2.5) / 0.02) ** 2) + 3.5 * np.exp(-((t - 5.0) / 0.02) ** 2)  # two impacts
    fig, ax = plt.subplots()
    assert mark_clipped(ax, t, p, 3.0) == 2
    assert mark_clipped(ax, t, np.minimum(p, 2.9), 3.0) == 0
    labels = [tx.get_text() for tx in ax.texts]
    assert labels == ["4.5", "4"]  # the highest first, each with its value
    plt.close(fig)


def test_bad_set_exits_nonzero_naming_the_key(capsys, tmp_path):
    rc = main(["run", "hydrostatic", "--set", "end_time=0.1", "parameters.dxx=0.05", "--out", str(tmp_path / "x")])
    assert rc != 0
    assert "parameters.dxx" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "x")  # nothing was run
    assert main(["run", "hydrostatic", "--set", "end_time", "--out", str(tmp_path / "y")]) != 0
    assert "end_time" in capsys.readouterr().err


def test_a_moving_gate_moves_in_the_snapshots():
    spec = load_scene_file("lobovsky", ["parameters.dx=0.04", "end_time=0.1"])
    solver, params = build(spec)
    n = spec.scene.n_fluid
    fluid = dict(x=spec.scene.fluid_x, u=spec.scene.fluid_u, p=spec.scene.fluid_p)
    s0 = driver.snapshot_with_walls(solver, dict(t=0.0, **fluid))
    s1 = driver.snapshot_with_walls(solver, dict(t=0.05, **fluid))
    gate = np.asarray(solver.walls.body) == 1
    assert gate.any()
    lift = s1["x"][n:][gate, 1] - s0["x"][n:][gate, 1]
    np.testing.assert_allclose(lift, 4.53 * 0.05, rtol=1e-5)
    np.testing.assert_allclose(s1["u"][n:][gate, 1], 4.53, rtol=1e-6)
    np.testing.assert_array_equal(s1["x"][n:][~gate], s0["x"][n:][~gate])  # the tank stays


def test_choose_chunks():
    for dt, end, out in [(2.4e-3, 1.0, 0.1), (2.4e-3, 1.0, 0.3), (3e-4, 1.2242, 0.02), (6.5e-3, 0.05, 0.025),
                         (1e-4, 1.0, 0.5), (1e-5, 10.0, 0.013), (1e-3, 0.5, 2.0)]:
        n, chunk, every = driver.choose_chunks(dt, end, out)
        run_steps = -(-n // chunk) * chunk
        assert 1 <= chunk <= 200 and every >= 1
        assert run_steps * dt >= end - 1e-12  # the run reaches end_time ...
        assert run_steps * dt <= end * 1.02 + dt  # ... without running far past it
        if out < end:  # the snapshots come about every output_interval
            assert abs(every * chunk * dt - out) <= 0.05 * out + dt


def test_progress_line_rewrites_itself_on_a_terminal():
    class Tty(_io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    p = driver.Progress(end_time=1.0, dt=0.01, n_steps=100, stream=stream)
    for k, el in ((10, 5.0), (20, 6.0)):  # the first chunk includes the compilation
        st = types.SimpleNamespace(step=k, t=k * 0.01)
        p(st, types.SimpleNamespace(cg_iterations=np.array([10, 20])), el)
    p.close()
    text = stream.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n")
    last = text.split("\r")[-1]
    assert "t = 0.2000 s" in last and "20.0 %" in last and "CG  15.0" in last
    assert "10.0 steps/s" in last and "ETA 0:00:08" in last  # 10 steps in the last second; 80 to go


def test_progress_rates_start_after_the_first_chunk_which_compiles():
    stream = _io.StringIO()
    p = driver.Progress(end_time=1.0, dt=0.01, n_steps=100, stream=stream, start_step=60)
    p.log_every = 0.0
    p(types.SimpleNamespace(step=70, t=0.7), types.SimpleNamespace(cg_iterations=np.array([10])), 5.0)
    first = stream.getvalue()
    assert "steps/s" not in first and "ETA after the next chunk" in first  # its time is mostly the compilation
    p(types.SimpleNamespace(step=80, t=0.8), types.SimpleNamespace(cg_iterations=np.array([10])), 10.0)
    assert "2.0 steps/s" in stream.getvalue() and "ETA 0:00:10" in stream.getvalue()  # 10 steps in 5 s; 20 to go


def test_failed_run_keeps_its_output_and_exits_nonzero(monkeypatch, tmp_path, capsys):
    seen = {}

    def failing_simulate(solver, state, params, n_steps, chunk=100, snapshot_every=1, progress=None, speed_limit=3.0,
                         checkpoint=None):
        seen["speed_limit"] = speed_limit
        hist = jisph.History()
        hist.snapshots.append(dict(t=0.01, x=np.asarray(state.x), u=np.asarray(state.u), p=np.asarray(state.p)))
        last = state.replace(t=state.t + 0.02)
        raise jisph.RunFailed("non-finite values at step 4 (t = 0.03 s); output kept up to t = 0.02 s", hist, last)

    monkeypatch.setattr(driver, "simulate", failing_simulate)
    out = str(tmp_path / "failed")
    rc = main(["run", "hydrostatic", "--set", *TINY, "speed_limit=7", "--out", out, "--quiet"])
    assert rc == 1 and seen["speed_limit"] == 7.0  # the scene file's speed limit reaches the run
    assert "non-finite values at step 4" in capsys.readouterr().err
    run = read_run(out)
    assert run["metadata"]["status"] == "failed" and "non-finite" in run["metadata"]["error"]
    assert [round(s["t"], 6) for s in run["snapshots"]] == [0.0, 0.01, 0.02]
    assert all(np.any(s["kind"] == 1) for s in run["snapshots"])
    assert os.path.isfile(os.path.join(out, "scene.toml"))


@pytest.mark.slow  # a gradient compile; jisph.calibrate itself is tested in test_calibrate.py
def test_calibrate_fits_writes_history_and_a_loadable_fitted_scene_file(tmp_path, capsys):
    """Two adam iterations on the tiny tank against a bottom-pressure trace rho g (depth): the command
    runs, writes its files, and fitted.toml is a scene file carrying the best parameters."""
    spec = load_scene_file("hydrostatic", TINY)
    rho_g_d = spec.scene.rho0 * 9.81 * DEPTH
    data = tmp_path / "bottom.csv"
    np.savetxt(data, np.c_[np.linspace(0, END, 20), np.full(20, rho_g_d)], delimiter=",")
    out = str(tmp_path / "cal")
    rc = main(["calibrate", "hydrostatic", f"bottom={data}", "--set", *TINY, "--fit", "h_over_dx=1.1:1.5",
               "--iterations", "2", "--out", out, "--quiet"])
    assert rc == 0
    for f in ("history.csv", "calibration.json", "fitted.toml", "before_after.png"):
        assert os.path.isfile(os.path.join(out, f)), f
    rows = np.genfromtxt(os.path.join(out, "history.csv"), delimiter=",", names=True)
    assert len(rows) == 3 and np.all(np.isfinite(rows["dloss_d_h_over_dx"]))
    fitted = load_scene_file(os.path.join(out, "fitted.toml"))
    k = int(np.argmin(rows["loss"]))
    np.testing.assert_allclose(fitted.params["h_over_dx"], rows["h_over_dx"][k], rtol=1e-6)
    # the landscape before a fit: its table per fitted parameter, and no fit with --landscape-only
    land = str(tmp_path / "land")
    rc = main(["calibrate", "hydrostatic", f"bottom={data}", "--set", *TINY, "--fit", "h_over_dx=1.1:1.5",
               "--landscape", "3", "--landscape-only", "--out", land, "--quiet"])
    assert rc == 0 and not os.path.exists(os.path.join(land, "fitted.toml"))
    text = open(os.path.join(land, "landscape.md")).read()
    assert "h_over_dx: 3 values in [1.1, 1.5]" in text and text.count("\n| 1.") == 3
    # the same with the smoothed derivative: the loss-noise and trend columns, the estimator named
    rc = main(["calibrate", "hydrostatic", f"bottom={data}", "--set", *TINY, "--fit", "h_over_dx=1.1:1.5",
               "--landscape", "3", "--landscape-only", "--smoothing", "0.1", "--samples", "2", "--out", land + "2", "--quiet"])
    text = open(os.path.join(land + "2", "landscape.md")).read()
    assert rc == 0 and "loss noise" in text and "landscape trend" in text and "smoothed over 0.1 of the span" in text


def test_calibrate_rejects_bad_arguments_with_the_problem_named(tmp_path, capsys):
    data = tmp_path / "d.csv"
    np.savetxt(data, np.c_[np.linspace(0, END, 5), np.zeros(5)], delimiter=",")
    cases = [(["--fit", "dx=0:1"], "cannot fit 'dx'"), (["--fit", "h_over_dx=1.1:1.9"], "h_over_dx_max"),
             (["--fit", "h_over_dx=1.1"], "PATH=LO:HI"), (["--loss", "impact"], "needs --window"),
             (["--landscape", "2"], "at least 3 values"), (["--landscape-only"], "go with --landscape K"),
             (["--smoothing", "0.7"], "--smoothing must be in (0, 0.5]"), (["--smoothing", "0.1", "--samples", "5"], "--samples must be an even"),
             (["--smoothing", "0.1", "--samples", "2", "--fit", "h_over_dx=1.1:1.4", "marker_scale=0.5:1.5"], "needs at least 4")]
    for extra, msg in cases:
        assert main(["calibrate", "hydrostatic", f"bottom={data}", "--set", *TINY, *extra, "--quiet"]) == 2
        assert msg in capsys.readouterr().err
    assert main(["calibrate", "hydrostatic", f"wall={data}", "--set", *TINY, "--quiet"]) == 2
    assert "sensors are ['bottom']" in capsys.readouterr().err


def test_run_without_a_scene_says_so(capsys):
    assert main(["run", "--set", "end_time=1", "--quiet"]) == 2
    assert "give one SCENE_OR_FILE" in capsys.readouterr().err


RESUME = ["parameters.dx=0.04", "end_time=0.2", "output_interval=0.05", "sensor_interval=0.01"]


def test_an_interrupted_run_resumes_to_the_result_of_an_uninterrupted_one(tmp_path, capsys):
    """A 2-D dam break (the gate lifting) stopped by Ctrl-C after t = 0.1 s keeps its output and a
    checkpoint; `jisph run --resume DIR` then ends where the uninterrupted run ends, bit for bit."""
    whole = str(tmp_path / "whole")
    assert main(["run", "lobovsky", "--set", *RESUME, "--out", whole, "--quiet"]) == 0
    assert not os.path.exists(os.path.join(whole, driver.CHECKPOINT))  # removed on completion

    spec = load_scene_file("lobovsky", RESUME)
    cut = str(tmp_path / "cut")
    assert run_interrupted(spec, cut).interrupted and os.path.exists(os.path.join(cut, driver.CHECKPOINT))
    part = read_run(cut)
    assert part["metadata"]["status"] == "interrupted" and 0.1 < part["snapshots"][-1]["t"] < 0.2

    assert main(["run", "--resume", cut, "--quiet"]) == 0
    a, b = read_run(whole), read_run(cut)
    assert [s["t"] for s in a["snapshots"]] == [s["t"] for s in b["snapshots"]]
    for sa, sb in zip(a["snapshots"], b["snapshots"]):
        np.testing.assert_array_equal(sa["x"], sb["x"])
        np.testing.assert_array_equal(sa["p"], sb["p"])
    np.testing.assert_array_equal(a["sensors"]["p"], b["sensors"]["p"])
    assert a["metadata"]["steps"] == b["metadata"]["steps"] and b["metadata"]["status"] == "completed"
    assert not os.path.exists(os.path.join(cut, driver.CHECKPOINT))
    # nothing left to resume, and --resume takes no scene
    assert main(["run", "--resume", cut, "--quiet"]) == 2
    assert "no checkpoint.npz" in capsys.readouterr().err
    assert main(["run", "lobovsky", "--resume", cut]) == 2


def test_an_adaptive_run_ends_on_its_end_time_samples_its_sensors_in_time_and_resumes_bit_for_bit(tmp_path):
    """`config.time_step.adaptive = true` in a scene file: the gated dam break at dx 40 mm to 0.2 s
    ends at 0.2 s, its sensors sampled at the first step at or after each 0.01 s, its steps' range
    in the metadata; stopped after 0.1 s and resumed, it ends as the uninterrupted run, bit for bit."""
    sets = RESUME + ["config.time_step.adaptive=true"]
    whole = str(tmp_path / "whole")
    assert main(["run", "lobovsky", "--set", *sets, "--out", whole, "--quiet"]) == 0
    a = read_run(whole)
    meta = a["metadata"]
    assert meta["adaptive_time_step"] and meta["t_end"] == pytest.approx(0.2, rel=1e-5)
    assert meta["dt"] < meta["dt_max"] <= 2.0 * meta["dt"] * (1 + 1e-5)  # the flow is slower than the scale
    t = a["sensors"]["t"]
    k = np.floor(t / 0.01 + 1e-6)
    assert np.all(np.diff(k) == 1) and k[0] == 0 and k[-1] == 20  # one sample per interval
    assert np.all(t - 0.01 * k < meta["dt_max"] * (1 + 1e-5) + 1e-9)  # the first step at or after it

    cut = str(tmp_path / "cut")
    run_interrupted(load_scene_file("lobovsky", sets), cut)
    assert main(["run", "--resume", cut, "--quiet"]) == 0
    b = read_run(cut)
    assert [s["t"] for s in a["snapshots"]] == [s["t"] for s in b["snapshots"]]
    np.testing.assert_array_equal(a["snapshots"][-1]["x"], b["snapshots"][-1]["x"])
    np.testing.assert_array_equal(a["sensors"]["p"], b["sensors"]["p"])
