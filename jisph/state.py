"""State and parameters: pytrees that flow through the jitted step.

``State`` holds what changes from step to step; ``Params`` holds the continuous, differentiable
parameters (traced: nothing here is baked into compiled code, so ``jax.grad`` with respect to any
leaf works and a new value does not recompile).
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp


def _pytree(cls):
    cls = dataclasses.dataclass(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    return jax.tree_util.register_dataclass(cls, data_fields=fields, meta_fields=[])


@_pytree
class Params:
    """Differentiable parameters.

    h_over_dx: smoothing length over particle spacing (1.0 .. ``Config.h_over_dx_max``).
    marker_scale: marker at X + marker_scale * d * n for a wall particle at depth d with normal n
        (1 = on the surface, MVMRG; 2 = mirror point, pseudo-Neumann).
    relaxation_time: tau (s) of the density-invariance term; alpha = (dt / tau)^2 (Asai et al. 2012).
        Infinite tau gives the divergence-free source only.
    effects: parameters of the scene's effects, by effect name (e.g. {"laminar_viscosity": {"nu": 1e-6}}).
    sound_speed: c (m/s) of a slightly compressible pressure equation, (p - p^n) / (rho0 c^2 dt) =
        -div u^{n+1}: the PPE gains the term p / (c dt)^2 on the left and p^n / (c dt)^2 on the right, so a
        pressure disturbance is screened beyond about c dt per step instead of reaching the whole
        connected water at once (an impact, a droplet landing); steady states are unchanged.
        Infinite (the default): incompressible.
    """

    h_over_dx: Any
    marker_scale: Any
    relaxation_time: Any
    effects: dict
    sound_speed: Any = float("inf")

    def replace(self, **kw):
        return dataclasses.replace(self, **kw)


@_pytree
class Clock:
    """The time step and the time it counts from: the step that ends step n ends at
    t0 + (n - step0) dt. ``dt`` is a traced value, so an adaptive run (``jisph.timestep``) changes it
    between chunks without recompiling; counting from (t0, step0) instead of summing dt keeps float32
    time from drifting (a fixed-step run has t0 = 0, step0 = 0: its times are n dt)."""

    dt: jnp.ndarray
    t0: jnp.ndarray
    step0: jnp.ndarray

    def replace(self, **kw):
        return dataclasses.replace(self, **kw)


@_pytree
class State:
    """Particles and solver memory. Fluid arrays have length n_fluid; wall arrays n_wall.

    x, u: fluid positions (m) and velocities (m/s); p: fluid pressure (Pa, the last solution, used as
    the warm start); p_wall: the wall pressure from the markers (Pa) after the last step, at each wall
    particle's own position inside the solid (``jisph.sensors.wall_surface_pressure`` carries it to
    the surface); t: time (s); step: step count; nbrs: the neighbour list (``jisph.neighbors``) of the fluid rows over [fluid, wall] points;
    clock: the time step (``Clock``).
    """

    x: jnp.ndarray
    u: jnp.ndarray
    p: jnp.ndarray
    p_wall: jnp.ndarray
    t: jnp.ndarray
    step: jnp.ndarray
    nbrs: Any
    surface: jnp.ndarray = None  # fluid particles flagged free surface in the last step
    multigrid: Any = None  # the multigrid's grid operators (jisph.multigrid.GridOperators; config.ppe.multigrid_refresh)
    clock: Any = None  # Clock; every State the solver makes has one

    def replace(self, **kw):
        return dataclasses.replace(self, **kw)


@_pytree
class Diagnostics:
    """Per-step numbers returned by the step (stacked over a chunk by ``lax.scan``)."""

    t: jnp.ndarray
    cg_iterations: jnp.ndarray  # all CG iterations of the step (sweeps included)
    cg_residual: jnp.ndarray  # relative residual of the last solve
    max_speed: jnp.ndarray
    n_surface: jnp.ndarray
    penetration: jnp.ndarray  # deepest fluid particle inside a solid at the step's end, before the wall guard (m)
    wall_corrections: jnp.ndarray  # fluid particles the wall guard put back on a wall surface this step
    overflow: jnp.ndarray  # neighbour-list capacity exceeded
    finite: jnp.ndarray  # all fluid values finite
    sensors: Any  # sensor pressures (Pa) or None
    multigrid_assembled: jnp.ndarray = None  # the multigrid's grid operators were assembled this step (config.ppe.multigrid_refresh)
