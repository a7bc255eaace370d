"""A scene: geometry, fluid, initial state, the effects it needs and its sensors (all static data).

Scenes are built by functions in ``jisph.scenes``; ``make_step(scene, config)`` turns one into a pure
step. Arrays here are numpy (build time); the step converts what it needs to JAX arrays once.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .effects import Effect
from .geometry import Shape
from .space import make_space
from .validate import check


@dataclass(frozen=True)
class Body:
    """A solid. ``motion(t) -> (offset, velocity, acceleration)`` (each (dim,) JAX arrays, m, m/s, m/s^2)
    moves it rigidly; None for a body at rest."""

    shape: Shape
    name: str = "wall"
    motion: Callable | None = None


@dataclass(frozen=True)
class Sensor:
    """A pressure probe at ``position`` on a wall with unit ``normal`` into the fluid (see jisph.sensors)."""

    name: str
    position: tuple
    normal: tuple
    face: float = 0.0  # face size (m); 0 = a point


DOMAIN_SLACK = 0.25  # of the domain's extent, per axis: how far outside it an initial particle may lie


@dataclass(frozen=True, eq=False)
class Scene:
    name: str
    dim: int
    dx: float
    rho0: float
    fluid_x: np.ndarray  # (n, dim) initial positions (m)
    fluid_u: np.ndarray  # (n, dim) initial velocities (m/s)
    fluid_p: np.ndarray  # (n,) initial pressure (Pa)
    bodies: tuple  # tuple[Body]
    effects: tuple  # tuple[Effect]
    domain: tuple  # (lo, hi): where particles may be (m)
    velocity_scale: float  # U for the time-step rule (m/s), e.g. sqrt(2 g H)
    sensors: tuple = ()
    grid_origin: tuple | None = None  # the regular grid of the wall particles (None: 0)
    info: dict = field(default_factory=dict)  # scene parameters, references (e.g. water depth)
    # per axis: the domain is periodic along it (jisph.space; () or all False: free space). A periodic
    # axis's extent is a whole number of spacings, so that the lattice (fluid and walls) repeats
    periodic: tuple = ()
    # False: the fluid fills a closed domain (a periodic box, a cavity): no free-surface rows, the
    # pressure's level is arbitrary (the PPE's constant mode is removed) and suction is kept
    free_surface: bool = True

    def __post_init__(self):
        # every builder's scene passes here, a user's own included: a wrong field is refused naming it,
        # not met later as a numpy broadcast error, a division by zero or a failure at step 1
        who = f"scene {self.name!r}"
        for k in ("dx", "rho0"):
            check(k, getattr(self, k), who=who)
        if self.dim not in (2, 3):
            raise ValueError(f"{who}: Scene.dim must be 2 or 3, got {self.dim!r}")
        dim = self.dim
        v = self.velocity_scale
        if not (isinstance(v, (int, float, np.integer, np.floating)) and np.isfinite(v) and v > 0):
            raise ValueError(f"{who}: Scene.velocity_scale must be a finite speed > 0 (m/s: the largest speed "
                             f"expected; it sets dt and the speed guard), got {v!r}")
        n = None
        for k, shape in (("fluid_x", (None, dim)), ("fluid_u", (None, dim)), ("fluid_p", (None,))):
            try:
                a = np.asarray(getattr(self, k), dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"{who}: Scene.{k} must be an array of numbers") from None
            n = a.shape[0] if n is None and a.ndim >= 1 else n
            want = tuple(n if d is None else d for d in shape)
            if a.shape != want:
                raise ValueError(f"{who}: Scene.{k} must have shape {want} ({n} fluid particles, dim {dim}), got "
                                 f"{a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"{who}: Scene.{k} holds {int(np.sum(~np.isfinite(a)))} non-finite values")
            object.__setattr__(self, k, a)
        if n == 0:
            raise ValueError(f"{who}: the scene has no fluid particle (Scene.fluid_x is empty)")
        try:
            lo, hi = (np.asarray(b, dtype=float) for b in self.domain)
        except (TypeError, ValueError):
            raise ValueError(f"{who}: Scene.domain must be (lo, hi), two arrays of {dim} numbers (m)") from None
        if lo.shape != (dim,) or hi.shape != (dim,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))
                                                            and np.all(lo < hi)):
            raise ValueError(f"{who}: Scene.domain must be (lo, hi) with {dim} finite numbers each and lo < hi, got "
                             f"{lo.tolist()}, {hi.tolist()}")
        # beyond the domain a particle is only counted in the neighbour search's edge cells (spray does
        # that); a quarter of the domain's extent beyond it, the scene is wrong (water 3 m above a 1 m tank)
        reach = DOMAIN_SLACK * (hi - lo)
        out = np.any((self.fluid_x < lo - reach) | (self.fluid_x > hi + reach), axis=1)
        if out.any():
            k = int(np.argmax(out))
            raise ValueError(f"{who}: {int(out.sum())} fluid particles lie far outside Scene.domain {lo.tolist()} .. "
                             f"{hi.tolist()}, the first at {np.round(self.fluid_x[k], 6).tolist()}")
        if self.periodic:
            per = tuple(self.periodic)
            if len(per) != dim or not all(isinstance(v, (bool, np.bool_)) for v in per):
                raise ValueError(f"{who}: Scene.periodic must be () or {dim} booleans (one per axis), got {self.periodic!r}")
            for a in np.nonzero(per)[0]:
                cells = (hi[a] - lo[a]) / self.dx
                if abs(cells - round(cells)) > 1e-6 * max(1.0, cells):
                    raise ValueError(f"{who}: the periodic axis {a}'s extent {hi[a] - lo[a]} m is not a whole number of "
                                     f"spacings dx = {self.dx} ({cells:.6g})")
            object.__setattr__(self, "periodic", tuple(bool(v) for v in per))
            object.__setattr__(self, "fluid_x", make_space((lo, hi), per).wrap_numpy(self.fluid_x))  # into the box
        if not isinstance(self.free_surface, (bool, np.bool_)):
            raise ValueError(f"{who}: Scene.free_surface must be true or false, got {self.free_surface!r}")
        if self.grid_origin is not None and not (len(self.grid_origin) == dim and np.all(np.isfinite(self.grid_origin))):
            raise ValueError(f"{who}: Scene.grid_origin must be None or {dim} finite numbers, got {self.grid_origin!r}")
        for b in self.bodies:
            if not (isinstance(b, Body) and callable(getattr(b.shape, "distance", None))):
                raise ValueError(f"{who}: Scene.bodies must hold jisph.Body objects whose shape is a jisph.geometry "
                                 f"shape, got {b!r}")
        names = []
        for e in self.effects:
            if not isinstance(e, Effect):
                raise ValueError(f"{who}: Scene.effects must hold jisph.effects.Effect objects, got {e!r}")
            if e.body_force is not None and len(e.body_force) != dim:
                raise ValueError(f"{who}: effect {e.name!r}: its body force has {len(e.body_force)} components, the "
                                 f"scene is {dim}-D")
            names.append(e.name)
        dup = sorted({m for m in names if names.count(m) > 1})
        if dup:
            raise ValueError(f"{who}: effects {dup} appear more than once (each effect once; its parameters say how much)")
        snames = []
        for sn in self.sensors:
            if not (isinstance(sn, Sensor) and isinstance(sn.name, str) and sn.name.strip()):
                raise ValueError(f"{who}: Scene.sensors must hold jisph.Sensor objects with a name, got {sn!r}")
            snames.append(sn.name)
        dup = sorted({m for m in snames if snames.count(m) > 1})
        if dup:
            raise ValueError(f"{who}: sensor names {dup} appear more than once")

    @property
    def n_fluid(self) -> int:
        return int(self.fluid_x.shape[0])

    def effect(self, name: str) -> Effect | None:
        for e in self.effects:
            if e.name == name:
                return e
        return None

    @property
    def gravity(self) -> np.ndarray:
        g = np.zeros(self.dim)
        for e in self.effects:
            if e.body_force is not None:
                g = g + np.asarray(e.body_force, float)
        return g

    @property
    def shapes(self) -> Sequence[Shape]:
        return [b.shape for b in self.bodies]
