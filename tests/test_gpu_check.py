"""experiments/gpu_check.py, the GPU check, on the CPU at a tiny size: every line written as its case
finishes, a failing case reported on its line without losing the others."""
import json

import pytest


@pytest.fixture(scope="module")
def gpu_check(experiment):
    return experiment("gpu_check")


def _check_row(r, dim, dx):
    assert r["dim"] == dim and r["dx"] == dx and "error" not in r
    assert r["n_fluid"] > 0 and r["n_wall"] > 0
    assert r["ms_per_step"] > 0 and r["cg_per_step"] >= 1
    assert r["memory_bytes"] > 0 and (r["device_peak_bytes"] is None or r["device_peak_bytes"] > 0)
    # the projection: the steps to the case's end at the scene's fixed dt, times the step's cost
    assert r["projected_s_to_end"] == pytest.approx(r["steps_to_end"] * r["ms_per_step"] / 1e3)


def test_the_gpu_check_runs_at_a_tiny_size_and_keeps_a_failed_case(gpu_check, tmp_path):
    rows = gpu_check.main(["--dx3", "--dx2", "0.02", "-1", "--warm", "1", "--steps", "1", "--repeat", "1",
                           "--out", str(tmp_path)])
    assert len(rows) == 2
    _check_row(rows[0], 2, 0.02)
    assert rows[0]["end_tstar"] == 7.0
    assert "error" in rows[1] and rows[1]["dx"] == -1
    md = (tmp_path / "summary.md").read_text()
    assert md.count("\n| 2-D") == 2 and "failed:" in md
    assert json.loads((tmp_path / "summary.json").read_text())[0]["n_fluid"] == rows[0]["n_fluid"]


@pytest.mark.slow  # the 3-D step compiles in about 30 s here
def test_the_gpu_check_runs_the_3d_case_at_a_tiny_size(gpu_check, tmp_path):
    rows = gpu_check.main(["--dx3", "0.04", "--dx2", "--warm", "1", "--steps", "1", "--repeat", "1", "--out", str(tmp_path)])
    _check_row(rows[0], 3, 0.04)
    assert rows[0]["end_tstar"] == 3.0
