"""Gradient-based calibration of continuous parameters against measured data (optax).

``calibrate(solver, params, loss, fit, ...)`` minimises ``loss(diagnostics)`` of a rollout of
``n_steps`` steps over the parameters named in ``fit`` (paths into ``jisph.Params``:
``"h_over_dx"``, ``"marker_scale"``, ``"relaxation_time"``, ``"sound_speed"``, ``"effects.<effect>.<name>"``), each kept
inside its bounds. The optimiser works on the normalised coordinates z = (theta - lo) / (hi - lo) in
[0, 1] (so one learning rate suits parameters of any unit) and z is clipped into [0, 1] after each
update. Every iteration is one forward run and its reverse-mode gradient (``jisph.rollout``, the
pressure solves differentiated implicitly, memory bounded by ``chunk``), or with a smoothed
``Gradient`` that many forward runs side by side. ``Gradient`` says how the
derivative is taken: the plain reverse-mode one, or where that does not describe the loss (through an
impact) the loss's slope smoothed at the fit's own scale, from forward runs.

Returns a ``Calibration``: per iteration the loss, the parameters and d(loss)/d(parameter) in the
parameters' own units. An iteration whose loss or gradient is not finite, whose neighbour list
overflowed after ``max_reallocations`` larger lists, or an interrupt (Ctrl-C) stops the loop; what was
computed is kept and ``Calibration.status`` says why.
"""
from __future__ import annotations

import csv
import time
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .validate import RANGES, JisphWarning

from .run import rollout
from .state import Params

TOP_LEVEL = ("h_over_dx", "marker_scale", "relaxation_time", "sound_speed")


def _split(path):
    parts = path.split(".")
    if len(parts) == 1 and parts[0] in TOP_LEVEL:
        return parts
    if len(parts) == 3 and parts[0] == "effects":
        return parts
    raise ValueError(f"cannot fit {path!r}: a parameter is one of {list(TOP_LEVEL)} or 'effects.<effect>.<name>'")


def get_param(params: Params, path: str):
    parts = _split(path)
    if len(parts) == 1:
        return getattr(params, parts[0])
    _, eff, name = parts
    if eff not in params.effects or name not in params.effects[eff]:
        have = [f"effects.{e}.{k}" for e, d in params.effects.items() for k in d]
        raise ValueError(f"cannot fit {path!r}: the scene has no such effect parameter (it has {have})")
    return params.effects[eff][name]


def set_param(params: Params, path: str, value) -> Params:
    """A copy of ``params`` with the leaf at ``path`` replaced (functional: usable under jit)."""
    parts = _split(path)
    if len(parts) == 1:
        return params.replace(**{parts[0]: value})
    get_param(params, path)  # checks it exists
    _, eff, name = parts
    effects = {e: dict(d) for e, d in params.effects.items()}
    effects[eff][name] = value
    return params.replace(effects=effects)


@dataclass
class Calibration:
    names: list
    loss: list = field(default_factory=list)  # per iteration, at the parameters of that iteration
    params: list = field(default_factory=list)  # per iteration: {name: value}
    grads: list = field(default_factory=list)  # per iteration: {name: d loss / d value}
    wall_time: list = field(default_factory=list)  # seconds per iteration (the first includes compilation)
    status: str = "running"
    final: dict | None = None  # parameters after the last update (not evaluated)

    def best(self) -> tuple[float, dict]:
        k = int(np.nanargmin(self.loss))
        return self.loss[k], self.params[k]

    def to_csv(self, path):
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["iteration", "loss"] + self.names + [f"dloss_d_{n}" for n in self.names] + ["wall_time_s"])
            for k, (l, p, g, s) in enumerate(zip(self.loss, self.params, self.grads, self.wall_time)):
                w.writerow([k, repr(l)] + [repr(p[n]) for n in self.names] + [repr(g[n]) for n in self.names] + [f"{s:.3f}"])


