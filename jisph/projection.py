"""The projection method's own stages (docs/method.md steps 2-6): the fluid rows' pair tables, the
kernel coefficients, the predictor, the corrector and the position update."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import operators as ops


class FluidPairs(NamedTuple):
    """The fluid rows' neighbour slots over [fluid, wall] points."""

    pairs: ops.Pairs
    is_fluid_j: jnp.ndarray  # (n, K) the slot holds a fluid particle
    is_wall_j: jnp.ndarray  # (n, K) ... a wall particle
    idx_fluid_only: jnp.ndarray  # gathers from fluid arrays (n_fluid for other slots)
    idx_wall_local: jnp.ndarray  # gathers from wall arrays (n_wall for other slots)
    v_fluid: jnp.ndarray  # (n, K) fluid neighbours' volumes dx^dim (0 elsewhere)
    v_all: jnp.ndarray  # (n, K) fluid and wall neighbours' volumes


def fluid_pairs(x, points, idx, n_fluid, n_wall, kernel, h, volume, wall_volume, dtype, space=None) -> FluidPairs:
    is_fluid_j = idx < n_fluid
    is_wall_j = (idx >= n_fluid) & (idx < n_fluid + n_wall)
    pf = ops.pairs(x, points, idx, kernel, h, valid=is_fluid_j | is_wall_j, space=space)
    idx_fluid_only = jnp.where(is_fluid_j, idx, n_fluid)
    idx_wall_local = jnp.where(is_wall_j, idx - n_fluid, n_wall)
    # volumes: dx^dim for fluid, the solid volume each wall particle stands for (see geometry)
    v_fluid = jnp.where(pf.mask & is_fluid_j, volume, 0.0).astype(dtype)
    v_all = v_fluid + jnp.where(pf.mask & is_wall_j, ops.gather(wall_volume, idx_wall_local), 0.0)
    return FluidPairs(pf, is_fluid_j, is_wall_j, idx_fluid_only, idx_wall_local, v_fluid, v_all)


class Coefficients(NamedTuple):
    L: jnp.ndarray  # renormalisation of the gradient (n, dim, dim)
    a_all: jnp.ndarray  # Laplacian coefficients a_ij = 2 V_j F_ij over fluid and wall slots
    a_f: jnp.ndarray  # ... over fluid slots
    a_w: jnp.ndarray  # ... of the wall pairs, on the wall table


def coefficients(fp: FluidPairs, table, max_gradient_gain) -> Coefficients:
    L = ops.renormalisation(fp.pairs, fp.v_all, max_gain=max_gradient_gain)
    a_all = 2.0 * fp.v_all * fp.pairs.f  # a_ij = 4 m F / (rho_i + rho_j) with rho = rho0
    a_f = jnp.where(fp.is_fluid_j, a_all, 0.0)
    a_w = 2.0 * table.volume * table.pairs.f
    return Coefficients(L, a_all, a_f, a_w)


def predictor(effects, ctx, prm_effects, u, dt):
    """u* = u^n + dt * (sum of the effects' accelerations, in scene order)."""
    acc = jnp.zeros_like(u)
    for e in effects:
        with jax.named_scope(e.name):  # names the effect's ops in the compiled step (tests read it)
            acc = acc + e.accelerate(ctx, prm_effects.get(e.name, {}))
    return u + dt * acc


def corrector(fp: FluidPairs, table, coef: Coefficients, u_star, p, p_wall_pair, rho0, dt, clamp=True):
    """u^{n+1} = u* - dt grad p / rho0 with the renormalised gradient over fluid and wall pairs.

    Fluid suction is clamped: the gradient takes max(p, 0) for the fluid values, and each wall value
    keeps its offset from its row's pressure (the hydrostatic and Neumann data). The PPE solution
    itself is kept, as the next warm start (suction in thin, fast sheets ejected spray and made the
    5 mm dam break explode; docs/method.md step 5). A closed domain (``clamp=False``: no free surface,
    the pressure's level is arbitrary) keeps its suction."""
    p_f = jnp.maximum(p, 0.0) if clamp else p
    p_wall_pair = p_wall_pair + table.at_rows(p_f - p)[:, None]
    # the sum over fluid pairs (all K slots) plus the wall pairs' (on the wall table), then L
    grad_sum = (ops.gradient(fp.pairs, fp.v_fluid, p_f, ops.gather(p_f, fp.idx_fluid_only))
                + table.to_rows(ops.gradient(table.pairs, table.volume, table.at_rows(p_f), p_wall_pair)))
    grad_p = ops.renormalised(coef.L, grad_sum)
    return u_star - dt * grad_p / rho0


def advance(effects, ctx, prm_effects, x, u, u_new, dt):
    """x^{n+1} = x^n + dt (u^n + u^{n+1}) / 2, then the effects' position corrections in scene order
    (the step wraps periodic positions after the wall guard)."""
    x_new = x + 0.5 * dt * (u + u_new)
    for e in effects:
        with jax.named_scope(e.name):
            x_new = x_new + e.shift(ctx, prm_effects.get(e.name, {}), x_new)
    return x_new
