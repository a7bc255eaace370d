"""Every input refused or accepted on purpose (jisph.validate): real inputs through ``jisph run`` and
``jisph calibrate``, one group per way a wrong input used to go wrong. Each refusal exits 2 with one
line naming the key, before anything is compiled, and leaves no output folder."""
import os
import warnings

import numpy as np

import pytest

from jisph import cli, driver, validate
from jisph.scenefile import load_scene_file

LOB = os.path.join(os.path.dirname(__file__), "..", "scenes", "lobovsky_H300_2d.toml")


def refused(capsys, tmp_path, args, *words, out=True):
    """Run ``jisph ARGS`` (with --out in tmp_path unless ``out`` is False); assert exit 2, one error
    line holding every word, no traceback and no output folder."""
    dest = tmp_path / "out"
    argv = list(args) + (["--out", str(dest)] if out else [])
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not dest.exists()
    return lines[0]


HS = ["run", "hydrostatic", "--set", "end_time=0.01"]


# --- inputs that raised a traceback ------------------------------------------------------------------

def test_an_output_path_that_cannot_be_a_directory_is_refused(capsys, tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    refused(capsys, tmp_path, HS + ["--out", str(f)], "--out", "exists and is not a directory", out=False)
    refused(capsys, tmp_path, HS + ["--out", str(f / "below")], "--out", "cannot be a directory", out=False)
    refused(capsys, tmp_path, ["calibrate", LOB, "x=y.csv", "--out", str(f)], "--out", out=False)


def test_a_particle_count_beyond_the_memory_is_refused_before_numpy_allocates_it(capsys, tmp_path):
    refused(capsys, tmp_path, HS + ["parameters.dx=1e-7"], "parameters.dx", "Use a larger dx")
    # a count the lattice holds but the step would not (3-D, 4.7 M particles: about 220 GiB)
    if validate.available_memory() < 100 * 2**30:
        refused(capsys, tmp_path, HS + ["parameters.dim=3", "parameters.dx=0.0015"], "dx 0.0015 m", "GiB")


def test_a_run_whose_step_count_does_not_fit_is_refused(capsys, tmp_path):
    refused(capsys, tmp_path, ["run", "hydrostatic", "--set", "end_time=1e9"], "end_time", "steps")


def test_a_zero_slope_is_refused_not_divided_by(capsys, tmp_path):
    refused(capsys, tmp_path, HS + ["parameters.slope_deg=0"], "parameters.slope_deg", "(0, 90]")


# --- inputs that ran and gave a wrong answer with exit 0 ---------------------------------------------

@pytest.mark.parametrize("key", ["effects.laminar_viscosity.nu=-1e-6", "effects.particle_shifting.coefficient=-0.1",
                                 "effects.sps_turbulence.smagorinsky=-0.1", "effects.particle_collision.min_distance=-1",
                                 "effects.inelastic_collision.restitution=2", "parameters.shifting=-0.1",
                                 "parameters.rho0=-997", "parameters.offset=5"])
def test_a_coefficient_outside_its_range_is_refused_naming_it(capsys, tmp_path, key):
    refused(capsys, tmp_path, HS + [key], key.split("=")[0], "must be")


def test_gate_speed_zero_is_refused_with_what_to_write(capsys, tmp_path):
    refused(capsys, tmp_path, ["run", LOB, "--set", "parameters.gate_speed=0", "parameters.dx=0.02"],
            "gate_speed", '"none"')


def test_a_legal_value_outside_the_verified_range_warns_naming_it(tmp_path):
    spec = load_scene_file("hydrostatic", ["end_time=0.01", "params.marker_scale=100", "parameters.dx=0.02"])
    *_, msgs, _ = driver.prepare(spec)  # builds the solver: nothing compiled
    assert any("params.marker_scale = 100" in m and "[0, 3]" in m for m in msgs), msgs
    with pytest.warns(validate.JisphWarning, match="effects.particle_shifting.coefficient"):
        spec = load_scene_file("hydrostatic", ["end_time=0.01", "effects.particle_shifting.coefficient=0.9"])
    assert spec.warnings and "0.9" in spec.warnings[0]


def test_a_sound_speed_close_to_the_flow_speed_warns():
    spec = load_scene_file("hydrostatic", ["end_time=0.01", "params.sound_speed=5", "parameters.dx=0.02"])
    *_, msgs, _ = driver.prepare(spec)
    assert any("params.sound_speed = 5" in m for m in msgs), msgs


# --- inputs refused late (at a step, or after the output folder was made) -----------------------------

def test_a_time_step_the_solver_refuses_leaves_no_output_folder(capsys, tmp_path):
    refused(capsys, tmp_path, HS + ["config.dt=10"], "stability limit")


def test_a_zero_density_is_refused_before_the_run(capsys, tmp_path):
    refused(capsys, tmp_path, HS + ["parameters.rho0=0"], "parameters.rho0", "(0, inf)")


def test_water_that_yields_no_particle_is_refused_naming_the_key(capsys, tmp_path):
    refused(capsys, tmp_path, ["run", "bunny", "--set", "end_time=0.01", "parameters.water_height=0.005"],
            "parameters.water_height", "too few particles")


# --- unclear messages ---------------------------------------------------------------------------------

def test_a_file_that_is_not_utf8_is_named(capsys, tmp_path):
    f = tmp_path / "latin1.toml"
    f.write_bytes(b'scene = "hydrostatic"\nend_time = 0.1\ndescription = "caf\xe9"\n')
    refused(capsys, tmp_path, ["run", str(f)], str(f), "not UTF-8")


def test_a_wrong_tank_tuple_says_what_a_tank_is(capsys, tmp_path):
    refused(capsys, tmp_path, ["run", "bunny", "--set", "end_time=0.01", "parameters.tank=[0.5, 1.0]"],
            "parameters.tank", "three lengths")


def test_missing_data_says_where_it_looked(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("JISPH_DATA", str(tmp_path))
    line = refused(capsys, tmp_path, ["run", "bunny", "--set", "end_time=0.01"], "stanford_bunny", "JISPH_DATA")
    assert str(tmp_path) in line
    refused(capsys, tmp_path, ["run", "bunny", "--data", str(tmp_path / "nowhere"), "--set", "end_time=0.01"],
            "--data", "no such directory")


def test_calibrate_options_are_checked_before_the_build(capsys, tmp_path):
    refused(capsys, tmp_path, ["calibrate", LOB, "x=y.csv", "--lr", "-1"], "--lr")
    refused(capsys, tmp_path, ["calibrate", LOB, "x=y.csv", "--iterations", "-2"], "--iterations")


def test_every_range_of_the_table_is_checked_by_its_effect():
    from jisph import effects as fx

    for key, rng in validate.RANGES.items():
        if not key.startswith("effects."):
            continue
        _, name, prm = key.split(".")
        bad = rng.lo - 1.0 if rng.lo > -float("inf") else float("nan")
        with pytest.raises(validate.InputError, match=prm):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", validate.JisphWarning)
                fx.EFFECTS[name](**{prm: bad})


# --- a user's own scene, broken one field at a time (jisph run FILE.py:FUNCTION) ---------------------

USER = '''
import numpy as np
from jisph import Body, Scene
from jisph.effects import gravity
from jisph.geometry import Tank
from jisph.scenes import water_at_rest

def column(dx: float = 0.04, velocity_scale: float = 4.0, lift: float = 0.0, twice: bool = False, fail: bool = False):
    if fail:
        raise RuntimeError("boom")
    tank = Tank((0.0, 0.0), (0.8, 0.8), thickness=0.0)
    x, u, p = water_at_rest([tank], (0.0, 0.0), (0.2, 0.4), dx)
    x = x + np.array([0.0, lift])
    return Scene(name="column", dim=2, dx=dx, rho0=997.0, fluid_x=x, fluid_u=u, fluid_p=p, bodies=(Body(tank, "tank"),),
                 effects=(gravity(),) * (2 if twice else 1), domain=(np.full(2, -0.1), np.array((0.8, 1.0))),
                 velocity_scale=velocity_scale)
'''


@pytest.mark.parametrize("setting,words", [
    ("parameters.fail=true", ("scene", "raised RuntimeError: boom")),
    ("parameters.velocity_scale=0.0", ("Scene.velocity_scale", "> 0")),
    ("parameters.lift=3.0", ("outside Scene.domain",)),
    ("parameters.lift=-0.05", ("start inside a solid",)),
    ("parameters.twice=true", ("appear more than once",)),
])
def test_a_broken_user_scene_is_refused_naming_what(capsys, tmp_path, setting, words):
    f = tmp_path / "broken.py"
    f.write_text(USER)
    refused(capsys, tmp_path, ["run", f"{f}:column", "--set", "end_time=0.01", setting], *words)


def test_run_level_mistakes_are_refused(capsys, tmp_path):
    refused(capsys, tmp_path, HS + ["config.ppe.maxiter=3000000000"], "config.ppe.maxiter", "100000")  # int32 overflow
    refused(capsys, tmp_path, HS + ["sensor_interval=10"], "sensor_interval", "longer than end_time")
    refused(capsys, tmp_path, HS + ['sensors=[{name="s", position=[0.2, 0.0], normal=[0.0, 1.0], face=10.0}]'],
            "face 10 m")
    refused(capsys, tmp_path, HS + ["--out", ""], "--out", "empty path", out=False)
    done = tmp_path / "done"
    done.mkdir()
    (done / "run.h5").write_bytes(b"")
    refused(capsys, tmp_path, HS + ["--out", str(done)], "holds a run already", out=False)


def test_calibrate_bounds_and_data_are_checked(capsys, tmp_path):
    ok = tmp_path / "ok.dat"
    ok.write_text("0 0\n1 1\n2 1\n")
    refused(capsys, tmp_path, ["calibrate", LOB, f"sensor2={ok}", "--set", "parameters.dx=0.04", "--fit",
                               "marker_scale=-1:1.5"], "marker_scale", "allowed range")
    nan = tmp_path / "nan.dat"
    nan.write_text("0 0\n1 nan\n2 1\n")
    refused(capsys, tmp_path, ["calibrate", LOB, f"sensor2={nan}", "--set", "parameters.dx=0.04"], "not finite")
    back = tmp_path / "back.dat"
    back.write_text("0 0\n2 1\n1 1\n")
    refused(capsys, tmp_path, ["calibrate", LOB, f"sensor2={back}", "--set", "parameters.dx=0.04"], "must increase")
    refused(capsys, tmp_path, ["calibrate", LOB, f"sensor2={ok}", "--set", "parameters.dx=0.04", "--window",
                               "sensor2=0.1:0.5"], "--window is for --loss impact")
    refused(capsys, tmp_path, ["calibrate", LOB, f"sensor2={ok}", "--set", "parameters.dx=0.04", "--fit",
                               "h_over_dx=1.0:1.4", "h_over_dx=1.1:1.3"], "given twice")


def test_argument_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["calibrate", LOB, "x=y", "--units", "cgs"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--units" in err[0]


def test_a_byte_order_mark_is_read_and_a_bad_checkpoint_named(capsys, tmp_path):
    f = tmp_path / "bom.toml"
    f.write_bytes(b'\xef\xbb\xbfscene = "hydrostatic"\nend_time = 0.1\n')
    assert load_scene_file(str(f)).end_time == 0.1
    d = tmp_path / "stopped"
    d.mkdir()
    (d / "scene.toml").write_text('scene = "hydrostatic"\nend_time = 0.1\n[parameters]\ndx = 0.04\n')
    (d / "checkpoint.npz").write_bytes(b"not an npz")
    refused(capsys, tmp_path, ["run", "--resume", str(d)], "not a jisph checkpoint", out=False)


def test_unclear_messages_name_the_problem(capsys, tmp_path):
    from jisph.losses import make_trace_loss

    refused(capsys, tmp_path, ["run", "bunny", "--set", "end_time=0.01", "parameters.seat=5"], "parameters.seat")
    refused(capsys, tmp_path, ["run", "bunny", "--set", "end_time=0.01", f"parameters.mesh={tmp_path}"],
            "is a folder, not a mesh file")
    t = np.arange(9) * 0.01  # a run of 9 steps, smoothed over 11
    with pytest.raises(ValueError, match="spans 13 steps, the run has 9"):
        make_trace_loss("smoothed", t, {0: (t, np.zeros(9))}, 1, time_scale=1.0, pressure_scale=1.0, width=0.02)