def check_bounds(params: Params, fit: dict, h_over_dx_max: float | None = None) -> dict:
    """{path: (lo, hi)} checked against ``params``: known paths, lo < hi, start value inside, and h/dx
    not above ``h_over_dx_max`` (``Config.h_over_dx_max``: beyond it the step would clip h)."""
    if not fit:
        raise ValueError("calibrate: nothing to fit (fit is empty)")
    out = {}
    for path, b in fit.items():
        v = float(get_param(params, path))
        try:
            lo, hi = (float(x) for x in b)
        except (TypeError, ValueError):
            raise ValueError(f"calibrate: bounds of {path!r} must be a pair (lo, hi), got {b!r}") from None
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"calibrate: bounds of {path!r} must be finite with lo < hi, got ({lo}, {hi})")
        if not (lo <= v <= hi):
            raise ValueError(f"calibrate: start value {path} = {v} is outside its bounds [{lo}, {hi}]")
        if path == "h_over_dx" and h_over_dx_max is not None and hi > h_over_dx_max + 1e-12:
            raise ValueError(f"calibrate: the upper bound of h_over_dx ({hi}) exceeds Config.h_over_dx_max = {h_over_dx_max} "
                             "(the neighbour cutoff and wall layers are sized for it): raise h_over_dx_max")
        key = path if path.startswith("effects.") else f"params.{path}"
        if key in RANGES and not (RANGES[key].allows(lo) and RANGES[key].allows(hi)):  # the fit would leave it
            raise ValueError(f"calibrate: bounds of {path!r} ({lo}, {hi}) leave its allowed range {RANGES[key].text()}")
        out[path] = (lo, hi)
    return out


def check_gradient_options(smoothing=None, samples=8, names=("Gradient: smoothing", "Gradient: samples"), n_params=None):
    """``Gradient``'s ranges, with the options named as the caller names them (``jisph calibrate``: its
    flags); with ``n_params`` also enough samples for a smoothed derivative of that many parameters
    (opposite pairs along fewer directions than parameters span no slope)."""
    if smoothing is not None and not (np.isfinite(smoothing) and 0 < smoothing <= 0.5):
        raise ValueError(f"{names[0]} must be in (0, 0.5] (a fraction of each parameter's span), got {smoothing!r}")
    if not (isinstance(samples, int) and samples >= 2 and samples % 2 == 0):
        raise ValueError(f"{names[1]} must be an even integer >= 2 (pairs of opposite moves), got {samples!r}")
    if smoothing is not None and n_params is not None and samples < 2 * n_params:
        raise ValueError(f"{names[1]} ({samples}) must be at least twice the number of fitted parameters ({n_params}): "
                         f"the smoothed derivative of {n_params} parameters needs at least {2 * n_params}")


