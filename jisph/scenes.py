"""The scene library. Each builder returns a ``Scene``; ``SCENES`` maps names to builders."""
from __future__ import annotations

import math

import numpy as np

from . import effects as fx
import jax.numpy as jnp

from .geometry import Box, Polygon, Sphere, Tank, fluid_clearance, lattice
from .scene import Body, Scene, Sensor
from .validate import InputError, Range, check

G = 9.81
RHO_WATER = 997.0
_LENGTH = Range(0.0, float("inf"), lo_open=True, hi_open=True, unit="m")


def water_effects(dim: int, nu: float = 1e-6, shifting: float = 0.05, collision: float = 0.5, inelastic: float = 0.8,
                  turbulence: float = 0.0, wall_friction: bool = False) -> list:
    """The effects of the library's water scenes: gravity (y down), laminar viscosity if nu > 0, SPS
    turbulence (Smagorinsky constant ``turbulence``) if turbulence > 0, particle shifting if shifting > 0,
    particle collision (pairs closer than ``collision * dx`` are separated) if collision > 0, inelastic
    collision (approaching pairs closer than ``inelastic * dx`` collide, restitution 0.2) if
    inelastic > 0, the log-law wall function (viscosity nu) if ``wall_friction``. The defaults are the
    library scenes' own. A negative or non-finite coefficient is refused, naming the argument."""
    for k, v in (("nu", nu), ("shifting", shifting), ("collision", collision), ("inelastic", inelastic),
                 ("turbulence", turbulence)):
        check(k, v, Range(0.0, math.inf, hi_open=True), who="water_effects")
    effs = [fx.gravity((0.0, -G) + ((0.0,) if dim == 3 else ()))]
    if nu > 0:
        effs.append(fx.laminar_viscosity(nu))
    if turbulence > 0:
        effs.append(fx.sps_turbulence(turbulence))
    if shifting > 0:
        effs.append(fx.particle_shifting(shifting))
    if collision > 0:
        effs.append(fx.particle_collision(collision))
    if inelastic > 0:
        effs.append(fx.inelastic_collision(inelastic))
    if wall_friction:
        effs.append(fx.wall_friction(nu if nu > 0 else 8.9e-7))
    return effs


def fill(shapes, lo, hi, dx, clearance=0.5, allow_empty=False) -> np.ndarray:
    """Fluid positions (n, dim) on the lattice aligned with ``lo`` inside the box [lo, hi] (m), at least
    ``clearance * dx`` from every solid of ``shapes``. An empty fill is refused (the box lies inside a
    solid or is thinner than dx) unless ``allow_empty``."""
    check("dx", dx, who="fill")
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    pts = lattice(lo, hi, dx, origin=lo)
    ok = fluid_clearance(shapes, pts) >= clearance * dx * (1 - 1e-6)
    if not ok.any() and not allow_empty:
        raise ValueError(f"fill: the region {lo.tolist()} .. {hi.tolist()} m holds no fluid particle at dx = {dx:g} m "
                         f"(it lies inside a solid, or is thinner than dx)")
    return pts[ok]


def water_at_rest(shapes, lo, hi, dx, rho0: float = RHO_WATER, g: float = G, surface: float | None = None):
    """``(x, u, p)``: water at rest filling the box [lo, hi] outside the solids (``fill``), with the
    hydrostatic pressure rho0 g (surface - y) below the free surface at height ``surface`` (default
    hi[1], the box's top). For a user's scene builder, with ``water_effects`` and ``wall_sensor``."""
    x = fill(shapes, lo, hi, dx)
    top = float(np.asarray(hi, float)[1]) if surface is None else float(surface)
    return x, np.zeros_like(x), rho0 * g * (top - x[:, 1])


def wall_sensor(shape, point, name: str, face: float = 0.0) -> Sensor:
    """A pressure sensor on the surface of ``shape`` (a ``jisph.geometry`` shape or mesh solid) at the
    surface point closest to ``point`` (m), facing the fluid (the shape's own normal there)."""
    q = np.asarray(point, float)[None, :]
    phi, n = shape.distance(q)
    return Sensor(name, tuple((q - phi[:, None] * n)[0].tolist()), tuple(n[0].tolist()), float(face))


