"""experiments/accuracy_cost.py's bookkeeping for the exact-solution cases: the fitted order, the
sweep's points, and a written sweep read back for --replot."""
import pytest


@pytest.fixture(scope="module")
def ac(experiment):
    return experiment("accuracy_cost")


def test_fitted_order_of_a_power_law(ac):
    rows = [dict(dx=dx, error=3.0 * dx**2, wall_s=1 / dx**3) for dx in (0.1, 0.05, 0.025)]
    assert ac.fitted_order(rows) == pytest.approx(2.0)
    assert ac.fitted_order(rows, "wall_s") == pytest.approx(-2.0 / 3.0)
    assert ac.fitted_order(rows[:1]) is None


@pytest.mark.parametrize("case", ["taylor_green", "poiseuille", "cavity"])
def test_exact_sweeps_change_one_choice_at_a_time(ac, case):
    pts = ac.exact_sweep(case, full=False)
    assert pts[0][0] == "baseline"
    n0 = pts[0][2]["n"]
    for knob, value, point in pts[1:]:
        changed = {k for k in point if k != "n"}
        assert (knob == "n" and not changed) or (changed == {knob} and point["n"] == n0)
    knobs = {k for k, _, _ in pts}
    assert ("boundary" in knobs) == (case != "taylor_green")  # the periodic box has no walls


def test_a_written_sweep_reads_back(ac, tmp_path):
    rows = [dict(case="poiseuille", knob="baseline", value="", n=20, error=1.9e-3, dx=0.05, wall_s=3.0, failed=False),
            dict(case="poiseuille", knob="n", value=40, n=40, error=5.9e-4, dx=0.025, wall_s=28.0, failed=False),
            dict(case="poiseuille", knob="boundary", value="pseudo_neumann", n=20, error=1.9e-3, dx=0.05, wall_s=2.1,
                 failed=False)]
    ac.write(rows, str(tmp_path))
    back = ac.read_rows(str(tmp_path / "accuracy_cost.csv"))
    assert [r["error"] for r in back] == [r["error"] for r in rows]
    assert back[1]["n"] == 40 and back[2]["value"] == "pseudo_neumann" and back[0]["failed"] is False
    assert [r["n"] for r in ac.resolution_rows(back, "poiseuille")] == [20, 40]
    k_dx, _ = ac.plot_convergence(back, "poiseuille", str(tmp_path / "c.png"))
    assert k_dx == pytest.approx(ac.fitted_order(rows[:2]))
    assert (tmp_path / "c.png").exists()
