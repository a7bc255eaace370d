"""Every notebook in notebooks/ runs top to bottom at its small size (JISPH_NOTEBOOK_SMALL=1), each in
its own process through notebooks/execute.py (02 by default, all three with -m slow); the runner
itself fails on a failing cell."""
import glob
import importlib.util
import json
import os
import subprocess
import sys

import pytest

from conftest import SHARED

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUNNER = os.path.join(ROOT, "notebooks", "execute.py")
NOTEBOOKS = sorted(glob.glob(os.path.join(ROOT, "notebooks", "*.ipynb")))
NEEDS_DATA = {"02_lobovsky_dam_break.ipynb"}  # reads the experimental traces


def test_the_three_notebooks_are_there():
    names = [os.path.basename(p) for p in NOTEBOOKS]
    assert names == ["01_boundary_treatments.ipynb", "02_lobovsky_dam_break.ipynb", "03_gradients_calibration.ipynb"]


# 01 and 03 take 80 and 160 s at their small size (compiling sweeps and gradients): -m slow; 02 runs by default
SLOW_NOTEBOOKS = {"01_boundary_treatments.ipynb", "03_gradients_calibration.ipynb"}


@pytest.mark.parametrize("path", [pytest.param(p, marks=pytest.mark.slow) if os.path.basename(p) in SLOW_NOTEBOOKS
                                  else p for p in NOTEBOOKS], ids=os.path.basename)
def test_notebook_runs_top_to_bottom(path, tmp_path):
    if os.path.basename(path) in NEEDS_DATA and not os.path.isdir(SHARED):
        pytest.skip("../shared/data not present")
    env = dict(os.environ, JISPH_NOTEBOOK_SMALL="1", MPLBACKEND="Agg", JISPH_DATA=os.path.abspath(SHARED))
    r = subprocess.run([sys.executable, RUNNER, path], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, f"{os.path.basename(path)} failed:\n{r.stdout[-2000:]}\n{r.stderr[-6000:]}"
    assert "ok:" in r.stdout


def _runner():
    spec = importlib.util.spec_from_file_location("nb_execute", RUNNER)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _notebook(tmp_path, sources):
    cells = [{"cell_type": "code", "metadata": {}, "source": s, "outputs": [], "execution_count": None} for s in sources]
    path = tmp_path / "nb.ipynb"
    path.write_text(json.dumps({"cells": cells, "metadata": {}, "nbformat": 4, "nbformat_minor": 5}))
    return str(path)


def test_the_runner_reports_the_failing_cell_and_shares_one_namespace(tmp_path, capsys):
    run = _runner()
    assert run.execute(_notebook(tmp_path, ["a = 2", "assert a == 2"]))
    assert not run.execute(_notebook(tmp_path, ["a = 1", "raise RuntimeError('boom')", "never = 1"]))
    err = capsys.readouterr().err
    assert "boom" in err and "cell 2" in err
    with pytest.raises(ValueError, match="magics"):
        run.execute(_notebook(tmp_path, ["%matplotlib inline"]))
