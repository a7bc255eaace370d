"""Physical effects: small pieces a scene composes, like optax transformations.

An ``Effect`` contributes an acceleration to the predictor (``accelerate``), or a correction of the
positions after the step (``shift``), or both. Its continuous parameters (``defaults``) live in
``Params.effects[effect.name]``, so they are traced and differentiable. The step traces only the
effects the scene names: a scene without viscosity compiles no viscosity sum.

Each hook receives a ``StepContext`` (``jisph.context``), which exposes the pair tables and computes
things like the wall velocity lazily, only if some effect asks for them.
"""
from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax.numpy as jnp

from . import operators as ops
from .space import displacement
from .validate import InputError, advise, check



class Effect(NamedTuple):
    name: str
    defaults: dict
    accelerate: Callable | None = None  # (ctx, params_of_effect) -> (n_fluid, dim) m/s^2
    shift: Callable | None = None  # (ctx, params_of_effect, x_new) -> displacement (n_fluid, dim) m
    body_force: tuple | None = None  # constant acceleration entering the wall Neumann data (gravity)


def gravity(g=(0.0, -9.81)) -> Effect:
    """Uniform gravity g (m/s^2). Also enters the wall condition dp/dn = rho (g - a) . n."""
    g = tuple(float(v) for v in g)
    if not all(math.isfinite(v) for v in g):
        raise InputError("effects.gravity.g", f"must be finite numbers (m/s^2), got {list(g)}")

    def accelerate(ctx, _):
        return jnp.broadcast_to(jnp.asarray(g, ctx.dtype), ctx.u.shape)

    return Effect("gravity", {}, accelerate=accelerate, body_force=g)


def laminar_viscosity(nu: float = 1e-6) -> Effect:
    """nu lap u (Morris et al. 1997 form), kinematic viscosity nu in m^2/s; walls take the marker
    velocity (slip or no-slip, ``config.walls.velocity``)."""
    nu = check("effects.laminar_viscosity.nu", nu)

    def accelerate(ctx, prm):
        return prm["nu"] * ctx.velocity_laplacian()

    return Effect("laminar_viscosity", {"nu": float(nu)}, accelerate=accelerate)


def sps_turbulence(smagorinsky: float = 0.12) -> Effect:
    """Sub-particle-scale eddy viscosity nu_t = (C_s dx)^2 |S| (Smagorinsky; Gotoh et al. 2001), added
    to the Laplacian of u. |S| = sqrt(2 S:S) from the renormalised velocity gradient."""
    smagorinsky = check("effects.sps_turbulence.smagorinsky", smagorinsky)
    advise("effects.sps_turbulence.smagorinsky", smagorinsky)

    def accelerate(ctx, prm):
        grad_u = ctx.velocity_gradient()  # (n, dim, dim)
        s = 0.5 * (grad_u + jnp.swapaxes(grad_u, 1, 2))
        s_norm = jnp.sqrt(2.0 * jnp.sum(s * s, axis=(1, 2)) + 1e-30)
        nu_t = (prm["smagorinsky"] * ctx.dx) ** 2 * s_norm
        return nu_t[:, None] * ctx.velocity_laplacian()

    return Effect("sps_turbulence", {"smagorinsky": float(smagorinsky)}, accelerate=accelerate)


def particle_shifting(coefficient: float = 0.05, max_shift: float = 0.1) -> Effect:
    """Fickian particle shifting (Lind et al. 2012): dr = -D grad C, D = coefficient * h^2.

    At and next to the free surface only the tangential part is kept (the normal from the fluid
    concentration gradient), so the surface is not smeared outward. |dr| is capped at max_shift * dx.
    """
    coefficient = check("effects.particle_shifting.coefficient", coefficient)
    max_shift = check("effects.particle_shifting.max_shift", max_shift)
    advise("effects.particle_shifting.coefficient", coefficient)

    def shift(ctx, prm, x_new):
        grad_c = ctx.concentration_gradient()
        dr = -prm["coefficient"] * ctx.h**2 * grad_c
        n = ctx.surface_normal()
        near = ctx.near_surface()
        dr_t = dr - jnp.sum(dr * n, axis=-1, keepdims=True) * n
        dr = jnp.where(near[:, None], dr_t, dr)
        cap = prm["max_shift"] * ctx.dx
        norm = jnp.sqrt(jnp.sum(dr * dr, axis=-1, keepdims=True) + 1e-30)
        return dr * jnp.minimum(1.0, cap / norm)

    return Effect("particle_shifting", {"coefficient": float(coefficient), "max_shift": float(max_shift)}, shift=shift)