def hydrostatic_tank(
    dim: int = 2,
    dx: float = 0.01,
    depth: float = 0.2,
    width: float = 0.4,
    breadth: float = 0.2,
    offset: float = 0.0,
    slope_deg: float | None = None,
    sphere_radius: float | None = None,
    nu: float = 1e-6,
    shifting: float = 0.05,
    collision: float = 0.5,
    inelastic: float = 0.8,
    rho0: float = RHO_WATER,
) -> Scene:
    """Still water of ``depth`` (m) in a tank ``width`` (x) by ``breadth`` (z, 3-D) (paper §3.1).

    ``offset``: the whole tank is shifted by ``offset * dx`` off the wall particles' grid, so no wall
    surface lies half a spacing from a wall-particle layer (an "incompatible" surface). ``slope_deg``: the right wall leans outward at this angle from the
    horizontal (2-D only; None = vertical). ``sphere_radius`` (3-D): a fixed sphere (a trimesh
    icosphere, 3 subdivisions, as a mesh solid) of this radius held at mid-depth over the middle of the
    floor, wholly under water. Sensor "bottom" at the middle of the floor.
    """
    for k, v in (("dx", dx), ("depth", depth), ("width", width)):
        check(k, v, _LENGTH, who="hydrostatic_tank")
    if depth < 4 * dx or width < 4 * dx:
        raise ValueError("hydrostatic_tank: the water must be at least 4 dx deep and wide")
    # offsets of a whole dx or more are the same walls on the grid again; a slope above 90 deg overhangs
    check("offset", offset, Range(0.0, 1.0, hi_open=True, unit="dx"), who="hydrostatic_tank")
    if slope_deg is not None:
        check("slope_deg", slope_deg, Range(0.0, 90.0, lo_open=True, unit="deg from the horizontal; 90: vertical"),
              who="hydrostatic_tank")
    if dim == 3:
        check("breadth", breadth, Range(4 * dx, math.inf, hi_open=True, unit="m (at least 4 dx)"), who="hydrostatic_tank")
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
    if sphere_radius is not None:
        if dim != 3:
            raise ValueError("hydrostatic_tank: sphere_radius is supported in 3-D only")
        if not 0 < sphere_radius < min(depth, width, breadth) / 2 - dx:
            raise ValueError(f"hydrostatic_tank: sphere_radius must be in (0, {min(depth, width, breadth) / 2 - dx:g}) m "
                             f"(under water and clear of the walls), got {sphere_radius}")
        import trimesh

        from .mesh import MeshSolid

        ball = trimesh.creation.icosphere(subdivisions=3, radius=sphere_radius)
        centre = np.array([o + width / 2, o + depth / 2, o + breadth / 2])
        shapes.append(MeshSolid(np.asarray(ball.vertices, float) + centre, np.asarray(ball.faces, int), name="sphere"))
    f_lo = np.array((o, o) + ((o,) if dim == 3 else ()))
    f_hi = np.array((x_hi, o + depth) + ((breadth + o,) if dim == 3 else ()))
    x = fill(shapes, f_lo, f_hi, dx)
    y_top = o + depth
    p = rho0 * G * (y_top - x[:, 1])
    # the depth this much water has once it fills the tank (the lattice leaves gaps along a slope)
    vol = len(x) * dx**dim
    if sphere_radius is not None:  # the water around the sphere (the icosphere's own volume)
        vol += float(trimesh.Trimesh(ball.vertices, ball.faces).volume)
    if slope_deg is not None:
        a_, b_ = run / (2 * height), width
        depth_volume = (-b_ + math.sqrt(b_ * b_ + 4 * a_ * vol)) / (2 * a_)
    else:
        depth_volume = vol / (width * (breadth if dim == 3 else 1.0))
    mid = [o + 0.5 * width, o] + ([o + 0.5 * breadth] if dim == 3 else [])
    nrm = [0.0, 1.0] + ([0.0] if dim == 3 else [])
    effs = water_effects(dim, nu, shifting, collision, inelastic)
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
        bodies=(Body(shape, "tank"),) + tuple(Body(sh, "sphere") for sh in shapes[1:]),
        effects=tuple(effs),
        domain=(dom_lo, dom_hi),
        velocity_scale=math.sqrt(2 * G * depth),
        sensors=(Sensor("bottom", tuple(mid), tuple(nrm)),),
        info=dict(depth=depth, depth_volume=depth_volume, surface_y=y_top, floor_y=o, width=width, offset=offset,
                  slope_deg=slope_deg, sphere_radius=sphere_radius, breadth=breadth if dim == 3 else None, time_scale=math.sqrt(depth / G), pressure_scale=rho0 * G * depth),
    )


