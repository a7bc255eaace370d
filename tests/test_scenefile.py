"""Scene files (jisph.scenefile): the example files parse, overrides apply, every kind of mistake is a
ValueError naming the bad key (and the file), all before anything is compiled."""
import math
import os
import textwrap

import numpy as np
import pytest

import jisph
from jisph.scenefile import SceneFileError, build, load_scene_file

ROOT = os.path.join(os.path.dirname(__file__), "..")
LOBOVSKY = os.path.join(ROOT, "scenes", "lobovsky_H300_2d.toml")
HYDRO = os.path.join(ROOT, "scenes", "hydrostatic_2d.toml")
TINY = ["parameters.dx=0.05", "parameters.width=0.2", "end_time=0.1"]


def _file(tmp_path, text, name="case.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return str(p)


# ----------------------------------------------------------------------------------------------- examples

def test_lobovsky_example_file():
    spec = load_scene_file(LOBOVSKY)
    assert spec.scene_name == "lobovsky" and spec.scene.name == "lobovsky"
    assert spec.scene.dim == 2 and spec.scene.dx == pytest.approx(0.005)
    assert spec.parameters["water_height"] == pytest.approx(0.3)
    assert spec.parameters["gate_speed"] == pytest.approx(4.53)
    assert spec.config.h_over_dx_max == pytest.approx(1.4)
    assert spec.config.boundary == jisph.boundary.MVMRG()
    # t* = t sqrt(g/H) = 7 at the end
    assert spec.end_time * math.sqrt(9.81 / 0.3) == pytest.approx(7.0, abs=2e-3)
    assert [s.name for s in spec.scene.sensors] == ["sensor1", "sensor2", "sensor3", "sensor4"]
    assert [b.name for b in spec.scene.bodies] == ["tank", "gate"]
    # the builder got the file's arguments: the reservoir 0.6 m x 0.3 m at dx = 5 mm
    assert spec.scene.n_fluid == round(0.6 / 0.005) * round(0.3 / 0.005)
    assert spec.source_text.startswith("#") and spec.effective_toml() == spec.source_text


def test_hydrostatic_example_file():
    spec = load_scene_file(HYDRO)
    assert spec.scene_name == "hydrostatic" and spec.scene.dim == 2
    assert spec.scene.dx == pytest.approx(0.01)
    assert spec.end_time == pytest.approx(1.2)
    assert spec.output_interval > 0 and spec.sensor_interval > 0
    assert spec.scene.info["depth"] == pytest.approx(0.2)
    assert [s.name for s in spec.scene.sensors] == ["bottom"]
    assert spec.params["h_over_dx"] == pytest.approx(1.3)


def test_bare_scene_name_takes_the_builder_defaults():
    spec = load_scene_file("hydrostatic", ["end_time=0.3"])
    ref = jisph.scenes.hydrostatic_tank()
    assert spec.scene.n_fluid == ref.n_fluid and spec.scene.dx == ref.dx
    assert spec.config == jisph.Config()
    assert spec.output_interval == pytest.approx(0.03)  # end_time / 10
    assert spec.sensor_interval is None  # every step
    assert [e.name for e in spec.scene.effects] == [e.name for e in ref.effects]


# ----------------------------------------------------------------------------------------------- overrides

def test_overrides_change_the_scene_config_and_params():
    spec = load_scene_file(HYDRO, ["parameters.dx=0.02", "config.boundary=pseudo_neumann", "end_time=1",
                                   "params.relaxation_time=inf", "config.ppe.tol=1e-6"])
    assert spec.scene.dx == pytest.approx(0.02)
    assert spec.config.boundary == jisph.boundary.PseudoNeumann()  # a bare string: the treatment's defaults
    assert spec.config.ppe.tol == pytest.approx(1e-6)
    assert spec.params["marker_scale"] == pytest.approx(2.0)  # pseudo-Neumann's default mirror marker
    assert math.isinf(spec.params["relaxation_time"])
    assert isinstance(spec.end_time, float) and spec.end_time == 1.0  # TOML integer taken as a time
    assert "parameters.dx=0.02" in spec.effective_toml()


def test_treatment_options_from_a_table_or_dotted_overrides(tmp_path):
    spec = load_scene_file(HYDRO, ["end_time=1", "config.boundary.sweeps=2", "config.boundary.relaxation=0.5"])
    assert spec.config.boundary == jisph.boundary.MVMRG(sweeps=2, relaxation=0.5)  # the file names "mvmrg"
    f = _file(tmp_path, """
        scene = "hydrostatic"
        end_time = 0.1
        [config.boundary]
        name = "pseudo_neumann"
        marker = "plain"
        [config.walls]
        velocity = "slip"
        """)
    spec = load_scene_file(f)
    assert spec.config.boundary == jisph.boundary.PseudoNeumann(marker="plain")
    assert spec.config.walls.velocity == "slip" and spec.params["marker_scale"] == pytest.approx(2.0)
    again = load_scene_file(_file(tmp_path, spec.effective_toml(), "again.toml"))
    assert again.config == spec.config


def test_override_none_removes_the_gate():
    spec = load_scene_file(LOBOVSKY, ["parameters.dx=0.04", "parameters.gate_speed=none"])
    assert spec.parameters["gate_speed"] is None
    assert [b.name for b in spec.scene.bodies] == ["tank"]


@pytest.mark.parametrize("speed", ["0", "-2"])
def test_a_gate_speed_that_is_not_a_speed_is_refused_and_says_how_to_remove_the_gate(speed):
    """0 kept the gate shut for the whole run and -2 slid it down through the floor, both silently."""
    with pytest.raises(SceneFileError) as ei:
        load_scene_file(LOBOVSKY, ["parameters.dx=0.04", f"parameters.gate_speed={speed}"])
    msg = str(ei.value)
    assert "lobovsky_H300_2d.toml" in msg and "gate_speed" in msg and "> 0" in msg and '"none"' in msg
    with pytest.raises(ValueError, match="gate_speed must be a finite speed > 0"):  # the Python API alike
        jisph.scenes.lobovsky_dam_break(dx=0.04, gate_speed=float(speed))
    with pytest.raises(ValueError, match="None in Python"):
        jisph.scenes.lobovsky_dam_break(dx=0.04, gate_speed=float("inf"))


def test_effects_removed_added_and_set():
    spec = load_scene_file("hydrostatic", TINY + ["effects.particle_shifting=false", "effects.laminar_viscosity.nu=3e-6",
                                                  "effects.sps_turbulence.smagorinsky=0.1"])
    names = [e.name for e in spec.scene.effects]
    assert "particle_shifting" not in names and "sps_turbulence" in names
    solver, params = build(spec)
    assert float(params.effects["laminar_viscosity"]["nu"]) == pytest.approx(3e-6)
    assert float(params.effects["sps_turbulence"]["smagorinsky"]) == pytest.approx(0.1)
    assert "particle_shifting" not in params.effects
    assert solver.dt > 0 and len(solver.walls.x) > 0


def test_effects_table_in_a_file_and_gravity_vector(tmp_path):
    f = _file(tmp_path, """
        scene = "hydrostatic"
        end_time = 0.1
        [parameters]
        dx = 0.05
        width = 0.2
        [effects]
        particle_shifting = false
        [effects.gravity]
        g = [0.0, -5.0]
        """)
    spec = load_scene_file(f)
    np.testing.assert_allclose(spec.scene.gravity, [0.0, -5.0])
    assert "particle_shifting" not in [e.name for e in spec.scene.effects]


def test_sensors_replace_the_scenes(tmp_path):
    f = _file(tmp_path, """
        scene = "hydrostatic"
        end_time = 0.1
        [parameters]
        dx = 0.05
        width = 0.2
        [[sensors]]
        name = "left"
        position = [0.0, 0.05]
        normal = [2.0, 0.0]
        face = 0.004
        [[sensors]]
        name = "floor"
        position = [0.1, 0.0]
        normal = [0, 1]
        """)
    spec = load_scene_file(f)
    assert [s.name for s in spec.scene.sensors] == ["left", "floor"]
    assert spec.scene.sensors[0].normal == pytest.approx((1.0, 0.0))  # normalised
    assert spec.scene.sensors[0].face == pytest.approx(0.004) and spec.scene.sensors[1].face == 0.0
    assert load_scene_file(f, ["sensors=[]"]).scene.sensors == ()


def test_effective_toml_round_trips(tmp_path):
    over = ["parameters.dx=0.05", "parameters.width=0.2", "end_time=0.2", "config.boundary=pseudo_neumann",
            "effects.particle_shifting=false", "effects.laminar_viscosity.nu=2e-6", "parameters.slope_deg=none",
            'sensors=[{name = "b", position = [0.1, 0.0], normal = [0.0, 1.0]}]', "params.relaxation_time=inf"]
    spec = load_scene_file(HYDRO, over)
    again = load_scene_file(_file(tmp_path, spec.effective_toml(), "scene.toml"))
    assert again.resolved() == spec.resolved()


# ----------------------------------------------------------------------------------------------- errors

ERRORS = [
    # (overrides on the hydrostatic example file, the key the message must name, another word it must contain)
    (["endtime=1"], "endtime", "end_time"),  # unknown top-level key; the allowed ones listed
    (["scene=pool"], "scene", "lobovsky"),  # unknown scene
    (["parameters.dxx=0.02"], "parameters.dxx", "depth"),  # not an argument of the builder
    (["config.boundry=mvmrg"], "config.boundry", "boundary"),  # not a Config field
    (["config.boundary=neumann"], "config.boundary", "pseudo_neumann"),  # Config rejects the value
    (["config.h_over_dx_max=3"], "config.h_over_dx_max", "1.6"),
    (["params.h_over_d=1.2"], "params.h_over_d", "h_over_dx"),
    (["params.h_over_dx=1.9"], "params.h_over_dx", "1.6"),  # outside [1, h_over_dx_max]
    (["params.relaxation_time=0"], "params.relaxation_time", "> 0"),
    (["params.sound_speed=-30"], "params.sound_speed", "> 0"),
    (["effects.gravityy.g=[0, -9.81]"], "effects.gravityy", "laminar_viscosity"),  # unknown effect
    (["effects.laminar_viscosity.mu=1e-6"], "effects.laminar_viscosity.mu", "nu"),  # unknown effect parameter
    (["effects.laminar_viscosity=3"], "effects.laminar_viscosity", "table"),
    (["effects.gravity.g=[0, -9.81, 0]"], "effects.gravity.g", "2"),
    (["parameters.dx=fine"], "parameters.dx", "number"),  # a string where a number is needed
    (["parameters.dim=2.5"], "parameters.dim", "integer"),
    (["parameters.dim=4"], "parameters.dim", "2 or 3"),
    (["config.ppe.maxiter=true"], "config.ppe.maxiter", "integer"),
    (["config.ppe.tol=0"], "config.ppe.tol", "(0, 1)"),
    (["config.ppe.tolerance=1e-6"], "config.ppe.tolerance", "maxiter"),  # not an option; the allowed listed
    (["config.cg_tol=1e-6"], "config.cg_tol", "config.ppe.tol"),  # a key of an earlier version: where it went
    (["config.ceiling_holds_surface=true"], "config.ceiling_holds_surface", "removed"),
    (["config.boundary.sweeps=-1"], "config.boundary.sweeps", "[0, 20]"),
    (["config.boundary.name=pseudo_neumann", "config.boundary.sweeps=2"], "config.boundary", "marker"),
    (["config.walls.velocity=sticky"], "config.walls.velocity", "no_slip"),
    (["config.kernel=3"], "config.kernel", "string"),
    (["params.h_over_dx=high"], "params.h_over_dx", "number"),
    (["end_time=0"], "end_time", "> 0"),
    (["end_time=soon"], "end_time", "number"),
    (["output_interval=-0.1"], "output_interval", "> 0"),
    (["sensor_interval=0"], "sensor_interval", "> 0"),
    (["speed_limit=-1"], "speed_limit", "> 0"),
    (["speed_limit=fast"], "speed_limit", "number"),
    (["parameters=3"], "parameters", "table"),
    (['sensors=[{name = "a", position = [0.1, 0.0, 0.0], normal = [0.0, 1.0]}]'], "sensors[0].position", "2"),
    (['sensors=[{name = "a", position = [0.1, 0.0], normal = [0.0, 0.0]}]'], "sensors[0].normal", "zero"),
    (['sensors=[{position = [0.1, 0.0], normal = [0.0, 1.0]}]'], "sensors[0].name", "required"),
    (['sensors=[{name = "a", position = [0.1, 0.0], normal = [0.0, 1.0], size = 1}]'], "sensors[0].size", "face"),
    (['sensors=[{name = "a", position = [0.1, 0.0], normal = [0.0, 1.0], face = -1}]'], "sensors[0].face", ">= 0"),
    (["sensors=3"], "sensors", "array"),
    (["parameters.depth=0.01"], "parameters", "4 dx"),  # the builder's own check, re-raised
    (["parameters.shifting=-0.1"], "parameters.shifting", "must be in [0, inf)"),  # was dropped silently
    (["parameters.nu=-1e-6"], "parameters.nu", "must be in [0, inf)"),
    (["parameters.rho0=-1000"], "parameters.rho0", "must be in (0, inf)"),  # ran
    (["parameters.rho0=0"], "parameters.rho0", "must be in (0, inf)"),  # failed at step 1
]


@pytest.mark.parametrize("overrides,key,word", ERRORS, ids=[e[1] + ":" + e[0][0][:20] for e in ERRORS])
def test_mistakes_are_value_errors_naming_the_key_and_the_file(overrides, key, word):
    with pytest.raises(ValueError) as ei:
        load_scene_file(HYDRO, overrides)
    msg = str(ei.value)
    assert isinstance(ei.value, SceneFileError)
    assert key in msg and word in msg
    assert "hydrostatic_2d.toml" in msg
    assert "--set" in msg  # the key came from an override: it says so


def test_mistakes_in_the_file_itself_name_the_file_and_key(tmp_path):
    f = _file(tmp_path, """
        scene = "lobovsky"
        end_time = 0.5
        [parameters]
        dx = 0.04
        water_height = 0.65
        """, "too_high.toml")
    with pytest.raises(ValueError, match="too_high.toml") as ei:
        load_scene_file(f)
    assert "water_height" in str(ei.value)  # the builder's message, re-raised with the file
    f = _file(tmp_path, """
        scene = "hydrostatic"
        end_time = 0.5
        [config]
        boundry = "mvmrg"
        """, "typo.toml")
    with pytest.raises(ValueError, match=r"typo\.toml: config\.boundry: unknown key; allowed: .*boundary"):
        load_scene_file(f)
    f = _file(tmp_path, "scene = \n", "broken.toml")
    with pytest.raises(ValueError, match="broken.toml.*TOML"):
        load_scene_file(f)


def test_missing_things():
    with pytest.raises(ValueError, match="end_time.*required"):
        load_scene_file("hydrostatic")
    with pytest.raises(ValueError, match="lobovsky"):  # neither a file nor a scene: the scenes are listed
        load_scene_file("dambreak")
    with pytest.raises(ValueError, match="no_such.toml"):
        load_scene_file("no_such.toml")
    with pytest.raises(ValueError, match="end_time"):  # an override without '='
        load_scene_file("hydrostatic", ["end_time"])


def test_speed_limit_is_read_and_reaches_the_run():
    assert load_scene_file(HYDRO).speed_limit == 3.0
    assert load_scene_file(HYDRO, ["speed_limit=5"]).speed_limit == 5.0
    assert load_scene_file(HYDRO, ["speed_limit=none"]).speed_limit is None
