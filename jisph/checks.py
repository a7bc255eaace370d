"""Build-time checks of a scene under a config: everything that can be refused before compiling."""
from __future__ import annotations

import warnings

import jax
import numpy as np

from .config import CFL_LIMIT, H_OVER_DX_RANGE, time_step
from .geometry import thin_solid_spots
from .validate import RANGES, JisphWarning, advise, check


def _concrete(v):
    """A float of a concrete value, None for a tracer (make_solver under jit: nothing to check)."""
    try:
        return float(v)
    except (TypeError, jax.errors.ConcretizationTypeError, jax.errors.TracerArrayConversionError):
        return None


SOUND_SPEED_MACH = 0.1  # U / c above this: density variations above 1 % (Mach^2)


def check_params(params, scene, warn=True):
    """The traced parameters' values against ``jisph.validate.RANGES`` (refused outside the allowed
    range; with ``warn``, a warning outside the verified one); h_over_dx is ``check_h_over_dx``'s."""
    for k in ("marker_scale", "relaxation_time", "sound_speed"):
        v = _concrete(getattr(params, k))
        if v is not None:
            check(f"params.{k}", v)
            if warn:
                advise(f"params.{k}", v, stacklevel=4)
    c = _concrete(params.sound_speed)
    if warn and c is not None and c < float("inf") and scene.velocity_scale > SOUND_SPEED_MACH * c:
        warnings.warn(f"params.sound_speed = {c:g} m/s is below {1 / SOUND_SPEED_MACH:g} x the scene's velocity scale "
                      f"({scene.velocity_scale:.3g} m/s): density variations above {100 * SOUND_SPEED_MACH**2:g} % "
                      f"(the Lobovsky runs use 60 m/s, 14 x theirs; inf is incompressible)", JisphWarning, stacklevel=3)
    for name, prm in (params.effects or {}).items():
        for k, v in prm.items():
            key = f"effects.{name}.{k}"
            val = _concrete(v)
            if key in RANGES and val is not None:
                check(key, val)


def check_dtype(config):
    if config.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ValueError("Config.dtype='float64' needs jax x64: call jax.config.update('jax_enable_x64', True) first")


def check_h_over_dx(h_over_dx, config):
    lo_h, hi_h = H_OVER_DX_RANGE[0], config.h_over_dx_max
    h = _concrete(h_over_dx) if np.ndim(h_over_dx) == 0 else None
    if h is None:  # traced (nothing to check here) or not a scalar
        if np.ndim(h_over_dx) != 0:
            raise ValueError(f"h_over_dx must be a scalar, got an array of shape {np.shape(h_over_dx)}")
        return
    if not (lo_h * (1 - 1e-6) <= h <= hi_h * (1 + 1e-6)):  # float32 1.6 reads 1.6000000238
        raise ValueError(f"h_over_dx = {float(h_over_dx)} outside the supported range [{lo_h}, {hi_h}] (Config.h_over_dx_max)")


def step_size(scene, config, h0, nu0, g_mag):
    """The time step: Config.dt, or the rule of ``jisph.config.time_step``; refused above the stability limit."""
    dt = float(config.dt) if config.dt is not None else time_step(h0, scene.velocity_scale, config.cfl, nu0, g_mag)
    dt_max = time_step(h0, scene.velocity_scale, CFL_LIMIT, nu0, g_mag)
    if dt > dt_max * (1 + 1e-9):
        raise ValueError(
            f"time step {dt:.4g} s (Config.dt) exceeds the stability limit {dt_max:.4g} s: min of {CFL_LIMIT} h/U "
            f"(h = {h0:.4g} m, U = {scene.velocity_scale:.4g} m/s, the scene's velocity scale), 0.125 h^2/nu and "
            f"0.25 sqrt(h/g); leave Config.dt unset for the default (Config.cfl = {config.cfl})")
    return dt


THIN_SOLID_MAX_FRACTION = 0.25  # of a body's surface points; above: rejected, below: a warning


def check_thin_solids(scene, walls, dx, support, h_over_dx_max):
    """A wall needs (support h_max - dx/2) of solid behind its surface, so a fluid particle at the wall
    has a full kernel support of wall particles and fluid beyond the solid stays outside it. A body
    thinner than that over more than THIN_SOLID_MAX_FRACTION of its surface points (a thin plate) is
    rejected, naming it, its thickness and the dx that would do; thin features of an otherwise thick
    body (a mesh's ears or a sharp tip) get a warning (the bunny at dx = 20 mm: 7 of its 87 surface
    points, the ear tips down to 3 mm)."""
    needed = (support * h_over_dx_max - 0.5) * dx
    for b, body in enumerate(scene.bodies):
        if not np.any(walls.body == b):
            raise ValueError(f"body '{body.name}' holds no wall particle at dx = {dx:g} m (it is thinner than the grid "
                             f"spacing, or outside the domain): the fluid would not see it. Make it at least "
                             f"{1000 * needed:.1f} mm thick or use a smaller dx")
    thin, thickness = thin_solid_spots(scene.shapes, walls, dx, needed, scene.domain)
    if len(thin) == 0:
        return
    first = walls.depth <= dx * (1 + 1e-9)
    for b, body in enumerate(scene.bodies):
        mine = walls.body[thin] == b
        if not mine.any():
            continue
        ids, th = thin[mine], thickness[mine]
        k = int(np.argmin(th))
        where = np.round(walls.x[ids[k]] + walls.depth[ids[k]] * walls.normal[ids[k]], 4).tolist()
        frac = len(ids) / max(1, int(np.sum(first & (walls.body == b))))
        what = (f"body '{body.name}' is thinner than the {1000 * needed:.1f} mm of solid a wall needs behind its "
                f"surface for the kernel support ((support {support:g} x Config.h_over_dx_max {h_over_dx_max:g} - 0.5) "
                f"dx, dx = {dx:g} m) at {len(ids)} of its surface points ({100 * frac:.0f} %), down to about "
                f"{1000 * th[k]:.1f} mm at {where}")
        if frac > THIN_SOLID_MAX_FRACTION:
            raise ValueError(
                f"{what}: too few wall layers, and fluid on both sides would interact through it. Make it at least "
                f"{1000 * needed:.1f} mm thick, use dx <= {th[k] / (support * h_over_dx_max - 0.5):.4g} m, or lower "
                f"Config.h_over_dx_max")
        warnings.warn(f"{what}: the kernel reaches through it there (a thin feature; accepted below "
                      f"{100 * THIN_SOLID_MAX_FRACTION:.0f} % of a body's surface)", JisphWarning, stacklevel=3)


