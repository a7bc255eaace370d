"""Exact solutions of the equations the step solves, for the verification scenes
(``jisph.scenes.taylor_green``; experiments/accuracy_cost.py's exact-solution sections)."""
from __future__ import annotations

import math

import numpy as np


def taylor_green(x, t, length=1.0, speed=1.0, nu=0.01, rho0=1000.0):
    """(u (n, dim), p (n,)) of the 2-D Taylor-Green vortex at positions ``x`` and time ``t``: the
    scene's initial field decaying as exp(-b t), b = 2 nu k^2 = 8 pi^2 nu / L^2 (the pressure as
    exp(-2 b t))."""
    x = np.asarray(x, float)
    k = 2 * math.pi / length
    a = math.exp(-2 * nu * k * k * t)
    u = np.zeros_like(x)
    u[:, 0] = speed * a * np.sin(k * x[:, 0]) * np.cos(k * x[:, 1])
    u[:, 1] = -speed * a * np.cos(k * x[:, 0]) * np.sin(k * x[:, 1])
    p = 0.25 * rho0 * (speed * a) ** 2 * (np.cos(2 * k * x[:, 0]) + np.cos(2 * k * x[:, 1]))
    return u, p


def taylor_green_decay_rate(length=1.0, nu=0.01) -> float:
    """b = 8 pi^2 nu / L^2: the velocity amplitude's decay rate (kinetic energy: 2 b)."""
    return 8 * math.pi**2 * nu / length**2


def poiseuille(y, t, width=1e-3, force=1e-4, nu=1e-6, terms=200):
    """u_x(y, t) of plane Poiseuille flow started from rest between no-slip walls at y = 0 and H:
    F y (H - y) / (2 nu) minus the decaying series of Morris et al. (1997), eq. 21
    (t = inf: the steady parabola, F H^2 / (8 nu) on the centreline)."""
    y = np.asarray(y, float)
    h = width
    u = force / (2 * nu) * y * (h - y)
    if np.isfinite(t):
        for k in range(terms):
            m = 2 * k + 1
            u = u - 4 * force * h * h / (nu * math.pi**3 * m**3) * np.sin(math.pi * y * m / h) * math.exp(
                -(m * math.pi) ** 2 * nu * t / h**2)
    return u


# Ghia, Ghia & Shin (1982), J. Comput. Phys. 48:387, Re = 100 (their Tables I and II): u along the
# vertical centreline x = L/2 and v along the horizontal centreline y = L/2, over U, at y / L and x / L.
GHIA_RE100_Y = (1.0, 0.9766, 0.9688, 0.9609, 0.9531, 0.8516, 0.7344, 0.6172, 0.5, 0.4531, 0.2813, 0.1719, 0.1016,
                0.0703, 0.0625, 0.0547, 0.0)
GHIA_RE100_U = (1.0, 0.84123, 0.78871, 0.73722, 0.68717, 0.23151, 0.00332, -0.13641, -0.20581, -0.2109, -0.15662,
                -0.1015, -0.06434, -0.04775, -0.04192, -0.03717, 0.0)
GHIA_RE100_X = (1.0, 0.9688, 0.9609, 0.9531, 0.9453, 0.9063, 0.8594, 0.8047, 0.5, 0.2344, 0.2266, 0.1563, 0.0938,
                0.0781, 0.0703, 0.0625, 0.0)
GHIA_RE100_V = (0.0, -0.05906, -0.07391, -0.08864, -0.10313, -0.16914, -0.22445, -0.24533, 0.05454, 0.17527, 0.17507,
                0.16077, 0.12317, 0.1089, 0.10091, 0.09233, 0.0)


def ghia_re100():
    """((y, u), (x, v)): the lid-driven cavity's centreline velocities at Re 100 (Ghia et al. 1982)."""
    return (np.asarray(GHIA_RE100_Y), np.asarray(GHIA_RE100_U)), (np.asarray(GHIA_RE100_X), np.asarray(GHIA_RE100_V))