def gate_lift(speed: float, travel: float, dim: int):
    """Rigid upward motion at constant ``speed`` (m/s) from t = 0 until lifted by ``travel`` (m)."""
    return gate_slide(speed, travel, np.eye(dim)[1], dim)


def lobovsky_dam_break(
    dim: int = 2,
    dx: float = 0.005,
    water_height: float = 0.3,
    gate_speed: float | None = 4.53,
    nu: float = 8.9e-7,
    shifting: float = 0.05,
    collision: float = 0.5,
    inelastic: float = 0.8,
    turbulence: float = 0.0,
    wall_friction: bool = False,
    lid: bool = False,
    rho0: float = RHO_WATER,
) -> Scene:
    """Lobovský et al. (2014) dam break (see ../shared/data/README.md): tank 1.61 m x 0.6 m
    (x 0.15 m in 3-D), reservoir 0.6 m long filled to ``water_height``, a gate at x = 0.6 m lifted at
    ``gate_speed`` (m/s; t = 0 at its first motion; None removes it at t = 0), sensors 1-4 on the
    downstream wall at 3, 15, 30, 80 mm above the bed (centreline, 4.2 mm face). ``turbulence``: the
    Smagorinsky constant of the SPS eddy viscosity (0: none; the constants tried: docs/history.md, Lobovský 2-D sensors). ``wall_friction``: the log-law wall function
    (``jisph.effects.wall_friction``) on every wall. ``lid``: the tank
    closed at its top, 0.6 m (the run-up of the H = 600 mm case climbs over an open tank's wall)."""
    for k, v in (("dx", dx), ("water_height", water_height)):
        check(k, v, _LENGTH, who="lobovsky_dam_break")
    if water_height < 4 * dx:  # dx 0.5 m ran with one particle
        raise InputError("water_height", f"{water_height} m is less than 4 dx = {4 * dx:g} m: too few particles",
                         "lobovsky_dam_break")
    if water_height > 0.6:
        raise ValueError(f"lobovsky_dam_break: water_height {water_height} m does not fit the 0.6 m tank")
    # 0 would keep the gate shut and a negative speed drive it through the floor; "no gate" is None
    if gate_speed is not None and not (math.isfinite(gate_speed) and gate_speed > 0):
        raise ValueError(f"lobovsky_dam_break: gate_speed must be a finite speed > 0 (m/s), got {gate_speed}; for no gate "
                         f"write gate_speed = \"none\" in a scene file (None in Python)")
    L, Ht, B, res = 1.61, 0.6, 0.15, 0.6
    z = (B,) if dim == 3 else ()
    tank = Tank((0.0,) * dim, (L, Ht) + z, thickness=0.0)
    bodies = [Body(tank, "tank")]
    layers = 4
    if gate_speed is not None:
        thick = layers * dx
        gate = Box((res, 0.0) + ((0.0,) if dim == 3 else ()), (res + thick, water_height + 0.1) + z)
        bodies.append(Body(gate, "gate", gate_lift(gate_speed, water_height + 0.15, dim)))
    if lid:
        pad = (-layers * dx,) if dim == 3 else ()
        bodies.append(Body(Box((-layers * dx, Ht) + pad, (L + layers * dx, Ht + layers * dx) + tuple(B - q for q in pad)), "lid"))
    shapes = [b.shape for b in bodies]
    x = fill(shapes, np.zeros(dim), np.array((res, water_height) + z), dx)
    p = rho0 * G * (water_height - x[:, 1])
    effs = water_effects(dim, nu, shifting, collision, inelastic, turbulence, wall_friction)
    zc = (0.5 * B,) if dim == 3 else ()
    nrm = (-1.0, 0.0) + ((0.0,) if dim == 3 else ())
    sensors = tuple(Sensor(f"sensor{k + 1}", (L, yk) + zc, nrm, face=0.0042) for k, yk in enumerate((0.003, 0.015, 0.03, 0.08)))
    return Scene(
        name="lobovsky",
        dim=dim,
        dx=dx,
        rho0=rho0,
        fluid_x=x,
        fluid_u=np.zeros_like(x),
        fluid_p=p,
        bodies=tuple(bodies),
        effects=tuple(effs),
        domain=(np.zeros(dim), np.array((L, Ht + (0.0 if lid else 0.3)) + z)),
        velocity_scale=2.5 * math.sqrt(G * water_height),
        sensors=sensors,
        info=dict(water_height=water_height, gate_speed=gate_speed, tank_length=L, reservoir=res,
                  time_scale=math.sqrt(water_height / G), pressure_scale=rho0 * G * water_height),
    )


