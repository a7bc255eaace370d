"""The allowed range of every physical input, in one table, and the checks every entry point makes.

Scene builders, effect builders, ``Config``, ``default_params``/``make_solver``, scene files, ``--set``
and the CLI's options all check their values here, before anything is compiled or written:

* a value outside its **allowed** range raises ``InputError`` (a ``ValueError``) naming the key, the
  value and the range; scene files prefix the file and the dotted key;
* a value inside it but outside the range the method was **verified** for warns (``JisphWarning``),
  naming the key (the CLI prints the warning and the run's metadata keeps it);
* resources: a particle count that does not fit the memory (``check_memory``), an output path that
  cannot be a directory (``check_out_dir``).

``RANGES`` is the reference (``jisph scenes`` prints it beside each parameter); effects' parameters are
keyed ``effects.NAME.PARAM``.
"""
from __future__ import annotations

import math
import os
import warnings
from contextlib import contextmanager
from typing import NamedTuple

__all__ = ["Range", "RANGES", "InputError", "JisphWarning", "check", "advise", "collected", "available_memory",
           "estimate_memory", "check_memory", "check_lattice", "check_out_dir"]


class InputError(ValueError):
    """A value outside its allowed range. ``key`` names it (a builder argument, ``params.NAME``,
    ``effects.NAME.PARAM``, ``dx``), ``problem`` says what is wrong (the message without the key), so a
    scene file can put its own dotted key in front."""

    def __init__(self, key: str, problem: str, who: str = ""):
        self.key, self.problem = key, problem
        super().__init__(f"{who + ': ' if who else ''}{key} {problem}")


class JisphWarning(UserWarning):
    """A legal value outside what the method was verified for, or a resource close to its limit."""


class Range(NamedTuple):
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False  # lo itself not allowed
    hi_open: bool = False
    unit: str = ""
    verified: tuple | None = None  # (lo, hi): outside it a warning
    why: str = ""  # what the verified range rests on

    def allows(self, v: float) -> bool:
        if not (isinstance(v, (int, float)) and not math.isnan(v)):
            return False
        above = v > self.lo if self.lo_open else v >= self.lo
        below = v < self.hi if self.hi_open else v <= self.hi
        return above and below and (math.isfinite(v) or math.isinf(self.hi) and v == self.hi)

    def text(self) -> str:
        lo = "(" if self.lo_open else "["
        hi = ")" if self.hi_open else "]"
        s = f"{lo}{self.lo:g}, {self.hi:g}{hi}"
        return s + (f" {self.unit}" if self.unit else "")


_POS = dict(lo=0.0, lo_open=True, hi_open=True)
_NONNEG = dict(lo=0.0, hi_open=True)

RANGES = {
    # Params (traced)
    "params.h_over_dx": Range(1.0, 1.6, why="the upper end is Config.h_over_dx_max (at most 1.6: h/dx 2.0 let the "
                                              "still tank drift, docs/results.md, stability)"),
    "params.marker_scale": Range(**_POS, unit="dx", verified=(0.0, 3.0),
                                 why="1: on the surface, 2: the mirror point; notebooks/01 sweeps 0.5-1.5; at 100 the "
                                     "tank's bottom sensor read 522 Pa instead of 1956 Pa"),
    "params.relaxation_time": Range(0.0, math.inf, lo_open=True, unit="s", why="inf: no density-invariance term"),
    "params.sound_speed": Range(0.0, math.inf, lo_open=True, unit="m/s",
                                why="inf: incompressible; below 10 x the scene's velocity scale the density varies "
                                    "by more than 1 %"),
    # effects (traced)
    "effects.laminar_viscosity.nu": Range(**_NONNEG, unit="m^2/s"),
    "effects.sps_turbulence.smagorinsky": Range(**_NONNEG, verified=(0.0, 0.3),
                                                why="the Smagorinsky constants of the literature, 0.1-0.2"),
    "effects.particle_shifting.coefficient": Range(**_NONNEG, verified=(0.0, 0.5),
                                                   why="0.05-0.3 measured, docs/history.md"),
    "effects.particle_shifting.max_shift": Range(0.0, 1.0, lo_open=True, unit="dx per step"),
    "effects.particle_collision.min_distance": Range(0.0, 1.0, hi_open=True, unit="dx",
                                                     why="at 1 every lattice neighbour would be pushed"),
    "effects.inelastic_collision.distance": Range(0.0, 1.0, hi_open=True, unit="dx"),
    "effects.inelastic_collision.restitution": Range(0.0, 1.0),
    "effects.wall_friction.nu": Range(**_POS, unit="m^2/s"),
    "effects.wall_friction.kappa": Range(**_POS),
    "effects.wall_friction.roughness": Range(1.0, math.inf, lo_open=True, hi_open=True),
    # scene data
    "dx": Range(**_POS, unit="m"),
    "rho0": Range(**_POS, unit="kg/m^3"),
}


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, (int, float)) else repr(v)


