"""The scene library. Each builder returns a ``Scene``; ``SCENES`` maps names to builders."""
from __future__ import annotations

import math

import numpy as np

from . import effects as fx
from .geometry import Polygon, Tank, fluid_clearance, lattice
from .scene import Body, Scene, Sensor

G = 9.81
RHO_WATER = 997.0


def _fill(shapes, lo, hi, dx, clearance=0.5):
    """Fluid particles on the lattice aligned with ``lo`` inside [lo, hi], at least clearance*dx from
    every solid."""
    pts = lattice(lo, hi, dx, origin=lo)
    ok = fluid_clearance(shapes, pts) >= clearance * dx * (1 - 1e-6)
    return pts[ok]


def hydrostatic_tank(
    dim: int = 2,
    dx: float = 0.01,
    depth: float = 0.2,
    width: float = 0.4,
    breadth: float = 0.2,
    offset: float = 0.0,
    slope_deg: float | None = None,
    nu: float = 1e-6,
    shifting: float = 0.05,
    rho0: float = RHO_WATER,
) -> Scene:
    """Still water of ``depth`` (m) in a tank ``width`` (x) by ``breadth`` (z, 3-D) (paper §3.1).

    ``offset``: the whole tank is shifted by ``offset * dx`` off the wall particles' grid, so no wall
    surface lies half a spacing from a wall-particle layer (an "incompatible" surface). ``slope_deg``: the right wall leans outward at this angle from the
    horizontal (2-D only; None = vertical). Sensor "bottom" at the middle of the floor.
    """
    if dx <= 0 or depth <= 0 or width <= 0:
        raise ValueError(f"hydrostatic_tank: dx, depth and width must be positive (got {dx}, {depth}, {width})")
    if depth < 4 * dx or width < 4 * dx:
        raise ValueError("hydrostatic_tank: the water must be at least 4 dx deep and wide")
    height = depth + max(0.1, 5 * dx)
    o = offset * dx
    if slope_deg is not None:
        if dim != 2:
            raise ValueError("hydrostatic_tank: slope_deg is supported in 2-D only")
        run = height / math.tan(math.radians(slope_deg))
        verts = ((o, o), (width + o, o), (width + o + run, o + height), (o, o + height))
        shape = Polygon(verts, solid_inside=False, thickness=0.0, open_edges=(2,))
        x_hi = width + o + run
    else:
        lo = (o,) * dim
        hi = (width + o, o + height) + ((breadth + o,) if dim == 3 else ())
        shape = Tank(lo, hi, thickness=0.0)
        x_hi = width + o
    shapes = [shape]
    f_lo = np.array((o, o) + ((o,) if dim == 3 else ()))
    f_hi = np.array((x_hi, o + depth) + ((breadth + o,) if dim == 3 else ()))
    x = _fill(shapes, f_lo, f_hi, dx)
    y_top = o + depth
    p = rho0 * G * (y_top - x[:, 1])
    mid = [o + 0.5 * width, o] + ([o + 0.5 * breadth] if dim == 3 else [])
    nrm = [0.0, 1.0] + ([0.0] if dim == 3 else [])
    effs = [fx.gravity((0.0, -G) + ((0.0,) if dim == 3 else ()))]
    if nu > 0:
        effs.append(fx.laminar_viscosity(nu))
    if shifting > 0:
        effs.append(fx.particle_shifting(shifting))
    dom_lo = np.array((o, o) + ((o,) if dim == 3 else ()))
    dom_hi = np.array((x_hi, o + height) + ((breadth + o,) if dim == 3 else ()))
    return Scene(
        name="hydrostatic",
        dim=dim,
        dx=dx,
        rho0=rho0,
        fluid_x=x,
        fluid_u=np.zeros_like(x),
        fluid_p=p,
        bodies=(Body(shape, "tank"),),
        effects=tuple(effs),
        domain=(dom_lo, dom_hi),
        velocity_scale=math.sqrt(2 * G * depth),
        sensors=(Sensor("bottom", tuple(mid), tuple(nrm)),),
        info=dict(depth=depth, surface_y=y_top, floor_y=o, width=width, offset=offset, slope_deg=slope_deg),
    )


SCENES = {"hydrostatic": hydrostatic_tank}