OBSTACLES = ("step", "wedge", "cylinder", "plate")


def obstacle_dam_break(
    dim: int = 2,
    dx: float = 0.01,
    obstacle: str = "wedge",
    water_height: float = 0.2,
    column_width: float = 0.25,
    nu: float = 1e-6,
    shifting: float = 0.05,
    collision: float = 0.5,
    inelastic: float = 0.8,
    rho0: float = RHO_WATER,
    cusp_fill: float = 1.0,
) -> Scene:
    """A water column (``column_width`` x ``water_height``, instant release) in a tank 0.8 m x 0.5 m
    that runs over a solid on the floor at x = 0.5 m: ``"step"`` (block 0.1 m x 0.06 m: convex top
    corners, concave foot corners), ``"wedge"`` (triangle 0.16 m wide, 0.08 m tall: a sharp convex
    apex, concave feet), ``"cylinder"`` (disc of radius 0.05 m resting on the floor: concave cusps) or
    ``"plate"`` (a thin vertical plate, 30 mm x 0.12 m: two convex corners close together; it needs
    dx <= 11 mm at h_over_dx_max 1.6, so the kernel support does not reach through it).
    2-D; the walls need not conform to the grid. Sensor "obstacle" on the obstacle's upstream face.

    ``cusp_fill`` (cylinder only, in units of dx): the two cusps where the gap between disc and floor
    is narrower than ``cusp_fill * dx`` are solid (a box under the disc, body "cusp fill", as wide as
    the gap is narrow, its top where the gap is ``cusp_fill * dx``). A gap below a particle spacing
    holds less than one particle between the two walls' lattices, and the tangent contact (0) went
    unstable in 4 of 10 perturbed starts at dx 10 mm, filled in 0 of 12 (docs/results.md); the fill
    shrinks with dx."""
    if dim != 2:
        raise ValueError("obstacle_dam_break: 2-D only (dim = 2)")
    if cusp_fill < 0:
        raise ValueError(f"obstacle_dam_break: cusp_fill must be >= 0 (in units of dx), got {cusp_fill}")
    if obstacle not in OBSTACLES:
        raise ValueError(f"obstacle_dam_break: obstacle {obstacle!r} is not one of {list(OBSTACLES)}")
    for k, v in (("dx", dx), ("water_height", water_height), ("column_width", column_width)):
        check(k, v, _LENGTH, who="obstacle_dam_break")
    L, Ht = 0.8, 0.5
    if water_height > Ht - 0.05 or column_width > 0.4:
        raise ValueError(f"obstacle_dam_break: the water ({column_width} x {water_height} m) must fit left of the "
                         f"obstacle (width <= 0.4 m) and below the tank top (height <= {Ht - 0.05} m)")
    if water_height < 4 * dx or column_width < 4 * dx:
        raise ValueError("obstacle_dam_break: the water must be at least 4 dx deep and wide")
    tank = Tank((0.0, 0.0), (L, Ht), 4 * dx)
    if obstacle == "step":
        solid = Box((0.45, -4 * dx), (0.55, 0.06))
        probe = ((0.45, 0.03), (-1.0, 0.0))
    elif obstacle == "plate":
        solid = Box((0.5, -4 * dx), (0.53, 0.12))
        probe = ((0.5, 0.06), (-1.0, 0.0))
    elif obstacle == "wedge":
        solid = Polygon(((0.42, -4 * dx), (0.58, -4 * dx), (0.58, 0.0), (0.5, 0.08), (0.42, 0.0)))
        probe = ((0.46, 0.04), (-1.0 / math.sqrt(2), 1.0 / math.sqrt(2)))
    else:
        solid = Sphere((0.5, 0.05), 0.05)
        probe = ((0.5 - 0.05 / math.sqrt(2), 0.05 + 0.05 / math.sqrt(2)), (-1.0 / math.sqrt(2), 1.0 / math.sqrt(2)))
    bodies = (Body(tank, "tank"), Body(solid, obstacle))
    if obstacle == "cylinder" and cusp_fill > 0:
        gap, radius = cusp_fill * dx, 0.05
        half = math.sqrt(gap * (2.0 * radius - min(gap, radius)))
        bodies = bodies + (Body(Box((0.5 - half, -4 * dx), (0.5 + half, min(gap, radius))), "cusp fill"),)
    shapes = [b.shape for b in bodies]
    x = fill(shapes, np.zeros(2), np.array((column_width, water_height)), dx)
    p = rho0 * G * (water_height - x[:, 1])
    return Scene(
        name="obstacle", dim=2, dx=dx, rho0=rho0, fluid_x=x, fluid_u=np.zeros_like(x), fluid_p=p, bodies=bodies,
        effects=tuple(water_effects(2, nu, shifting, collision, inelastic)), domain=(np.zeros(2), np.array((L, Ht + 0.2))),
        velocity_scale=2.5 * math.sqrt(G * water_height), sensors=(Sensor("obstacle", probe[0], probe[1]),),
        info=dict(obstacle=obstacle, water_height=water_height, time_scale=math.sqrt(water_height / G),
                  pressure_scale=rho0 * G * water_height),
    )


