"""The time step of a run: fixed, or chosen per chunk from the speeds the run has reached.

A fixed run takes ``Solver.dt`` at every step: ``Config.cfl`` h / U on the scene's velocity scale U
(with the viscous and body-force limits of ``jisph.config.time_step``), or ``Config.dt``. U must bound
the fastest flow of the whole run, so where the flow is slower most steps are shorter than they
need to be (the dam break's fastest particle is at 2-3 m/s for most of t* 0-7 against U = 4.3 m/s).

With ``TimeStepOptions(adaptive=True)`` the run (``jisph.simulate`` with ``until``) sets the step
before each chunk to

    dt = min(cfl h / u_ref, the viscous and body-force limits, growth x the last chunk's dt, max_ratio x Solver.dt)

where u_ref is the larger of the fastest fluid particle at the chunk's start and the fastest moving
solid over the chunk; the last one or two chunks are shortened to end on the run's end time. A chunk
whose largest Courant number |u| dt / h came out above ``redo`` x cfl (the flow sped up inside it: an
impact, a jet) is run again from its start at the step its speeds ask for. The step reads dt from
``State.clock``, a traced value, so a new dt recompiles nothing and a chunk keeps its shapes. The
step size is not differentiated: gradients (``jisph.rollout``) run with the clock they are given.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from .state import Clock, State


@dataclass(frozen=True)
class TimeStepOptions:
    """adaptive: choose each chunk's dt from the speeds reached (module docstring); False: Solver.dt
        throughout.
    growth: the most one chunk's dt may exceed the last one's (> 1): the speed a chunk reached may
        not hold for the next, so dt grows in steps.
    max_ratio: the adaptive dt stays at or below this many times the fixed Solver.dt (>= 1); water
        at rest has no speed to bound the step, and the 45-degree slope's still tank moved at 0.017
        m/s with 2 x the fixed dt against 0.015 m/s with it (docs/results.md, adaptive time step).
    redo: a chunk whose largest Courant number exceeded redo x Config.cfl is run again at the step its
        speeds ask for (> 1)."""

    adaptive: bool = False
    growth: float = 1.25
    max_ratio: float = 2.0
    redo: float = 1.5

    def __post_init__(self):
        if not isinstance(self.adaptive, bool):
            raise ValueError(f"time_step.adaptive must be true or false, got {self.adaptive!r}")
        for name, lo in (("growth", 1.0), ("redo", 1.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > lo):
                raise ValueError(f"time_step.{name} must be a number > {lo:g}, got {v!r}")
        if not (isinstance(self.max_ratio, (int, float)) and self.max_ratio >= 1.0):
            raise ValueError(f"time_step.max_ratio must be a number >= 1, got {self.max_ratio!r}")


def with_dt(state: State, dt: float) -> State:
    """``state`` whose next steps take ``dt``, their times counted from the state's own."""
    clk = state.clock
    return state.replace(clock=Clock(dt=jnp.asarray(dt, clk.dt.dtype), t0=state.t.astype(clk.t0.dtype),
                                     step0=state.step.astype(clk.step0.dtype)))


def solid_speed(scene, t_from: float, t_to: float, samples: int = 5) -> float:
    """The fastest moving solid of ``scene`` over [t_from, t_to] (``samples`` times in it; m/s)."""
    best = 0.0
    for body in scene.bodies:
        if body.motion is None:
            continue
        for t in np.linspace(t_from, t_to, samples):
            _, vel, _ = body.motion(jnp.asarray(t, jnp.float32))
            best = max(best, float(np.linalg.norm(np.asarray(vel))))
    return best


@dataclass
class Adaptive:
    """The per-chunk choice of ``TimeStepOptions(adaptive=True)`` for one run (module docstring)."""

    solver: object
    h: float  # the smoothing length the Courant number is measured in (m)
    steps: int  # steps per chunk

    def __post_init__(self):
        cfg = self.solver.config
        self.options = cfg.time_step
        self.cfl = float(cfg.cfl)
        # the limits of the fixed rule that do not depend on the speed (viscous, body force:
        # jisph.config.time_step)
        scene = self.solver.scene
        visc = scene.effect("laminar_viscosity")
        nu = float(visc.defaults["nu"]) if visc is not None else 0.0
        g = float(np.linalg.norm(scene.gravity))
        self.dt_max = self.options.max_ratio * float(self.solver.dt)
        if nu > 0:
            self.dt_max = min(self.dt_max, 0.125 * self.h**2 / nu)
        if g > 0:
            self.dt_max = min(self.dt_max, 0.25 * math.sqrt(self.h / g))

    def courant(self, speed: float, dt: float) -> float:
        return speed * dt / self.h

    def proposal(self, t: float, fluid_speed: float, last_dt: float) -> float:
        """The dt the speeds ask for, before fitting the last chunks to the end time."""
        dt = min(self.dt_max, self.options.growth * last_dt)
        for _ in range(2):  # the solids' speed over the chunk this dt would run
            u = max(fluid_speed, solid_speed(self.solver.scene, t, t + self.steps * dt))
            if u > 0:
                dt = min(dt, self.cfl * self.h / u)
        return dt

    def fitted(self, t: float, dt: float, t_end: float) -> float:
        """``dt``, or within two chunks of ``t_end`` the dt that ends one or two whole chunks on it."""
        span = t_end - t
        if span <= 0 or span > 2 * self.steps * dt:
            return dt
        return span / (math.ceil(span / (self.steps * dt) - 1e-9) * self.steps)

    def too_fast(self, max_speed: float, dt: float) -> bool:
        """The chunk that ran at ``dt`` reached a Courant number above redo x cfl."""
        return self.courant(max_speed, dt) > self.options.redo * self.cfl