def particle_collision(min_distance: float = 0.5) -> Effect:
    """Separates fluid particles that end a step closer than ``min_distance * dx`` (a position-only
    collision, after the MPS collision models of Lee et al. 2011): each member of such a pair moves half
    the shortfall away from the other, the total move capped at ``min_distance * dx / 2``.

    Why: the kernel gradient vanishes at r = 0, so neither the pressure gradient nor Fickian shifting can
    separate coincident particles; the wall guard projects particles that run into a concave corner onto
    the same point, and such clumps (11 particles within 0.2 dx) read 1.2-1.5x the lattice density and
    drew megapascals from the density-invariance source. A pair at (almost) the same point separates
    along a direction hashed from its two indices (antisymmetric, so momentum-like sums stay zero).
    """
    min_distance = check("effects.particle_collision.min_distance", min_distance)

    def shift(ctx, prm, x_new):
        n, dim = x_new.shape
        r_min = prm["min_distance"] * ctx.dx
        j = ctx.idx_fluid_only
        valid = j < n
        xij = displacement(getattr(ctx, "space", None), x_new[:, None, :], ops.gather(x_new, j))  # from j to i
        r = jnp.sqrt(jnp.sum(xij * xij, -1) + (1e-12 * ctx.dx) ** 2)
        i = jnp.arange(n)[:, None]
        lo, hi = jnp.minimum(i, j), jnp.maximum(i, j)
        sign = jnp.where(i < j, 1.0, -1.0).astype(x_new.dtype)
        # a direction hashed from the pair, without trigonometry (evaluated for every pair; cos/sin
        # there cost 6 of the step's 100 ms at dx 5 mm): inverse stereographic projection of
        # fractional parts, a unit vector
        a = 2.0 * jnp.mod(lo * 0.618034 + hi * 0.414214, 1.0) - 1.0
        if dim == 2:
            e_hash = jnp.stack([1.0 - a * a, 2.0 * a], -1) / (1.0 + a * a)[..., None]
        else:
            b = 2.0 * jnp.mod(lo * 0.414214 + hi * 0.732051, 1.0) - 1.0
            q = 1.0 + a * a + b * b
            e_hash = jnp.stack([2.0 * a, 2.0 * b, 2.0 - q], -1) / q[..., None]
        e = jnp.where((r > 1e-3 * ctx.dx)[..., None], xij / r[..., None], sign[..., None] * e_hash.astype(x_new.dtype))
        close = valid & (r < r_min)
        dr = ops.pair_sum(jnp.where(close, 0.5 * (r_min - r), 0.0), e)
        cap = 0.5 * r_min
        norm = jnp.sqrt(jnp.sum(dr * dr, -1, keepdims=True) + 1e-30)
        return dr * jnp.minimum(1.0, cap / norm)

    return Effect("particle_collision", {"min_distance": float(min_distance)}, shift=shift)


def inelastic_collision(distance: float = 0.8, restitution: float = 0.2, surface_only: bool = True) -> Effect:
    """A fluid pair closer than ``distance * dx`` whose members approach each other collides
    inelastically before the pressure solve (the collision model of MPS, after Lee et al. 2011): each
    member gets -(1 + e)/2 ((u_i - u_j) . e_ij) e_ij, e_ij the unit vector from j to i and e the
    coefficient of ``restitution``, summed over its close pairs. Equal and opposite, so momentum is
    kept and kinetic energy only lost. ``surface_only`` (default): only pairs with a free-surface
    (Dirichlet) member; the projection holds interior pairs, and still water is untouched either way.

    Why: a fast particle (spray, the tip of a jet) arriving at the water is a Dirichlet row, which
    the projection stops only through the pressure of the interior rows it runs into: 10-30 kPa
    spikes over one step that pushed their other neighbours away faster than the arriving particle
    came in. On the 2-D Lobovsky case (dx = 10 mm, docs/method.md step 3) the mechanical energy rose
    by 72 J/m by t* = 7.3 (27 % of the initial potential energy) without the collision; with it, it
    fell by 23 J/m (surface pairs) or 25 J/m (all pairs).
    """
    distance = check("effects.inelastic_collision.distance", distance)
    restitution = check("effects.inelastic_collision.restitution", restitution)

    def accelerate(ctx, prm):
        n = ctx.u.shape[0]
        j = ctx.idx_fluid_only
        r = ctx.pf.r
        e = ctx.pf.xij / (r[..., None] + 1e-9 * ctx.dx)  # from j to i
        vn = jnp.sum((ctx.u[:, None, :] - ops.gather(ctx.u, j)) * e, -1)  # < 0: approaching
        close = (j < n) & ctx.pf.mask & (r < prm["distance"] * ctx.dx) & (vn < 0)
        if surface_only:
            close = close & (ctx.surface[:, None] | ops.gather(ctx.surface, j))
        du = -0.5 * (1.0 + prm["restitution"]) * ops.pair_sum(jnp.where(close, vn, 0.0), e)
        return du / ctx.dt

    return Effect("inelastic_collision", {"distance": float(distance), "restitution": float(restitution)},
                  accelerate=accelerate)