@dataclass(frozen=True)
class Gradient:
    """How the derivative of a rollout's loss is taken (``calibrate``, ``landscape``).

    Default (``smoothing=None``): reverse mode through the whole run. ``smoothing``: the derivative
    of the loss smoothed at the fit's own scale, zeroth order (no backpropagation): the slope of the
    least-squares line (plane) through the loss at the parameters and at ``samples`` points moved by
    ``smoothing`` times each parameter's span (``calibrate``: its bounds; ``landscape``: the range of
    its values) along standard-normal directions in opposite pairs, fixed by ``seed`` (``calibrate``
    clips moved points into the bounds, so at a bound the slope is about halved). Those runs go
    side by side (``jax.vmap``, forward only: memory ``samples`` + 1 states, no tape); the fit's
    residual RMS is the loss's roughness (and curvature) at that scale. Through an impact the loss
    varies on scales far below any step a fit takes, and there the reverse-mode derivative describes
    that roughness, not the trend (docs/results.md, "Gradients and calibration": the ensembles of
    jittered starts and truncated backpropagation measured there did not remedy it).
    """

    smoothing: float | None = None
    samples: int = 8
    seed: int = 1

    def __post_init__(self):
        check_gradient_options(self.smoothing, self.samples)

    def directions(self, n: int) -> np.ndarray:
        """(samples, n) standard-normal moves in opposite pairs (``smoothing``), from ``seed``."""
        e = np.random.default_rng(self.seed).standard_normal((self.samples // 2, n))
        return np.concatenate([e, -e])


def rollout_loss(solver, loss: Callable, state, n_steps: int, chunk: int | None = None):
    """``g(params) -> (loss, {"overflow", "spread"})``: ``loss(diagnostics)`` of a rollout of ``n_steps``
    from ``state``; "spread" is 0 here (``value_and_grad`` with smoothing fills it in)."""

    def g(prm):
        _, diag = rollout(solver.step, state, prm, n_steps, chunk)
        val = loss(diag)
        return val, {"overflow": jnp.any(diag.overflow), "spread": jnp.zeros_like(val)}

    return g


def value_and_grad(f: Callable, gradient: Gradient | None = None, span=1.0) -> Callable:
    """``jax.value_and_grad(f, has_aux=True)`` for ``f(theta) -> (loss, aux)`` (theta a scalar or a
    vector; aux the overflow flag or ``rollout_loss``'s dict), or with ``gradient.smoothing`` its
    zeroth-order counterpart: f at theta and at theta + smoothing * span * e_i (``Gradient.directions``)
    in one batched call; the loss is the one at theta, the derivative the least-squares slope through all
    of them, the overflow flag any run's, and a dict aux's "spread" the fit's residual RMS."""
    if gradient is None or gradient.smoothing is None:
        return jax.value_and_grad(f, has_aux=True)

    def vg(theta):
        theta = jnp.asarray(theta)
        n = theta.size
        check_gradient_options(gradient.smoothing, gradient.samples, n_params=n)
        # the moves and the least-squares fit's pseudo-inverse are constants, settled here in numpy
        move = gradient.smoothing * np.asarray(span, float) * gradient.directions(n)
        move = np.concatenate([np.zeros((1, n)), move])  # the point itself first
        design = np.concatenate([np.ones((len(move), 1)), move], axis=1)
        pinv = jnp.asarray(np.linalg.pinv(design), theta.dtype)
        vals, aux = jax.vmap(f)((theta.reshape(1, n) + jnp.asarray(move, theta.dtype)).reshape((-1,) + theta.shape))
        coef = pinv @ vals
        resid = vals - jnp.asarray(design, theta.dtype) @ coef
        noise = jnp.sqrt(jnp.sum(resid**2) / max(1, len(move) - n - 1))
        if isinstance(aux, dict):
            aux = {"overflow": jnp.any(aux["overflow"]), "spread": noise}
        else:
            aux = jnp.any(aux)
        return (vals[0], aux), coef[1:].reshape(theta.shape)

    return vg


def make_objective(solver, params: Params, loss: Callable, names, bounds, n_steps: int, chunk: int | None, state):
    """``f(z) -> (loss, overflow)`` with z the normalised parameters (jit this)."""
    lo = jnp.asarray([bounds[n][0] for n in names])
    span = jnp.asarray([bounds[n][1] - bounds[n][0] for n in names])
    g = rollout_loss(solver, loss, state, n_steps, chunk)

    def f(z):
        theta = lo + span * jnp.clip(z, 0.0, 1.0)  # a line search may try points outside
        prm = params
        for k, n in enumerate(names):
            prm = set_param(prm, n, theta[k].astype(jnp.asarray(get_param(params, n)).dtype))
        val, aux = g(prm)
        return val, aux["overflow"]

    return f, lo, span


def _make_update(optimizer, f):
    """The optimiser's update, jitted; optimisers that take extra arguments (optax.lbfgs and its line
    search) get the loss, its gradient and the loss function itself."""
    import optax

    if isinstance(optimizer, optax.GradientTransformationExtraArgs):
        value_fn = lambda z: f(z)[0]
        return jax.jit(lambda g, s, z, v: optimizer.update(g, s, z, value=v, grad=g, value_fn=value_fn))
    return jax.jit(lambda g, s, z, v: optimizer.update(g, s, z))


def calibrate(solver, params: Params, loss: Callable, fit: dict, n_steps: int, optimizer=None, iterations: int = 20,
              chunk: int | None = None, state=None, extra_capacity: int = 16, max_reallocations: int = 4,
              progress: Callable | None = None, gradient: Gradient | None = None) -> Calibration:
    """Fit the parameters ``fit`` = {path: (lo, hi)} (start values from ``params``) by ``iterations``
    optax updates of ``loss(diagnostics)`` over a rollout of ``n_steps`` from ``state`` (default
    ``solver.init``). ``optimizer``: an optax GradientTransformation (default adam(0.05) on the
    normalised coordinates); ``optax.lbfgs()`` (with its line search: more loss evaluations per
    iteration, far fewer iterations on an ill-conditioned valley) works too. ``progress(k, loss, params, grads)`` is called after each iteration.
    ``gradient``: how the derivative is taken (``Gradient``: default reverse mode; with smoothing the
    loss's slope at the fit's scale, from forward runs)."""
    import optax

    bounds = check_bounds(params, fit, getattr(getattr(solver, "config", None), "h_over_dx_max", None))
    names = list(bounds)
    if n_steps < 1 or iterations < 0:
        raise ValueError(f"calibrate: n_steps must be >= 1 and iterations >= 0 (got {n_steps}, {iterations})")
    if chunk is not None and n_steps % chunk:
        raise ValueError(f"calibrate: chunk {chunk} does not divide n_steps {n_steps}")
    optimizer = optimizer if optimizer is not None else optax.adam(0.05)
    state = state if state is not None else solver.init(params)

    def compiled(capacity):  # the objective for a start state with a neighbour list of this much room
        st = solver.reallocate(state, params, extra_capacity=capacity)
        f, lo, span = make_objective(solver, params, loss, names, bounds, n_steps, chunk, st)
        return jax.jit(value_and_grad(f, gradient)), _make_update(optimizer, f), lo, span

    vg, update, lo, span = compiled(extra_capacity)
    theta0 = np.array([float(get_param(params, n)) for n in names])
    z = jnp.asarray((theta0 - np.asarray(lo)) / np.asarray(span), dtype=jnp.result_type(float))
    opt_state = optimizer.init(z)
    out = Calibration(names=names)
    reallocs = 0
    k = 0
    while k < iterations + 1:  # the last evaluation reports the final parameters' loss
        t0 = time.perf_counter()
        try:
            (val, overflow), g = vg(z)
        except KeyboardInterrupt:  # keep what was computed
            out.status = f"interrupted at iteration {k}"
            break
        if bool(jnp.any(overflow)):
            if reallocs >= max_reallocations:
                out.status = f"stopped: neighbour list still overflows after {reallocs} larger lists"
                break
            reallocs += 1
            extra_capacity *= 2
            vg, update, lo, span = compiled(extra_capacity)
            continue
        theta = np.asarray(lo + span * z)
        grad = np.asarray(g) / np.asarray(span)  # d loss / d theta
        out.loss.append(float(val))
        out.params.append({n: float(theta[i]) for i, n in enumerate(names)})
        out.grads.append({n: float(grad[i]) for i, n in enumerate(names)})
        if k == 0 and np.all(grad == 0.0):
            warnings.warn("calibrate: the gradient is exactly 0 at the start: the loss does not depend on the fitted "
                          "parameters (an impact window that holds no simulated impact, or a run that ends before the "
                          "data's impacts); the fit will not move", JisphWarning, stacklevel=2)
        out.wall_time.append(time.perf_counter() - t0)
        if progress is not None:
            progress(k, float(val), out.params[-1], out.grads[-1])
        if not (np.isfinite(float(val)) and np.all(np.isfinite(grad))):
            out.status = f"stopped at iteration {k}: loss {float(val)} or gradient {grad.tolist()} not finite"
            break
        if k == iterations:
            out.status = "done"
            break
        updates, opt_state = update(g, opt_state, z, val)
        z = jnp.clip(z + updates, 0.0, 1.0)
        k += 1
    out.final = {n: float(v) for n, v in zip(names, np.asarray(lo + span * z))}
    return out


@dataclass
class Landscape:
    """A loss along one parameter: per value the loss, the reverse-mode derivative, and the slope of
    the landscape itself by central differences of neighbouring losses (one-sided at the ends; both
    second order), with their relative difference |grad - slope| / |slope|. Where that is small the
    gradient describes the loss a fit will see; where it is not, the loss is rougher than the spacing
    of ``values`` resolves or the derivative is not the loss's (a fit on it is a guided random search)."""

    name: str
    values: np.ndarray
    loss: np.ndarray
    grad: np.ndarray
    slope: np.ndarray
    overflow: np.ndarray  # the neighbour list overflowed in that run (its loss is not the scene's)
    wall_time: float = 0.0
    spread: np.ndarray | None = None  # the loss's noise at the smoothing's scale: the smoothed fit's residual RMS
    derivative: str = "reverse-mode"  # or "smoothed" (Gradient.smoothing)
    width: float | None = None  # the smoothing's scale in the parameter's units (Gradient.smoothing)

    @cached_property
    def trend(self) -> np.ndarray | None:
        """With a smoothing ``width``: the landscape's own slope at that scale, the weighted least-squares
        line through all its (non-overflowed) losses with Gaussian weights of that width about each value.
        The runs differ from the smoothed derivative's moved ones, so it checks that derivative
        against the losses it did not see."""
        if self.width is None:
            return None
        ok = ~self.overflow
        out = np.full(len(self.values), np.nan)
        for j, v in enumerate(self.values):
            w = np.exp(-0.5 * ((self.values[ok] - v) / self.width) ** 2)
            A = np.stack([np.ones(ok.sum()), self.values[ok] - v], axis=1) * np.sqrt(w)[:, None]
            out[j] = np.linalg.lstsq(A, self.loss[ok] * np.sqrt(w), rcond=None)[0][1]
        return out

    @property
    def rel_diff(self) -> np.ndarray:
        return self._rel(self.slope)

    def _rel(self, ref) -> np.ndarray:  # |grad - ref| / |ref|
        return np.abs(self.grad - ref) / np.maximum(np.abs(ref), 1e-300)

    def agrees(self, tol: float = 0.2, against: str = "slope") -> np.ndarray:
        """Per value: the gradient within ``tol`` of the landscape's slope (``against="trend"``: of its
        trend) and the run did not overflow."""
        return (self._rel(self.slope if against == "slope" else self.trend) <= tol) & ~self.overflow

    def table(self, tol: float = 0.2) -> str:
        ok = self.agrees(tol)
        sp = self.spread is not None and bool(np.any(self.spread > 0))
        tr = self.trend
        rows = [f"| {self.name} | loss |" + (" loss noise |" if sp else "")
                + f" {self.derivative} d/d{self.name} | landscape slope | relative difference | within {tol:g} |"
                + (f" landscape trend (width {self.width:.3g}) | relative difference |" if tr is not None else ""),
                "|---|---|---|---|---|---|" + ("---|" if sp else "") + ("---|---|" if tr is not None else "")]
        for i, (v, lo, g, sl, d, k) in enumerate(zip(self.values, self.loss, self.grad, self.slope, self.rel_diff, ok)):
            rows.append(f"| {v:.6g} | {lo:.6g} |" + (f" {self.spread[i]:.3g} |" if sp else "")
                        + f" {g:.4g} | {sl:.4g} | {d:.3g} | {'yes' if k else 'no'} |"
                        + (f" {tr[i]:.4g} | {self._rel(tr)[i]:.3g} |" if tr is not None else ""))
        return "\n".join(rows)


def landscape_of(f: Callable, values, name: str = "theta", batch: bool = True, gradient: Gradient | None = None) -> Landscape:
    """``f(theta) -> (loss, overflow)`` (JAX-traceable, theta a scalar; or ``(loss, {"overflow",
    "spread"})``, as ``rollout_loss``) at each of ``values`` (ascending, at least 3): loss and
    derivative in one batched call (``jax.vmap``; ``batch=False``: one value at a time, for memory),
    and the landscape's own slope from the losses. The derivative is reverse-mode, or with
    ``gradient.smoothing`` the smoothed one (``value_and_grad``, the span the values' range)."""
    v = np.asarray(values, dtype=float)
    if v.ndim != 1 or len(v) < 3 or not np.all(np.diff(v) > 0):
        raise ValueError(f"landscape: values must be at least 3 ascending numbers, got {np.round(v, 6).tolist()}")
    vg = value_and_grad(f, gradient, span=v[-1] - v[0])
    t0 = time.perf_counter()
    x = jnp.asarray(v, dtype=jnp.result_type(float))
    if batch:
        (loss, aux), grad = jax.jit(jax.vmap(vg))(x)
    else:
        one = jax.jit(vg)
        out = [one(xi) for xi in x]
        stack = lambda *a: jnp.stack(a)
        (loss, aux), grad = jax.tree_util.tree_map(stack, *out)
    over, spread = (aux["overflow"], np.asarray(aux["spread"], float)) if isinstance(aux, dict) else (aux, None)
    loss, grad = np.asarray(loss, float), np.asarray(grad, float)
    over = np.asarray(over).reshape(len(v), -1).any(axis=1)
    slope = np.gradient(loss, v, edge_order=2)  # central inside, one-sided at the ends; second order, uneven spacing allowed
    smooth = gradient is not None and gradient.smoothing is not None
    return Landscape(name, v, loss, grad, slope, over, time.perf_counter() - t0, spread,
                     "smoothed" if smooth else "reverse-mode", gradient.smoothing * (v[-1] - v[0]) if smooth else None)


def landscape(solver, params: Params, loss: Callable, name: str, values, n_steps: int, chunk: int | None = None,
              state=None, extra_capacity: int = 16, batch: bool = True, gradient: Gradient | None = None) -> Landscape:
    """The loss of ``loss(diagnostics)`` over a rollout of ``n_steps`` along the parameter ``name`` (a
    path into Params, as ``calibrate``'s ``fit``) at ``values``, the others as in ``params``, its
    derivative taken as ``gradient`` says (``Gradient``): look at it before trusting a fit on that
    parameter (``Landscape.agrees``)."""
    state = solver.reallocate(state if state is not None else solver.init(params), params, extra_capacity=extra_capacity)
    dtype = jnp.asarray(get_param(params, name)).dtype
    g = rollout_loss(solver, loss, state, n_steps, chunk)
    return landscape_of(lambda theta: g(set_param(params, name, theta.astype(dtype))), values, name, batch, gradient)


def landscapes(solver, params: Params, loss: Callable, bounds: dict, k: int, n_steps: int, chunk: int | None = None,
               batch: bool = True, path: str | None = None, report: Callable | None = None, tol: float = 0.2,
               gradient: Gradient | None = None) -> list:
    """``landscape`` along each parameter of ``bounds`` ({name: (lo, hi)}) at ``k`` values across its
    bounds, in turn. After each parameter its summary line and ``Landscape.table`` go to ``report(text,
    land)`` (if given) and all so far to the markdown file ``path`` (if given), so a stopped run keeps
    the parameters it finished. Returns the Landscapes."""
    out, lines = [], []
    for name, (lo, hi) in bounds.items():
        land = landscape(solver, params, loss, name, np.linspace(lo, hi, k), n_steps, chunk=chunk, batch=batch,
                         gradient=gradient)
        lines += [f"{name}: {k} values in [{lo:g}, {hi:g}], {land.wall_time:.0f} s ({'one batched call' if batch else 'one at a time'}, "
                  f"compilation included{'; ' + describe(gradient) if gradient is not None else ''}); gradient within "
                  f"{100 * tol:g} % of the landscape's slope at {int(land.agrees(tol).sum())} of {k}"
                  + (f", of its trend at {int(land.agrees(tol, 'trend').sum())} of {k}" if land.width is not None else ""),
                  "", land.table(tol), ""]
        if report is not None:
            report("\n".join(lines[-4:]), land)
        if path is not None:
            with open(path, "w") as f:
                f.write("\n".join(lines))
        out.append(land)
    return out


def describe(gradient: Gradient) -> str:
    """One phrase for a summary line: how the derivative was taken."""
    if gradient.smoothing is None:
        return "reverse mode through the whole run"
    return f"derivative smoothed over {gradient.smoothing:g} of the span ({gradient.samples} + 1 forward runs, least-squares slope)"


# ------------------------------------------------------------------------------------ data and scene files

def scales(scene) -> tuple[float, float]:
    """(time scale T in s, pressure scale P in Pa) of a scene for non-dimensional losses:
    ``scene.info["time_scale"]`` and ``scene.info["pressure_scale"]`` where the scene sets them
    (Lobovský: sqrt(H/g), rho g H), else 1 s and rho0 U^2 (U the velocity scale)."""
    T = float(scene.info.get("time_scale", 1.0))
    P = float(scene.info.get("pressure_scale", scene.rho0 * scene.velocity_scale**2))
    return T, P


def load_sensor_data(items, scene, units: str = "si") -> dict:
    """Measured traces {sensor name: (t in s, p in Pa)} from command-line style items:
    ``NAME=FILE`` (two columns t, p; ``#`` comments; comma or whitespace separated) or a directory
    holding ``lobovsky2014_H300/`` (sensors 2 and 4 of run 5 as ``sensor2``, ``sensor4``, always
    non-dimensional). ``units``: ``"si"`` (s, Pa) or ``"scaled"`` (t* = t / T, p* = p / P with the
    scene's scales, ``scales``)."""
    import os

    from .reference import load_lobovsky

    if units not in ("si", "scaled"):
        raise ValueError(f"units must be 'si' or 'scaled', got {units!r}")
    T, P = scales(scene)
    names = [s.name for s in scene.sensors]
    out = {}
    for item in items:
        if "=" not in item and os.path.isdir(item):
            d = load_lobovsky(item)
            for k in (2, 4):
                out[f"sensor{k}"] = (d[f"sensor{k}"]["t"] * T, d[f"sensor{k}"]["p"] * P)
            continue
        if "=" not in item:
            raise ValueError(f"data item {item!r}: expected SENSOR=FILE or a directory holding lobovsky2014_H300/")
        name, path = item.split("=", 1)
        if not os.path.isfile(path):
            raise ValueError(f"data item {item!r}: no such file {path!r}")
        try:
            with warnings.catch_warnings():  # numpy's own "empty input file" warning: the error below says it
                warnings.simplefilter("ignore", UserWarning)
                a = np.loadtxt(path, comments="#", delimiter="," if path.endswith(".csv") else None, ndmin=2)
        except ValueError as e:
            raise ValueError(f"data file {path!r} is not two numeric columns (t, p): {e}") from None
        if a.shape[1] < 2 or len(a) < 2:
            raise ValueError(f"data file {path!r} needs two columns (t, p) and at least two rows")
        t, p = a[:, 0], a[:, 1]
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ValueError(f"data file {path!r}: {int(np.sum(~np.isfinite(a[:, :2])))} values are not finite numbers")
        if not np.all(np.diff(t) > 0):
            raise ValueError(f"data file {path!r}: the times (first column) must increase, row by row")
        if units == "scaled":
            t, p = t * T, p * P
        out[name] = (t, p)
    for name in out:
        if name not in names:
            raise ValueError(f"data for sensor {name!r}, but the scene's sensors are {names}")
    if not out:
        raise ValueError("no sensor data given")
    return out


def sensor_loss(solver, data: dict, n_steps: int, kind: str = "smoothed", **options):
    """``loss(diagnostics)`` comparing the solver's per-step sensor series with ``data``
    ({sensor name: (t, p)}, SI) by ``jisph.losses.make_trace_loss`` in the scene's scales."""
    from .losses import make_trace_loss

    names = [s.name for s in solver.scene.sensors]
    T, P = scales(solver.scene)
    t = (np.arange(n_steps) + 1) * solver.dt
    refs = {names.index(n): v for n, v in data.items()}
    if kind == "impact" and "windows" in options:  # windows by sensor name
        options = dict(options, windows={names.index(n): w for n, w in options["windows"].items()})
    f = make_trace_loss(kind, t, refs, len(names), time_scale=T, pressure_scale=P, **options)
    return lambda diag: f(diag.sensors)


def sensor_series(solver, params, n_steps: int, state=None, extra_capacity: int = 16):
    """Forward run: (t, sensors (n_steps, n_sensors) in Pa), with the neighbour list re-allocated on
    overflow (``jisph.simulate``)."""
    from .run import simulate

    state = state if state is not None else solver.init(params)
    _, hist = simulate(solver, state, params, n_steps, chunk=min(100, n_steps), snapshot_every=0, speed_limit=None)
    s = hist.array("sensors")[:n_steps]
    return (np.arange(len(s)) + 1) * solver.dt, s


def checkpoint_chunk(n_steps):
    """A divisor of n_steps near sqrt(n_steps) (checkpointed chunks: memory ~ n/c + c states)."""
    best = 1
    for c in range(1, n_steps + 1):
        if n_steps % c == 0 and abs(c - n_steps**0.5) < abs(best - n_steps**0.5):
            best = c
    return best
