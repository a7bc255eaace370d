"""Experimental reference data (read from a directory the user passes; by default ../shared/data).

``load_lobovsky(data_dir)`` reads the Lobovský et al. (2014) H = 300 mm traces: single run 5 for
sensors 2 and 4, and the 2.5 / 50 / 97.5 % percentile band of sensor 2 over the repeated runs. Times
and pressures are non-dimensional: t* = t sqrt(g/H), p* = p / (rho g H).
"""
from __future__ import annotations

import os

import numpy as np


def default_data_dir() -> str:
    """../shared/data relative to the repository (where tests and experiments find it)."""
    here = os.path.dirname(os.path.abspath(__file__))
    return os.path.normpath(os.path.join(here, "..", "..", "shared", "data"))


def load_lobovsky(data_dir: str | None = None) -> dict:
    d = os.path.join(data_dir or default_data_dir(), "lobovsky2014_H300")
    if not os.path.isdir(d):
        raise FileNotFoundError(f"Lobovsky data not found: {d} (pass the directory holding lobovsky2014_H300/)")
    out = {}
    for k in (2, 4):
        a = np.loadtxt(os.path.join(d, f"sensor{k}_run5.dat"), comments="#")
        out[f"sensor{k}"] = dict(t=a[:, 0], p=a[:, 1])
    b = np.loadtxt(os.path.join(d, "sensor2_percentiles.csv"), delimiter=",", skiprows=1)
    out["sensor2_band"] = dict(t=b[:, 0], lo=b[:, 1], median=b[:, 2], hi=b[:, 3])
    return out
