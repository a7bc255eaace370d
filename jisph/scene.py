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

    def __post_init__(self):
        # every builder's scene passes here: a zero or negative density ran (and failed at step 1 with
        # non-finite values, or not at all)
        for k in ("dx", "rho0"):
            check(k, getattr(self, k), who=f"scene {self.name!r}")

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
