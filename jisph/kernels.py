"""SPH smoothing kernels with the smoothing length as a traced value.

A kernel is a pair of pure functions ``w(r, h)`` and ``dw(r, h)`` (the radial derivative dW/dr),
both of support radius ``support * h``. ``h`` may be a JAX tracer: nothing about it is baked in when the
kernel is built, so gradients with respect to the smoothing length flow through every kernel sum.

Units: ``r`` and ``h`` in metres; ``w`` in 1/m^dim, ``dw`` in 1/m^(dim+1).
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax.numpy as jnp


class Kernel(NamedTuple):
    name: str
    dim: int
    support: float  # support radius in units of h
    w: Callable  # w(r, h) -> W
    dw: Callable  # dw(r, h) -> dW/dr


def cubic_spline(dim: int) -> Kernel:
    """Monaghan's M4 cubic B-spline, support 2h."""
    sigma = {1: 2.0 / 3.0, 2: 10.0 / (7.0 * math.pi), 3: 1.0 / math.pi}[dim]

    def w(r, h):
        q = r / h
        a = 1.0 - 1.5 * q**2 + 0.75 * q**3
        b = 0.25 * jnp.clip(2.0 - q, 0.0) ** 3
        return sigma / h**dim * jnp.where(q < 1.0, a, b)

    def dw(r, h):
        q = r / h
        a = -3.0 * q + 2.25 * q**2
        b = -0.75 * jnp.clip(2.0 - q, 0.0) ** 2
        return sigma / h ** (dim + 1) * jnp.where(q < 1.0, a, b)

    return Kernel("cubic_spline", dim, 2.0, w, dw)


def wendland_c2(dim: int) -> Kernel:
    """Wendland C2 kernel, support 2h (no pairing instability; the default)."""
    if dim == 1:
        sigma = 5.0 / 8.0

        def shape(q):
            t = jnp.clip(1.0 - 0.5 * q, 0.0)
            return t**3 * (1.5 * q + 1.0)

        def dshape(q):
            t = jnp.clip(1.0 - 0.5 * q, 0.0)
            return -3.0 * q * t**2
    else:
        sigma = {2: 7.0 / (4.0 * math.pi), 3: 21.0 / (16.0 * math.pi)}[dim]

        def shape(q):
            t = jnp.clip(1.0 - 0.5 * q, 0.0)
            return t**4 * (2.0 * q + 1.0)

        def dshape(q):
            t = jnp.clip(1.0 - 0.5 * q, 0.0)
            return -5.0 * q * t**3

    def w(r, h):
        return sigma / h**dim * shape(r / h)

    def dw(r, h):
        return sigma / h ** (dim + 1) * dshape(r / h)

    return Kernel("wendland_c2", dim, 2.0, w, dw)


KERNELS = {"cubic_spline": cubic_spline, "wendland_c2": wendland_c2}


def get_kernel(name: str, dim: int) -> Kernel:
    if name not in KERNELS:
        raise ValueError(f"unknown kernel {name!r}; choose one of {sorted(KERNELS)}")
    if dim not in (1, 2, 3):
        raise ValueError(f"kernel dimension must be 1, 2 or 3, got {dim}")
    return KERNELS[name](dim)
