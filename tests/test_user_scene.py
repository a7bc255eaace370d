"""A scene from outside the package: the README's tutorial code, written to a file of its own and run
through ``jisph run FILE.py:FUNCTION``, a scene file naming it, and ``--resume`` from elsewhere."""
import math
import os
import re

import numpy as np
import pytest

from jisph import driver
from jisph.cli import main
from jisph.io import read_run
from jisph.scenefile import SceneFileError, load_scene_file

from conftest import run_interrupted

README = os.path.join(os.path.dirname(__file__), "..", "README.md")
SETTINGS = ["parameters.dx=0.04", "end_time=0.3", "output_interval=0.1"]


def tutorial_code() -> str:
    text = open(README, encoding="utf-8").read()
    section = text[text.index("## Your own scene"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.fixture
def scene_file(tmp_path):
    code = tutorial_code()
    assert len(code.strip().splitlines()) <= 30  # the bound on the tutorial
    d = tmp_path / "mine"
    d.mkdir()
    (d / "my_scenes.py").write_text(code)
    return d / "my_scenes.py"


def test_the_readme_scene_runs_from_its_file_and_the_column_collapses(scene_file, tmp_path, monkeypatch):
    monkeypatch.chdir(scene_file.parent)
    out = str(tmp_path / "run")
    assert main(["run", "my_scenes.py:column", "--set", *SETTINGS, "--out", out, "--quiet"]) == 0
    run = read_run(out)
    first, last = run["snapshots"][0], run["snapshots"][-1]
    fluid0, fluid1 = first["x"][first["kind"] == 0], last["x"][last["kind"] == 0]
    assert len(fluid0) == len(fluid1) > 0
    # the front of a collapsing column (Martin & Moyce 1952): at t sqrt(2g/a) = 1.6 (t = 0.3 s, a = 0.2 m)
    # it has run to about 1.6 a beyond the column; the start is slower than the dry-bed wave
    t = last["t"]
    assert t >= 0.3 and fluid1[:, 0].max() > 0.2 + 0.5 * 0.2
    assert fluid1[:, 0].max() < 0.2 + 2 * math.sqrt(9.81 * 0.4) * t  # Ritter's front speed bounds it
    meta = run["metadata"]
    assert meta["scene"].endswith("my_scenes.py:column") and os.path.isabs(meta["scene"].rpartition(":")[0])
    assert run["sensors"]["names"] == ["right_wall"]


def test_a_scene_file_names_the_builder_relative_to_itself(scene_file, tmp_path, monkeypatch):
    toml = scene_file.parent / "column.toml"
    toml.write_text('scene = "my_scenes.py:column"\nend_time = 0.1\n[parameters]\ndx = 0.04\nheight = 0.3\n')
    monkeypatch.chdir(tmp_path)  # not the file's folder
    spec = load_scene_file(str(toml))
    assert spec.parameters["height"] == 0.3 and spec.scene.name == "column"
    # hydrostatic initial pressure, rho0 g (height - y) at the lowest particles
    y = spec.scene.fluid_x[:, 1]
    assert np.allclose(spec.scene.fluid_p, 997.0 * 9.81 * (0.3 - y))
    with pytest.raises(SceneFileError, match="parameters.nope"):
        load_scene_file(str(toml), ["parameters.nope=1"])
    with pytest.raises(SceneFileError, match="no function 'columns'"):
        load_scene_file("my_scenes.py:columns".replace("my_scenes.py", str(scene_file)), ["end_time=1"])
    with pytest.raises(SceneFileError, match="no such file"):
        load_scene_file(str(tmp_path / "missing.py") + ":column", ["end_time=1"])


def test_a_user_scene_resumes_from_another_directory(scene_file, tmp_path, monkeypatch):
    spec = load_scene_file(f"{scene_file}:column", SETTINGS)
    cut = str(tmp_path / "cut")
    run_interrupted(spec, cut)
    assert os.path.exists(os.path.join(cut, driver.CHECKPOINT))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    # the checkpoint resumes only the settings it was written under
    toml = os.path.join(cut, "scene.toml")
    text = open(toml).read()
    with open(toml, "a") as f:
        f.write("\n[params]\nrelaxation_time = 1.0\n")
    assert main(["run", "--resume", cut, "--quiet"]) == 2
    with open(toml, "w") as f:
        f.write(text)
    assert main(["run", "--resume", cut, "--quiet"]) == 0
    meta = read_run(cut)["metadata"]
    assert meta["status"] == "completed" and meta["t_end"] >= 0.3
