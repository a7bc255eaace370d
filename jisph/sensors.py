"""Pressure sensors: the pressure at a point on a wall, interpolated from the fluid near it.

How a value is obtained (and why): a wall sensor sees the fluid only on one side, so a plain Shepard
average of nearby pressures lags the wall-normal gradient (METHOD.md: 2.3-3.0 % low in a still tank).
We interpolate the pressure *corrected to the sensor point*,

    p(X_s) = sum_k W_k V_k [p_k + rho0 (g - a) . (X_s - x_k)] / sum_k W_k V_k,

over fluid particles k only (wall particles carry no measured pressure), which is exact for a
hydrostatic field wherever the support lies, and is the kernel-corrected, fluid-only interpolation
that DualSPHysics and TNL-SPH use for their wall probes. A sensor whose completeness sum_k W_k V_k is
below ``threshold`` (0.1 of a full support: the sensor is dry or nearly so) reads 0. A face of size
``face`` is averaged over points spread across it (5 in 2-D, 5 x 5 in 3-D), like a transducer.

The sum runs over all fluid particles (brute force, O(n_sensor n_fluid)), which is cheap for a few
sensors, exact (no neighbour list) and differentiable.
"""
from __future__ import annotations

import numpy as np
import jax.numpy as jnp

from .kernels import Kernel


def face_points(position, normal, face: float, dim: int) -> np.ndarray:
    """Points averaged over a sensor face of size ``face`` centred at ``position`` (normal ``normal``)."""
    position = np.asarray(position, float)
    if face <= 0:
        return position[None]
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    offsets = np.linspace(-0.5, 0.5, 5) * face * (4.0 / 5.0)
    if dim == 2:
        t = np.array([-n[1], n[0]])
        return position[None] + offsets[:, None] * t[None]
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(n, a)
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    g1, g2 = np.meshgrid(offsets, offsets, indexing="ij")
    return position[None] + g1.ravel()[:, None] * t1[None] + g2.ravel()[:, None] * t2[None]


FACE_MAX_FRACTION = 0.25  # the widest sensor face, of the domain's smallest extent (Lobovsky: 4.2 mm of 0.15 m)


def check_sensors(scene) -> None:
    """Raises ValueError naming the first sensor of ``scene`` that is outside the domain, not on a
    solid's surface (within dx/2, bodies at t = 0), or whose normal does not point from that surface
    into the fluid (within 60 degrees of the surface normal)."""
    lo, hi = (np.asarray(a, float) for a in scene.domain)
    dx, dim = float(scene.dx), scene.dim
    for s in scene.sensors:
        x, n = np.asarray(s.position, float), np.asarray(s.normal, float)
        where = f"sensor {s.name!r}"
        if x.shape != (dim,) or n.shape != (dim,):
            raise ValueError(f"{where}: position and normal need {dim} components each (got {x.tolist()}, {n.tolist()})")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(n)) and np.linalg.norm(n) > 0):
            raise ValueError(f"{where}: position {x.tolist()} and normal {n.tolist()} must be finite, the normal nonzero")
        if not s.face >= 0:
            raise ValueError(f"{where}: face must be >= 0 (m), got {s.face}")
        widest = FACE_MAX_FRACTION * float(np.min(hi - lo))
        if s.face > widest:  # a 10 m face on the tank's floor read 390 Pa instead of 1956
            raise ValueError(f"{where}: face {s.face:g} m is wider than {FACE_MAX_FRACTION:g} x the domain's smallest "
                             f"extent ({widest:.3g} m): a sensor averages the wall pressure over its face, which must "
                             f"lie on one flat wall")
        if np.any(x < lo - 1e-9) or np.any(x > hi + 1e-9):
            raise ValueError(f"{where}: position {x.tolist()} is outside the domain {lo.tolist()} .. {hi.tolist()}")
        dists = [b.shape.distance(x[None]) for b in scene.bodies]
        k = int(np.argmin([abs(float(d[0][0])) for d in dists]))
        d, n_s = float(dists[k][0][0]), np.asarray(dists[k][1][0], float)
        if abs(d) > 0.5 * dx:
            raise ValueError(f"{where}: position {x.tolist()} is {abs(d):.3g} m {'inside' if d < 0 else 'away from'} the "
                             f"nearest solid surface ({scene.bodies[k].name!r}); a sensor sits on a wall, within dx/2 = "
                             f"{0.5 * dx:.3g} m of it (for a point inside the fluid use jisph.sensors.probe_pressure)")
        n = n / np.linalg.norm(n)
        if np.linalg.norm(n_s) > 0 and float(np.dot(n, n_s / np.linalg.norm(n_s))) < 0.5:
            raise ValueError(f"{where}: normal {n.round(3).tolist()} does not point from the wall of {scene.bodies[k].name!r} "
                             f"into the fluid (the surface normal there is {(n_s / np.linalg.norm(n_s)).round(3).tolist()})")