def gate_slide(speed: float, travel: float, direction, dim: int = 3):
    """Rigid motion along ``direction`` at constant ``speed`` (m/s) from t = 0 until ``travel`` (m)."""
    e = np.asarray(direction, float)
    e = e / np.linalg.norm(e)

    def motion(t):
        ej = jnp.asarray(e)
        moved = speed * t
        return ej * jnp.minimum(moved, travel), ej * jnp.where(moved < travel, speed, 0.0), jnp.zeros((dim,))

    return motion


def bunny_drop(
    dx: float = 0.02,
    mesh: str | None = None,
    water_height: float = 0.2,
    gate_speed: float = 1.0,
    tank: tuple = (0.5, 1.0, 0.3),
    gate_level: float = 0.33,
    bunny_scale: float = 1.0,
    seat: float = 0.008,
    at_rest: bool = False,
    lid: bool = False,
    nu: float = 1e-6,
    shifting: float = 0.05,
    collision: float = 0.5,
    inelastic: float = 0.8,
    rho0: float = RHO_WATER,
) -> Scene:
    """Seed paper §3.3: the Stanford bunny on the floor at the centre of a tank (``tank`` = length x
    height x breadth, m); water ``water_height`` deep held above it on two horizontal gates at
    ``gate_level`` that slide apart in -x and +x at ``gate_speed`` (m/s) from t = 0. ``mesh``: the bunny
    file (default stanford_bunny/bun_zipper_res3.ply of the data folder, ``jisph.reference``), repaired and placed with its base
    on the floor (jisph.mesh), pushed ``seat`` m into it: the shipped bunny's base is open and uneven
    (the rims of its holes lie 0-6 mm above its lowest vertex), and resting on its lowest vertex it
    left a sliver of "fluid" 2-7 mm thick under it, which no particle can fill but wall particles
    faced (normals pointing down into the floor; in still water particles next to the base were
    pushed into it). Sensors on the bunny: "back" (its highest point) and "front".
    ``at_rest``: start from the state the drop should end in instead: as many particles (to within
    one lattice layer) filling the tank from its floor at rest with the hydrostatic pressure, and no
    gates (they have slid away): the check of the bunny's pressure against rho g depth without
    waiting seconds for the sloshing to die out. ``lid``: the tank is closed at its top (a lid
    ``4 dx`` thick): splash the method throws higher than the walls then stays in the tank (with it
    open, one particle flew over the 1 m wall at 0.6 s and fell outside, where there is no floor)."""
    import os

    from .mesh import load_mesh
    from .reference import find_data

    for k, v in (("dx", dx), ("water_height", water_height)):
        check(k, v, _LENGTH, who="bunny_drop")
    check("gate_speed", gate_speed, Range(0.0, math.inf, lo_open=True, hi_open=True, unit="m/s"), who="bunny_drop")
    if water_height < 2 * dx:
        raise InputError("water_height", f"{water_height} m is less than 2 dx = {2 * dx:g} m: too few particles",
                         "bunny_drop")
    if not (len(tank) == 3 and all(isinstance(v, (int, float)) and math.isfinite(v) and v > 0 for v in tank)):
        raise InputError("tank", f"must be three lengths > 0 (length x height x breadth, m), got {list(tank)}", "bunny_drop")
    L, Ht, B = (float(v) for v in tank)
    check("bunny_scale", bunny_scale, Range(0.0, math.inf, lo_open=True, hi_open=True), who="bunny_drop")
    check("gate_level", gate_level, Range(0.0, math.inf, lo_open=True, hi_open=True, unit="m"), who="bunny_drop")
    if gate_level + water_height > Ht - 2 * dx:
        raise ValueError(f"bunny_drop: the water (gate_level {gate_level} + water_height {water_height} m) must stay "
                         f"below the tank top ({Ht} m)")
    path = mesh or find_data(os.path.join("stanford_bunny", "bun_zipper_res3.ply"))
    raw = load_mesh(path)
    lo, hi = raw.bounds()
    centre = np.array([0.5 * L, 0.0, 0.5 * B])
    # seat 5 m sank the bunny through the floor ("holds no wall particle"): at most a quarter of its height
    check("seat", seat, Range(0.0, 0.25 * (hi[1] - lo[1]) * bunny_scale, unit="m (how far the base is pushed into the "
                              "floor; at most a quarter of the bunny's height)"), who="bunny_drop")
    shift = centre - np.array([0.5 * (lo[0] + hi[0]) * bunny_scale, lo[1] * bunny_scale + seat, 0.5 * (lo[2] + hi[2]) * bunny_scale])
    bunny = load_mesh(path, scale=bunny_scale, translate=shift, name="bunny")
    blo, bhi = bunny.bounds()
    if bhi[1] > gate_level - 2 * dx or np.any(blo[[0, 2]] < 0) or bhi[0] > L or bhi[2] > B:
        raise ValueError(f"bunny_drop: the bunny ({np.round(bhi - blo, 3).tolist()} m) does not fit under the gates at "
                         f"{gate_level} m in the tank {tank}")
    th = 4 * dx
    tank_shape = Tank((0.0, 0.0, 0.0), (L, Ht, B), th)
    y0, y1 = gate_level - th, gate_level
    left = Box((-0.5 * L - th, y0, -th), (0.5 * L, y1, B + th))
    right = Box((0.5 * L, y0, -th), (1.5 * L + th, y1, B + th))
    travel = 0.5 * L + th
    bodies = (Body(tank_shape, "tank"), Body(bunny, "bunny"),
              Body(left, "gate_left", gate_slide(gate_speed, travel, (-1.0, 0.0, 0.0))),
              Body(right, "gate_right", gate_slide(gate_speed, travel, (1.0, 0.0, 0.0))))
    shapes = [b.shape for b in bodies]
    x = fill(shapes, np.array([0.0, gate_level, 0.0]), np.array([L, gate_level + water_height, B]), dx)
    p = rho0 * G * (gate_level + water_height - x[:, 1])
    if lid:
        bodies = bodies + (Body(Box((-th, Ht, -th), (L + th, Ht + th, B + th)), "lid"),)
        shapes = [b.shape for b in bodies]
    if at_rest:
        bodies = (bodies[:2] + bodies[4:])  # the gates have slid away
        shapes = [b.shape for b in bodies]
        n_drop, level = len(x), dx
        while True:  # the lowest whole number of lattice layers that holds the drop's particles
            x = fill(shapes, np.zeros(3), np.array([L, level, B]), dx, allow_empty=True)
            if len(x) >= n_drop or level > Ht - 2 * dx:
                break
            level += dx
        p = rho0 * G * (x[:, 1].max() + 0.5 * dx - x[:, 1])
    top = bunny.vertices[np.argmax(bunny.vertices[:, 1])]
    front = bunny.vertices[np.argmin(bunny.vertices[:, 0])]
    sensors = (Sensor("back", tuple(top), (0.0, 1.0, 0.0)), Sensor("front", tuple(front), (-1.0, 0.0, 0.0)))
    return Scene(
        name="bunny", dim=3, dx=dx, rho0=rho0, fluid_x=x, fluid_u=np.zeros_like(x), fluid_p=p, bodies=bodies,
        effects=tuple(water_effects(3, nu, shifting, collision, inelastic)), domain=(np.zeros(3), np.array((L, Ht if lid else Ht + 0.2, B))),
        velocity_scale=math.sqrt(2 * G * (gate_level + water_height)), sensors=sensors,
        info=dict(water_height=water_height, gate_level=gate_level, gate_speed=gate_speed, mesh=path, at_rest=at_rest, lid=lid,
                  mesh_repairs=list(bunny.repairs), bunny_bounds=[blo.tolist(), bhi.tolist()],
                  time_scale=math.sqrt((gate_level + water_height) / G),
                  pressure_scale=rho0 * G * (gate_level + water_height)),
    )


