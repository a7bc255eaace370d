"""Writing and reading the output of a run (numpy + h5py only; no jax needed).

``write_run(path_dir, snapshots, sensors=None, metadata=None)`` writes, into ``path_dir``:

``run.h5``
    HDF5 file with this layout::

        /snapshots/                  group
            times                    (k,) float64, the time of every snapshot [s]
            000000/                  one group per snapshot, numbered from 0, attribute ``t`` [s]
                x                    (n, dim) positions [m]
                u                    (n, dim) velocities [m/s]
                p                    (n,) pressure [Pa]
                kind                 (n,) int32, 0 fluid, 1 wall
                x3, u3               (n, 3) copies of x and u padded with zero columns; only for dim < 3
            000001/ ...
        /sensors/                    only if sensors were given; attribute ``names`` (list of str)
            t                        (m,) sample times [s]
            p                        (m, n_sensors) sensor pressures [Pa]
        /metadata                    group whose attributes are the metadata: str, numbers and bools stored
                                     as they are, dicts (and other JSON values) as JSON strings whose keys are
                                     listed in the attribute ``_json_keys``; ``jisph_version`` and
                                     ``git_revision`` are always added.

``run.xdmf``
    XDMF 3 description of the snapshots that ParaView opens directly (File > Open > run.xdmf, pick the
    "Xdmf3 Reader"): a temporal collection with one Polyvertex grid per snapshot whose geometry, velocity,
    pressure and kind point into ``run.h5`` (by relative file name, so keep the two files together).
    Points are always given as XYZ; 2-D runs use the zero-padded ``x3``/``u3`` datasets.

``sensors.csv``
    Only if sensors were given: header ``t,<name1>,<name2>,...`` then one row per sample time.

``read_run(path)`` (the directory or the ``run.h5`` path) reads everything back;
``read_sensors_csv(path)`` reads the CSV.
"""
from __future__ import annotations

import csv
import json
import numbers
import os
import subprocess
import xml.etree.ElementTree as ET

import h5py
import numpy as np

__all__ = ["write_run", "read_run", "read_sensors_csv", "RUN_FILE", "XDMF_FILE", "SENSORS_FILE"]

RUN_FILE = "run.h5"
XDMF_FILE = "run.xdmf"
SENSORS_FILE = "sensors.csv"
_JSON_KEYS = "_json_keys"
_STR = h5py.string_dtype(encoding="utf-8")


# ----------------------------------------------------------------------------------------------- helpers