def wall_friction(nu: float = 8.9e-7, kappa: float = 0.41, roughness: float = 9.8) -> Effect:
    """Bed friction from the log law of the wall (a wall function, as finite-volume codes put one in
    the first cell): the turbulent wall shear stress on each fluid particle near a solid.

    For fluid particle i, from its wall neighbours w (kernel weights W_iw): the wall normal n_i, the
    distance to the surface y_i = mean of (x_i - X_w) . n_w - depth_w, the wall velocity U_i, and the
    tangential slip u_t = |(u_i - U_i) - ((u_i - U_i) . n_i) n_i|. The friction velocity u_tau
    solves the smooth-wall log law u_t / u_tau = ln(E y_i u_tau / nu) / kappa (E = ``roughness``,
    y+ held at or above 11.2, where the log law meets the viscous sublayer). The stress beyond the
    laminar one, tau / rho = max(u_tau^2 - nu u_t / y_i, 0) (the laminar part belongs to the
    viscosity), acts against the slip, spread over the particles by the wall's surface delta
    2 |sum_w V_w grad W_iw|, whose integral across the fluid side of a flat wall is one (its midpoint
    sum over a lattice: 0.974 at h = 1.3 dx, 0.990 at 1.4 dx, for any dx): the force per wall area is
    about rho tau whatever the resolution.

    Why: the dam break's surge needs bed friction, which an eddy viscosity everywhere
    (``sps_turbulence``) supplies only at no-slip walls, where it also drags fluid up the moving gate.
    On the 2-D Lobovský case (5 mm) it brings sensor 2's level from +21 % to +4-8 % of the experiment's;
    the slow layer it makes by the bed is more disordered, and with relaxation time 0.01 s and shifting
    0.1 the raw traces' noise rose from 0.07 to 0.26 p*, which 0.003 s and 0.15 bring to 0.025
    (docs/results.md, Lobovský 2-D).
    """
    nu, kappa, roughness = (check(f"effects.wall_friction.{k}", v) for k, v in
                            (("nu", nu), ("kappa", kappa), ("roughness", roughness)))
    y_plus_lam = 11.2

    def accelerate(ctx, prm):
        pf = ctx.pf
        wall = pf.mask & ctx.is_wall_j
        wgt = jnp.where(wall, pf.w, 0.0)
        wsum = jnp.sum(wgt, -1)
        wet = wsum > 0
        inv = 1.0 / jnp.where(wet, wsum, 1.0)
        n_w = ops.gather(ctx.wall_n, ctx.idx_wall_local)
        n_i = jnp.sum(wgt[..., None] * n_w, 1)
        n_i = n_i / jnp.sqrt(jnp.sum(n_i * n_i, -1, keepdims=True) + 1e-30)
        y_w = jnp.sum(pf.xij * n_w, -1) - ops.gather(ctx.wall_depth, ctx.idx_wall_local)
        y = jnp.maximum(jnp.sum(wgt * y_w, -1) * inv, 0.25 * ctx.dx)
        u_wall = jnp.sum(wgt[..., None] * ops.gather(ctx.wall_u, ctx.idx_wall_local), 1) * inv[:, None]
        rel = ctx.u - u_wall
        slip = rel - jnp.sum(rel * n_i, -1, keepdims=True) * n_i
        u_t = jnp.sqrt(jnp.sum(slip * slip, -1) + (1e-9 * ctx.dx / ctx.dt) ** 2)
        nu_, kap, e = prm["nu"], prm["kappa"], prm["roughness"]
        u_tau = u_t / y_plus_lam
        for _ in range(6):  # fixed point: contracts by 1/ln(E y+) (< 0.22 for y+ >= 11.2) per pass
            y_plus = jnp.maximum(y * u_tau / nu_, y_plus_lam)
            u_tau = kap * u_t / jnp.log(e * y_plus)
        tau = jnp.maximum(u_tau**2 - nu_ * u_t / y, 0.0)
        grad_gamma = jnp.sum(jnp.where(wall, ctx.v_all, 0.0)[..., None] * pf.gradw, 1)
        g2 = jnp.sum(grad_gamma * grad_gamma, -1)
        # zero beyond the wall's reach: the norm's derivative there would be 0/0 (every gradient NaN)
        delta = jnp.where(g2 > 0, 2.0 * jnp.sqrt(jnp.where(g2 > 0, g2, 1.0)), 0.0)
        a = -(tau * delta / u_t)[:, None] * slip
        return jnp.where(wet[:, None], a, 0.0)

    return Effect("wall_friction", {"nu": float(nu), "kappa": float(kappa), "roughness": float(roughness)},
                  accelerate=accelerate)


EFFECTS = {
    "gravity": gravity,
    "laminar_viscosity": laminar_viscosity,
    "sps_turbulence": sps_turbulence,
    "particle_shifting": particle_shifting,
    "particle_collision": particle_collision,
    "inelastic_collision": inelastic_collision,
    "wall_friction": wall_friction,
}