def taylor_green(dim: int = 2, n: int = 50, reynolds: float = 100.0, length: float = 1.0, speed: float = 1.0,
                 rho0: float = 1000.0, shifting: float = 0.5) -> Scene:
    """The Taylor-Green vortex in the periodic box [0, L)^dim, ``n`` particles per side (dx = L / n):
    u = U sin(k x) cos(k y), v = -U cos(k x) sin(k y) (and w = 0 in 3-D, the field independent of z),
    k = 2 pi / L, p = (rho0 U^2 / 4) (cos 2 k x + cos 2 k y). In 2-D it is an exact solution of the
    Navier-Stokes equations: the velocity decays as exp(-2 nu k^2 t) = exp(-8 pi^2 nu t / L^2), with
    nu = U L / Re (``jisph.exact.taylor_green``); in 3-D the same field is the 2-D one repeated
    along z. No gravity; viscosity, particle shifting and particle collision as the water scenes."""
    check("n", n, Range(4, 100000), who="taylor_green")
    for k, v in (("reynolds", reynolds), ("length", length), ("speed", speed), ("rho0", rho0)):
        check(k, v, Range(0.0, math.inf, lo_open=True, hi_open=True), who="taylor_green")
    if dim not in (2, 3):
        raise ValueError(f"taylor_green: dim must be 2 or 3, got {dim!r}")
    dx = length / n
    g = (np.arange(n) + 0.5) * dx
    x = np.stack([m.ravel() for m in np.meshgrid(*([g] * dim), indexing="ij")], -1)
    k = 2 * math.pi / length
    u = np.zeros_like(x)
    u[:, 0] = speed * np.sin(k * x[:, 0]) * np.cos(k * x[:, 1])
    u[:, 1] = -speed * np.cos(k * x[:, 0]) * np.sin(k * x[:, 1])
    p = 0.25 * rho0 * speed**2 * (np.cos(2 * k * x[:, 0]) + np.cos(2 * k * x[:, 1]))
    nu = speed * length / reynolds
    effs = [fx.laminar_viscosity(nu)]
    if shifting > 0:
        effs.append(fx.particle_shifting(shifting))
    effs.append(fx.particle_collision(0.5))
    return Scene(name=f"taylor_green_{dim}d", dim=dim, dx=dx, rho0=rho0, fluid_x=x, fluid_u=u, fluid_p=p, bodies=(),
                 effects=tuple(effs), domain=(np.zeros(dim), np.full(dim, length)), velocity_scale=speed,
                 periodic=(True,) * dim, free_surface=False,
                 info={"reynolds": reynolds, "length": length, "speed": speed, "nu": nu, "n": n})