def _git_revision() -> str:
    """The git commit of the jisph source this package was imported from (``git rev-parse HEAD`` in
    the package's own folder, when git tracks it there: a source checkout or an editable install), or
    "unknown" (a regular install; ``jisph_version`` says which). Not the current directory's: a run
    started from another repository recorded that one's commit. Never raises."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        tracked = subprocess.run(["git", "-C", here, "ls-files", "--error-unmatch", "__init__.py"],
                                 capture_output=True, text=True, timeout=5, check=False)
        if tracked.returncode != 0:  # e.g. site-packages inside some checkout's ignored .venv
            return "unknown"
        out = subprocess.run(["git", "-C", here, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5,
                             check=False)
    except (OSError, subprocess.SubprocessError, ValueError):
        return "unknown"
    rev = out.stdout.strip()
    return rev if out.returncode == 0 and rev else "unknown"


def _float_array(a, name):
    a = np.asarray(a)
    if not np.issubdtype(a.dtype, np.floating):
        if not (np.issubdtype(a.dtype, np.integer) or a.dtype == np.bool_):
            raise TypeError(f"{name} must be numeric, got dtype {a.dtype}")
        a = a.astype(np.float64)
    return a


def _check_snapshot(i, snap):
    if not isinstance(snap, dict):
        raise TypeError(f"snapshot {i} must be a dict, got {type(snap).__name__}")
    missing = [k for k in ("t", "x", "u", "p") if k not in snap]
    if missing:
        raise KeyError(f"snapshot {i} lacks {missing}")
    t = float(snap["t"])
    x = _float_array(snap["x"], f"snapshot {i} x")
    u = _float_array(snap["u"], f"snapshot {i} u")
    p = _float_array(snap["p"], f"snapshot {i} p")
    if x.ndim != 2 or not 1 <= x.shape[1] <= 3:
        raise ValueError(f"snapshot {i}: x must have shape (n, dim) with dim 1..3, got {x.shape}")
    n = x.shape[0]
    if u.shape != x.shape:
        raise ValueError(f"snapshot {i}: u has shape {u.shape}, x has {x.shape}")
    if p.shape != (n,):
        raise ValueError(f"snapshot {i}: p must have shape ({n},), got {p.shape}")
    kind = snap.get("kind")
    kind = np.zeros(n, np.int32) if kind is None else np.asarray(kind)
    if kind.shape != (n,):
        raise ValueError(f"snapshot {i}: kind must have shape ({n},), got {kind.shape}")
    if not (np.issubdtype(kind.dtype, np.integer) or kind.dtype == np.bool_):
        raise TypeError(f"snapshot {i}: kind must be integer, got dtype {kind.dtype}")
    return t, x, u, p, kind.astype(np.int32)


def _check_sensors(sensors):
    missing = [k for k in ("t", "names", "p") if k not in sensors]
    if missing:
        raise KeyError(f"sensors lacks {missing}")
    t = _float_array(sensors["t"], "sensors t").reshape(-1)
    names = [str(s) for s in sensors["names"]]
    p = _float_array(sensors["p"], "sensors p")
    if p.ndim == 1 and len(names) == 1:
        p = p[:, None]
    if p.shape != (t.shape[0], len(names)):
        raise ValueError(f"sensors p must have shape (len(t), len(names)) = {(t.shape[0], len(names))}, "
                         f"got {p.shape}")
    return t, names, p


def _metadata_value(key, value):
    """(stored value, is_json)."""
    if isinstance(value, (str, bool, np.bool_)):
        return value, False
    if isinstance(value, numbers.Number) and not isinstance(value, complex):
        return value, False
    try:
        return json.dumps(value), True
    except (TypeError, ValueError) as e:
        raise TypeError(f"metadata {key!r}: {type(value).__name__} is neither str, number, bool nor "
                        f"JSON-serialisable ({e})") from None


def _attr_to_python(v):
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.floating):
        return float(v)
    if isinstance(v, np.ndarray):
        return [_attr_to_python(e) for e in v.tolist()] if v.dtype.kind in "OSU" else v
    return v


def _str_list(v):
    return [e.decode("utf-8") if isinstance(e, bytes) else str(e) for e in np.atleast_1d(v).tolist()]


def _pad3(a):
    return np.concatenate([a, np.zeros((a.shape[0], 3 - a.shape[1]), a.dtype)], axis=1)


def _precision(dtype):
    return str(np.dtype(dtype).itemsize)


# ----------------------------------------------------------------------------------------------- writing

def _write_xdmf(path, h5name, entries):
    """entries: list of (index, t, n, geometry dataset, velocity dataset, float precision p/x/u)."""
    root = ET.Element("Xdmf", Version="3.0")
    domain = ET.SubElement(root, "Domain")
    coll = ET.SubElement(domain, "Grid", Name="run", GridType="Collection", CollectionType="Temporal")

    def item(parent, ds, dims, number_type, precision):
        di = ET.SubElement(parent, "DataItem", Dimensions=dims, NumberType=number_type,
                           Precision=precision, Format="HDF")
        di.text = f"{h5name}:{ds}"

    for e in entries:
        g = f"/snapshots/{e['name']}"
        n = e["n"]
        grid = ET.SubElement(coll, "Grid", Name=f"snapshot_{e['name']}", GridType="Uniform")
        ET.SubElement(grid, "Time", Value=repr(e["t"]))
        ET.SubElement(grid, "Topology", TopologyType="Polyvertex", NumberOfElements=str(n),
                      NodesPerElement="1")
        geom = ET.SubElement(grid, "Geometry", GeometryType="XYZ")
        item(geom, f"{g}/{e['x']}", f"{n} 3", "Float", e["px"])
        att = ET.SubElement(grid, "Attribute", Name="pressure", AttributeType="Scalar", Center="Node")
        item(att, f"{g}/p", str(n), "Float", e["pp"])
        att = ET.SubElement(grid, "Attribute", Name="velocity", AttributeType="Vector", Center="Node")
        item(att, f"{g}/{e['u']}", f"{n} 3", "Float", e["pu"])
        att = ET.SubElement(grid, "Attribute", Name="kind", AttributeType="Scalar", Center="Node")
        item(att, f"{g}/kind", str(n), "Int", "4")

    ET.indent(root)
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(b'<?xml version="1.0" encoding="utf-8"?>\n')
        f.write(ET.tostring(root, encoding="utf-8"))
        f.write(b"\n")
    os.replace(tmp, path)


def _write_sensors_csv(path, t, names, p):
    tmp = path + ".tmp"
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["t", *names])
        for i in range(t.shape[0]):
            w.writerow([repr(float(t[i])), *(repr(float(v)) for v in p[i])])
    os.replace(tmp, path)


def write_run(path_dir, snapshots, sensors=None, metadata=None) -> str:
    """Write a run into directory ``path_dir`` (created if needed); returns the path of ``run.h5``.

    ``snapshots``: list of dicts with ``t`` (float, s), ``x`` (n, dim), ``u`` (n, dim), ``p`` (n,) and
    optionally ``kind`` (n,) int (0 fluid, 1 wall; zeros if absent). ``sensors``: optional dict with
    ``t`` (m,), ``names`` (list of str) and ``p`` (m, n_sensors). ``metadata``: optional dict of
    str -> str | number | bool | dict (dicts, and other JSON values such as lists, are stored as JSON).
    ``jisph_version`` and ``git_revision`` are always added (and override keys of the same name).
    Existing ``run.h5``/``run.xdmf``/``sensors.csv`` in ``path_dir`` are replaced.
    """
    from . import __version__

    checked = [_check_snapshot(i, s) for i, s in enumerate(snapshots)]
    sens = None if sensors is None else _check_sensors(sensors)

    meta = {}
    for k, v in dict(metadata or {}).items():
        if not isinstance(k, str):
            raise TypeError(f"metadata keys must be str, got {k!r}")
        if k == _JSON_KEYS:
            raise ValueError(f"metadata key {_JSON_KEYS!r} is reserved")
        meta[k] = v
    meta["jisph_version"] = str(__version__)
    meta["git_revision"] = _git_revision()
    stored = {k: _metadata_value(k, v) for k, v in meta.items()}

    path_dir = os.fspath(path_dir)
    os.makedirs(path_dir, exist_ok=True)
    h5path = os.path.join(path_dir, RUN_FILE)
    tmp = h5path + ".tmp"
    entries = []
    try:
        with h5py.File(tmp, "w") as f:
            snaps = f.create_group("snapshots")
            snaps.create_dataset("times", data=np.asarray([c[0] for c in checked], np.float64))
            for i, (t, x, u, p, kind) in enumerate(checked):
                name = f"{i:06d}"
                g = snaps.create_group(name)
                g.attrs["t"] = t
                g.create_dataset("x", data=x)
                g.create_dataset("u", data=u)
                g.create_dataset("p", data=p)
                g.create_dataset("kind", data=kind)
                xg, ug = "x", "u"
                if x.shape[1] < 3:
                    g.create_dataset("x3", data=_pad3(x))
                    g.create_dataset("u3", data=_pad3(u))
                    xg, ug = "x3", "u3"
                entries.append(dict(name=name, t=t, n=x.shape[0], x=xg, u=ug, px=_precision(x.dtype),
                                    pu=_precision(u.dtype), pp=_precision(p.dtype)))
            if sens is not None:
                st, names, sp = sens
                g = f.create_group("sensors")
                g.create_dataset("t", data=st)
                g.create_dataset("p", data=sp)
                g.attrs["names"] = np.array(names, dtype=_STR)
            g = f.create_group("metadata")
            for k, (v, _) in stored.items():
                g.attrs[k] = v
            g.attrs[_JSON_KEYS] = np.array([k for k, (_, j) in stored.items() if j], dtype=_STR)
        os.replace(tmp, h5path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)

    _write_xdmf(os.path.join(path_dir, XDMF_FILE), RUN_FILE, entries)
    if sens is not None:
        _write_sensors_csv(os.path.join(path_dir, SENSORS_FILE), *sens)
    return h5path


# ----------------------------------------------------------------------------------------------- reading

def read_run(path) -> dict:
    """Read a run written by :func:`write_run`; ``path`` is its directory or its ``run.h5``.

    Returns ``{"times", "snapshots": [{"t", "x", "u", "p", "kind"}, ...], "sensors": {"t", "p", "names"}
    or None, "metadata": dict}`` with JSON metadata decoded.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no jisph run at {path!r}: path does not exist")
    if os.path.isdir(path):
        path = os.path.join(path, RUN_FILE)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"no jisph run: {path!r} does not exist")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise ValueError(f"{path!r} is not a jisph run (not an HDF5 file: {e})") from None
    with f:
        if not isinstance(f.get("snapshots"), h5py.Group):
            raise ValueError(f"{path!r} is not a jisph run (no /snapshots group)")
        snaps = f["snapshots"]
        times = np.asarray(snaps["times"][()]) if "times" in snaps else None
        out = []
        for name in sorted((k for k in snaps if k.isdigit()), key=int):
            g = snaps[name]
            out.append({"t": float(g.attrs["t"]), "x": g["x"][()], "u": g["u"][()], "p": g["p"][()],
                        "kind": g["kind"][()]})
        if times is None:
            times = np.asarray([s["t"] for s in out], np.float64)

        sensors = None
        if "sensors" in f:
            g = f["sensors"]
            sensors = {"t": g["t"][()], "p": g["p"][()], "names": _str_list(g.attrs["names"])}

        metadata = {}
        if "metadata" in f:
            attrs = f["metadata"].attrs
            json_keys = set(_str_list(attrs[_JSON_KEYS])) if _JSON_KEYS in attrs else set()
            for k in attrs:
                if k == _JSON_KEYS:
                    continue
                v = _attr_to_python(attrs[k])
                metadata[k] = json.loads(v) if k in json_keys else v
    return {"times": times, "snapshots": out, "sensors": sensors, "metadata": metadata}


def read_sensors_csv(path):
    """Read ``sensors.csv`` (or the directory holding it): returns ``(names, t (m,), p (m, n_sensors))``."""
    path = os.fspath(path)
    if os.path.isdir(path):
        path = os.path.join(path, SENSORS_FILE)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no sensors CSV at {path!r}")
    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows or not rows[0] or rows[0][0] != "t":
        raise ValueError(f"{path!r} is not a jisph sensors CSV (header must start with 't')")
    names = rows[0][1:]
    data = [r for r in rows[1:] if r]
    arr = np.asarray(data, dtype=np.float64).reshape(len(data), len(names) + 1)
    return names, arr[:, 0].copy(), arr[:, 1:].copy()