def check(key: str, value, rng: Range | None = None, who: str = "") -> float:
    """``value`` as a float if ``RANGES[key]`` (or ``rng``) allows it; else ``InputError`` naming
    ``key`` (after ``who``, e.g. the builder), the value and the range."""
    rng = rng or RANGES[key]
    why = f" ({rng.why})" if rng.why and rng.verified is None else ""  # a verified range's note is for the warning
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(key, f"must be a number in {rng.text()}, got {value!r}{why}", who) from None
    if not rng.allows(v):
        raise InputError(key, f"must be in {rng.text()}, got {_fmt(v)}{why}", who)
    return v


def advise(key: str, value, rng: Range | None = None, stacklevel: int = 3) -> str | None:
    """Warn (``JisphWarning``) when ``value`` lies outside the verified range of ``key``; the message, or None."""
    rng = rng or RANGES[key]
    if rng.verified is None:
        return None
    lo, hi = rng.verified
    v = float(value)
    if lo <= v <= hi:
        return None
    msg = (f"{key} = {_fmt(v)} is outside the range the method was verified for, [{lo:g}, {hi:g}]"
           + (f" {rng.unit}" if rng.unit else "") + (f" ({rng.why})" if rng.why else ""))
    warnings.warn(msg, JisphWarning, stacklevel=stacklevel)
    return msg


@contextmanager
def collected():
    """``with collected() as msgs:`` records the ``JisphWarning``s raised inside (``msgs`` is filled on
    leaving the block); other warnings pass on."""
    msgs: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", JisphWarning)
        yield msgs
    for w in caught:
        if issubclass(w.category, JisphWarning):
            if str(w.message) not in msgs:
                msgs.append(str(w.message))
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


# ----------------------------------------------------------------------------------------------- resources

def available_memory() -> int:
    """Bytes the run may use: the first JAX device's limit where it reports one (a GPU), else the
    smaller of the physical memory and the container's limit (cgroup ``memory.max``)."""
    try:
        import jax

        stats = jax.devices()[0].memory_stats() or {}
        if stats.get("bytes_limit"):
            return int(stats["bytes_limit"])
    except Exception:
        pass
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as f:
                text = f.read().strip()
            if text.isdigit():
                total = min(total, int(text))
        except OSError:
            pass
    return int(total)


PAIR_BYTES = 216  # of pair quantities per neighbour slot of a fluid row (docs/gpu.md: 41 kB per 3-D particle)
WALL_BYTES = 200


def estimate_memory(n_fluid: int, n_wall: int, dim: int, config) -> int:
    """Bytes of one compiled chunk, from the neighbour slots per fluid row (the ball of radius
    support h_max + skin, times the capacity margin) at ``PAIR_BYTES`` each; float64 doubles it. The
    fit of docs/gpu.md (41.1 kB per fluid particle in 3-D at h_max 1.4) is this formula within 5 %."""
    from .kernels import get_kernel

    r = get_kernel(config.kernel, dim).support * config.h_over_dx_max + config.skin
    ball = math.pi * r * r if dim == 2 else 4.0 / 3.0 * math.pi * r**3
    slots = config.neighbor_capacity * ball
    per = 2 if config.dtype == "float64" else 1
    return int(per * (n_fluid * slots * PAIR_BYTES + n_wall * WALL_BYTES))


def _gib(b) -> str:
    return f"{b / 2**30:.3g} GiB"


def check_memory(n_fluid: int, n_wall: int, dim: int, dx: float, config):
    """Refuse a particle count whose estimated memory (``estimate_memory``) exceeds what this machine has."""
    need, have = estimate_memory(n_fluid, n_wall, dim, config), available_memory()
    if need > have:
        raise InputError("dx", f"{dx:g} m gives {n_fluid:,} fluid particles, about {_gib(need)} for the step "
                         f"(estimate: jisph.validate.estimate_memory); this machine has {_gib(have)}. Use a larger dx "
                         f"(memory scales as dx^-{dim}) or a smaller Config.h_over_dx_max")


def check_lattice(n_points: float, dim: int, dx: float):
    """Refuse a lattice of ``n_points`` whose coordinates and the fill's distance arrays (about 16 of
    its size) would not fit the memory: before numpy tries to allocate them (the 3-D dam break at
    dx 0.5 mm was killed at 18.5 GB with the coordinates alone estimated at 15.5 GB)."""
    need, have = 16 * 8 * dim * n_points, available_memory()  # the fill's distance arrays: ~16 of them
    if need > have:
        raise InputError("dx", f"{dx:g} m gives a lattice of {n_points:.3g} points, about {_gib(need)} to build "
                         f"it; this machine has {_gib(have)}. Use a larger dx")


def check_out_dir(path: str, what: str = "--out"):
    """Refuse an output path that cannot become a directory (an existing file, a path below a file, a
    parent that cannot be written), before anything is built or written."""
    if not os.fspath(path).strip():
        raise InputError(what, "empty path")
    p = os.path.abspath(os.fspath(path))
    if os.path.exists(p):
        if not os.path.isdir(p):
            raise InputError(what, f"{path}: exists and is not a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            raise InputError(what, f"{path}: the directory is not writable")
        return
    parent = p
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise InputError(what, f"{path}: cannot be a directory ({parent} is a file)")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(what, f"{path}: cannot be created ({parent} is not writable)")