def poiseuille(n: int = 40, length: int = 12, offset: float = 0.3, reynolds: float = 0.0125, width: float = 1e-3,
               nu: float = 1e-6, rho0: float = 1000.0) -> Scene:
    """Plane Poiseuille flow between no-slip walls at y = 0 and y = H (``width``), ``n`` particles
    across, periodic along x over ``length`` spacings, driven from rest by the body force F along x
    for which the steady centreline speed is U = F H^2 / (8 nu) with Re = U H / nu = ``reynolds``
    (Morris et al. 1997's case at the default). The channel is off the wall particles' grid by
    ``offset`` dx as ``hydrostatic_tank``'s tank: for offset < 0.5 their first layer lies
    (0.5 + offset) dx inside the bottom wall and (0.5 - offset) dx inside the top one (offset 0: dx/2
    in both, on the grid); the fluid starts on the lattice dx/2 from each wall. Exact profile and
    start-up: ``jisph.exact.poiseuille``."""
    check("n", n, Range(4, 100000), who="poiseuille")
    check("length", length, Range(3, 100000), who="poiseuille")
    check("offset", offset, Range(0.0, 1.0, hi_open=True), who="poiseuille")
    for k, v in (("reynolds", reynolds), ("width", width), ("nu", nu), ("rho0", rho0)):
        check(k, v, Range(0.0, math.inf, lo_open=True, hi_open=True), who="poiseuille")
    dx = width / n
    speed = reynolds * nu / width
    force = 8 * nu * speed / width**2
    lx = length * dx
    gx, gy = (np.arange(length) + 0.5) * dx, (np.arange(n) + 0.5) * dx
    x = np.stack([m.ravel() for m in np.meshgrid(gx, gy, indexing="ij")], -1)
    big = 10 * width
    bodies = (Body(Box((-big, -big), (big, 0.0)), "bottom"), Body(Box((-big, width), (big, width + big)), "top"))
    effs = (fx.laminar_viscosity(nu), fx.gravity((force, 0.0)))
    return Scene(name="poiseuille_2d", dim=2, dx=dx, rho0=rho0, fluid_x=x, fluid_u=np.zeros_like(x),
                 fluid_p=np.zeros(len(x)), bodies=bodies, effects=effs, domain=(np.zeros(2), np.array([lx, width])),
                 velocity_scale=speed, grid_origin=(0.0, -offset * dx), periodic=(True, False), free_surface=False,
                 info={"width": width, "nu": nu, "force": force, "speed": speed, "reynolds": reynolds, "offset": offset})