def make_sensors(sensors, dim: int):
    """Stack the sensors' sample points: returns (points (m, dim), owner (m,) sensor index, count)."""
    pts, owner = [], []
    for k, s in enumerate(sensors):
        fp = face_points(s.position, s.normal, s.face, dim)
        pts.append(fp)
        owner.append(np.full(len(fp), k))
    if not pts:
        return np.zeros((0, dim)), np.zeros((0,), int), 0
    return np.concatenate(pts), np.concatenate(owner), len(sensors)


def probe_pressure(points, x, p, kernel: Kernel, h, volume, rho0, accel, threshold=0.1):
    """Corrected, fluid-only Shepard pressure at ``points`` (m, dim) from fluid x (n, dim), p (n,).

    ``accel`` = g - a (m/s^2), the acceleration of the hydrostatic correction. Returns (m,) in Pa.
    """
    d = points[:, None, :] - x[None, :, :]  # X_s - x_k
    r = jnp.sqrt(jnp.sum(d * d, axis=-1) + 1e-30)
    w = kernel.w(r, h) * volume
    val = p[None, :] + rho0 * jnp.einsum("mnd,d->mn", d, jnp.asarray(accel, x.dtype))
    den = jnp.sum(w, axis=1)
    # the same guard as the output's: a tiny kernel sum (a particle at the support's edge) squared to 0
    # in float32 and made the derivative 0/0 (NaN) while the value was discarded
    dry = den < threshold
    out = jnp.sum(w * val, axis=1) / jnp.where(dry, 1.0, den)
    return jnp.where(dry, 0.0, out)


def sensor_pressures(sample_points, owner, n_sensors, x, p, kernel, h, volume, rho0, accel, threshold=0.1):
    """Pressure of each sensor (face-averaged), shape (n_sensors,)."""
    vals = probe_pressure(sample_points, x, p, kernel, h, volume, rho0, accel, threshold)
    owner = jnp.asarray(owner)
    tot = jnp.zeros((n_sensors,), vals.dtype).at[owner].add(vals)
    cnt = jnp.zeros((n_sensors,), vals.dtype).at[owner].add(1.0)
    return tot / cnt


def wall_surface_pressure(p_wall, depth, normal, rho0, accel):
    """The pressure at each wall particle's surface point X_s = X_w + d n (numpy, Pa).

    ``State.p_wall`` holds the markers' values carried to the wall particle itself, inside the solid
    (both marker interpolations add rho0 (g - a_w).(X_w - X_marker) to what they read in the
    fluid), which is what the pressure gradient needs. The pressure *on the surface* is that value
    carried back along the same offset: p(X_s) = p_w + rho0 (g - a_w).(X_s - X_w), with X_s - X_w =
    depth * normal (``WallParticles.depth``, ``.normal``). ``accel`` = g - a_w, (dim,) or per wall
    particle (n_w, dim). Dry markers (0) stay 0.

    The difference matters wherever the surface is not vertical: a first-layer wall particle lies up
    to 0.75 dx inside, and on the top of the 3-D bunny at rest (dx 20 mm) the stored values read
    8-10 % above rho0 g depth at the surface point; carried to it, within 0.4 %.
    """
    p_wall = np.asarray(p_wall, float)
    step = np.asarray(depth, float)[:, None] * np.asarray(normal, float)  # X_s - X_w
    a = np.broadcast_to(np.asarray(accel, float), step.shape)
    return np.where(p_wall == 0.0, 0.0, p_wall + rho0 * np.sum(a * step, axis=-1))


def settled_surface(x, dx):
    """The height (y) of a 3-D body of water's free surface at rest (numpy, m): the median over columns
    of dx x dx (x, z) of the top particle's height, plus dx/2 (the physical surface lies dx/2 above the
    top particle centres, as the Dirichlet value says). A high percentile of all heights would pick
    the bumps of a ragged surface and drops left under a lid."""
    x = np.asarray(x, float)
    cols = np.floor(x[:, [0, 2]] / dx).astype(int)
    _, col = np.unique(cols, axis=0, return_inverse=True)
    tops = np.full(col.max() + 1, -np.inf)
    np.maximum.at(tops, col.ravel(), x[:, 1])
    return float(np.median(tops)) + 0.5 * dx
