"""jisph.io: run.h5 / run.xdmf / sensors.csv round trips, XDMF validity and clear errors."""
import os
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from jisph import __version__
from jisph import io
from jisph.io import read_run, read_sensors_csv, write_run


def _snapshots(rng, k, n, dim, with_kind=True):
    snaps = []
    for i in range(k):
        s = {"t": 0.01 * i + rng.random() * 1e-3, "x": rng.random((n, dim)), "u": rng.standard_normal((n, dim)),
             "p": rng.standard_normal(n) * 1e3}
        if with_kind:
            s["kind"] = rng.integers(0, 2, n)
        snaps.append(s)
    return snaps


def _assert_snapshots_equal(got, want):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g["t"] == w["t"]
        np.testing.assert_array_equal(g["x"], w["x"])
        np.testing.assert_array_equal(g["u"], w["u"])
        np.testing.assert_array_equal(g["p"], w["p"])
        np.testing.assert_array_equal(g["kind"], w.get("kind", np.zeros(len(w["p"]), int)))


@pytest.mark.parametrize("dim,k", [(2, 3), (3, 1)])
def test_snapshot_round_trip(tmp_path, dim, k):
    rng = np.random.default_rng(dim)
    snaps = _snapshots(rng, k, 17, dim)
    path = write_run(tmp_path / "out", snaps)
    assert path == os.path.join(str(tmp_path / "out"), "run.h5") and os.path.isfile(path)
    for where in (path, tmp_path / "out"):
        run = read_run(where)
        np.testing.assert_array_equal(run["times"], [s["t"] for s in snaps])
        _assert_snapshots_equal(run["snapshots"], snaps)
        assert run["sensors"] is None
        assert run["snapshots"][0]["x"].shape == (17, dim)


def test_kind_defaults_to_zeros(tmp_path):
    snaps = _snapshots(np.random.default_rng(0), 2, 5, 2, with_kind=False)
    run = read_run(write_run(tmp_path, snaps))
    for s in run["snapshots"]:
        np.testing.assert_array_equal(s["kind"], np.zeros(5))
        assert np.issubdtype(s["kind"].dtype, np.integer)


def test_sensors_round_trip_hdf5_and_csv(tmp_path):
    rng = np.random.default_rng(1)
    names = ["wall_left", "gate", "probe 3"]
    sensors = {"t": np.linspace(0.0, 0.3, 11) + rng.random() * 1e-3, "names": names,
               "p": rng.standard_normal((11, 3)) * 1e4}
    write_run(tmp_path, _snapshots(rng, 1, 4, 2), sensors=sensors)
    s = read_run(tmp_path)["sensors"]
    assert s["names"] == names
    np.testing.assert_array_equal(s["t"], sensors["t"])
    np.testing.assert_array_equal(s["p"], sensors["p"])

    csv_path = tmp_path / "sensors.csv"
    assert csv_path.read_text().splitlines()[0] == "t," + ",".join(names)
    cnames, ct, cp = read_sensors_csv(csv_path)
    assert cnames == names
    np.testing.assert_array_equal(ct, sensors["t"])   # repr() floats: exact
    np.testing.assert_array_equal(cp, sensors["p"])


def test_metadata_round_trip(tmp_path):
    meta = {"scene": "dam_break", "dx": 0.02, "steps": 400, "float64": False,
            "config": {"cfl": 0.25, "kernel": "wendland_c2", "nested": {"a": [1, 2, 3], "b": None}}}
    write_run(tmp_path, _snapshots(np.random.default_rng(2), 1, 3, 3), metadata=meta)
    got = read_run(tmp_path)["metadata"]
    for k, v in meta.items():
        assert got[k] == v and type(got[k]) is type(v), k
    assert got["jisph_version"] == __version__
    assert isinstance(got["git_revision"], str) and got["git_revision"]
    assert "_json_keys" not in got


@pytest.mark.parametrize("dim,k", [(2, 3), (3, 1)])
def test_xdmf_is_well_formed_and_points_at_existing_datasets(tmp_path, dim, k):
    rng = np.random.default_rng(3)
    snaps = _snapshots(rng, k, 6, dim)
    h5 = write_run(tmp_path, snaps)
    root = ET.parse(tmp_path / "run.xdmf").getroot()
    assert root.tag == "Xdmf"
    grids = root.findall(".//Grid")
    colls = [g for g in grids if g.get("GridType") == "Collection"]
    assert len(colls) == 1 and colls[0].get("CollectionType") == "Temporal"
    uniform = colls[0].findall("Grid")
    assert len(grids) == k + 1 and len(uniform) == k
    for g, s in zip(uniform, snaps):
        assert float(g.find("Time").get("Value")) == s["t"]
        assert g.find("Topology").get("TopologyType") == "Polyvertex"
        assert g.find("Geometry").get("GeometryType") == "XYZ"
        assert {a.get("Name") for a in g.findall("Attribute")} == {"pressure", "velocity", "kind"}
    items = root.findall(".//DataItem")
    assert len(items) == 4 * k
    with h5py.File(h5, "r") as f:
        for di in items:
            fname, ds = di.text.strip().split(":", 1)
            assert fname == "run.h5"
            assert ds in f, ds
            assert f[ds].shape == tuple(int(d) for d in di.get("Dimensions").split())
    geom = uniform[0].find("Geometry/DataItem").text.strip()
    assert geom.endswith("/x3" if dim == 2 else "/x")
    if dim == 2:
        with h5py.File(h5, "r") as f:
            x3 = f["/snapshots/000000/x3"][()]
        np.testing.assert_array_equal(x3[:, :2], snaps[0]["x"])
        np.testing.assert_array_equal(x3[:, 2], 0.0)


def test_read_run_missing_path(tmp_path):
    missing = tmp_path / "nope"
    with pytest.raises(FileNotFoundError, match="nope"):
        read_run(missing)
    with pytest.raises(FileNotFoundError, match="run.h5"):
        read_run(tmp_path)   # exists, but holds no run.h5


def test_read_run_not_a_jisph_file(tmp_path):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.create_dataset("data", data=np.arange(3))
    with pytest.raises(ValueError, match="other.h5"):
        read_run(other)
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    with pytest.raises(ValueError, match="notes.h5"):
        read_run(text)


def test_git_revision_is_the_packages_not_the_current_directorys(tmp_path, monkeypatch):
    import subprocess

    import jisph

    pkg = os.path.dirname(jisph.__file__)
    mine = subprocess.run(["git", "-C", pkg, "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    other = tmp_path / "other"
    other.mkdir()
    git = ["git", "-C", str(other), "-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run(git + ["init", "-q"], check=True)
    subprocess.run(git + ["commit", "-q", "--allow-empty", "-m", "x"], check=True)
    theirs = subprocess.run(git + ["rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    monkeypatch.chdir(other)
    got = io._git_revision()
    assert got != theirs and got == (mine or "unknown")