def lid_driven_cavity(n: int = 100, reynolds: float = 100.0, length: float = 1.0, speed: float = 1.0,
                      rho0: float = 1000.0, shifting: float = 0.5) -> Scene:
    """The lid-driven square cavity [0, L]^2, ``n`` x ``n`` particles: no-slip walls, the lid (y = L)
    sliding along x at U, Re = U L / nu; no gravity, no free surface. The lid's wall particles stay in
    place and carry the wall velocity U (a belt, not a moving block). Reference: Ghia, Ghia & Shin
    (1982), ``jisph.exact.ghia_re100``. Viscosity, particle shifting and particle collision as
    ``taylor_green``."""
    check("n", n, Range(4, 100000), who="lid_driven_cavity")
    for k, v in (("reynolds", reynolds), ("length", length), ("speed", speed), ("rho0", rho0)):
        check(k, v, Range(0.0, math.inf, lo_open=True, hi_open=True), who="lid_driven_cavity")
    dx = length / n
    g = (np.arange(n) + 0.5) * dx
    x = np.stack([m.ravel() for m in np.meshgrid(g, g, indexing="ij")], -1)
    t = 4 * dx
    belt = (lambda t_: (jnp.zeros(2), jnp.asarray([speed, 0.0]), jnp.zeros(2)))
    bodies = (Body(Tank((0.0, 0.0), (length, length), t), "cavity"),
              Body(Box((-t, length), (length + t, length + t)), "lid", motion=belt))
    nu = speed * length / reynolds
    effs = [fx.laminar_viscosity(nu)]
    if shifting > 0:
        effs.append(fx.particle_shifting(shifting))
    effs.append(fx.particle_collision(0.5))
    return Scene(name="lid_driven_cavity", dim=2, dx=dx, rho0=rho0, fluid_x=x, fluid_u=np.zeros_like(x),
                 fluid_p=np.zeros(len(x)), bodies=bodies, effects=tuple(effs),
                 domain=(np.zeros(2), np.full(2, length)), velocity_scale=speed, free_surface=False,
                 info={"reynolds": reynolds, "length": length, "speed": speed, "nu": nu, "n": n})


SCENES = {"hydrostatic": hydrostatic_tank, "lobovsky": lobovsky_dam_break, "obstacle": obstacle_dam_break,
          "bunny": bunny_drop, "taylor_green": taylor_green, "poiseuille": poiseuille,
          "lid_driven_cavity": lid_driven_cavity}
