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
