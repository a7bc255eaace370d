"""Experimental reference data and the data folder (Lobovský traces, the bunny mesh).

The data folder is, in this order: the directory passed (``--data DIR`` of the ``jisph`` command, the
``data_dir`` arguments here), the environment variable ``JISPH_DATA``, and for a source checkout
its development default ``../shared/data`` beside the repository. ``find_data`` says where it looked
when a file is missing.

``load_lobovsky(data_dir)`` reads the Lobovský et al. (2014) H = 300 mm traces: single run 5 for
sensors 2 and 4, and the 2.5 / 50 / 97.5 % percentile band of sensor 2 over the repeated runs. Times
and pressures are non-dimensional: t* = t sqrt(g/H), p* = p / (rho g H).
"""
from __future__ import annotations

import os

import numpy as np

ENV = "JISPH_DATA"


def _dev_default() -> str:
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.normpath(os.path.join(here, "..", "..", "shared", "data"))


def default_data_dir() -> str:
    """``$JISPH_DATA`` if set, else the development default ../shared/data beside the source checkout."""
    return os.environ.get(ENV) or _dev_default()


def find_data(relative: str, data_dir: str | None = None) -> str:
    """The path of ``relative`` in the data folder; FileNotFoundError naming every place looked in."""
    places = []
    if data_dir:
        places.append((data_dir, "the directory given"))
    elif os.environ.get(ENV):
        places.append((os.environ[ENV], f"${ENV}"))
    else:
        places.append((_dev_default(), f"neither --data nor ${ENV} given: the development default, ../shared/data beside "
                                       "a source checkout"))
    for d, _ in places:
        p = os.path.join(d, relative)
        if os.path.exists(p):
            return p
    looked = "; ".join(f"{os.path.join(d, relative)} ({why})" for d, why in places)
    raise FileNotFoundError(f"data file {relative!r} not found: looked in {looked}. Pass --data DIR or set {ENV}=DIR "
                            f"to the folder holding lobovsky2014_H300/ and stanford_bunny/")


def load_lobovsky(data_dir: str | None = None) -> dict:
    d = find_data("lobovsky2014_H300", data_dir)
    out = {}
    for k in (2, 4):
        a = np.loadtxt(os.path.join(d, f"sensor{k}_run5.dat"), comments="#")
        out[f"sensor{k}"] = dict(t=a[:, 0], p=a[:, 1])
    b = np.loadtxt(os.path.join(d, "sensor2_percentiles.csv"), delimiter=",", skiprows=1)
    out["sensor2_band"] = dict(t=b[:, 0], lo=b[:, 1], median=b[:, 2], hi=b[:, 3])
    return out
