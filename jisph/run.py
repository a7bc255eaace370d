"""Runs: ``lax.scan`` over chunks of steps, with the guards that need the host between chunks.

``simulate`` jits one chunk (``chunk`` steps under ``lax.scan``) and loops over chunks in Python. After
each chunk it checks the neighbour-list overflow flag: on overflow it re-allocates the list (outside
jit, with more capacity) and redoes the chunk from its start, so no neighbour is dropped. On a
non-finite value it stops and raises ``RunFailed``, which carries everything computed up to the last
good chunk.
"""
from __future__ import annotations

import functools
import math
import os
import time
from dataclasses import dataclass, field
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .checks import check_h_over_dx, check_params
from .state import Diagnostics, Params, State
from .timestep import Adaptive, with_dt

COMPILATION_CACHE_ENV = "JISPH_COMPILATION_CACHE"  # a directory, or "off"


def enable_compilation_cache(path: str | None = None, min_compile_seconds: float = 1.0) -> str | None:
    """Keep compiled programs on disk (JAX's persistent compilation cache), so that a later process
    that builds the same step (same scene, config, shapes and jax version) loads it instead of
    compiling it again: the 2-D dam break at dx 5 mm, first chunk of 100 steps 16.4 s cold, 7.1 s
    from the cache (the rest is tracing). ``path``: the directory; default the environment's
    JISPH_COMPILATION_CACHE, else ~/.cache/jisph/xla; JISPH_COMPILATION_CACHE=off leaves the cache
    off. Only programs that took at least ``min_compile_seconds`` to compile are kept. This is a
    process-wide JAX setting (the experiments' scripts and ``jisph run`` call it). Returns the
    directory, or None when left off."""
    path = path or os.environ.get(COMPILATION_CACHE_ENV) or os.path.join(os.path.expanduser("~"), ".cache", "jisph", "xla")
    if path == "off":
        return None
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    return path


@dataclass
class History:
    """Per-step diagnostics (numpy, concatenated over chunks) and snapshots at chunk ends."""

    diagnostics: dict = field(default_factory=dict)
    snapshots: list = field(default_factory=list)  # dicts with t, x, u, p (fluid) and p_wall (wall particles)
    wall_time: float = 0.0
    compile_time: float = 0.0  # of wall_time: compiling chunks (the first of each size, each re-allocation's)
    reallocations: int = 0
    redone: int = 0  # chunks run again at a shorter step (an adaptive time step, jisph.timestep)
    last_state: object = None  # the state after the last finished chunk (what an interrupted run keeps)
    warnings: list = field(default_factory=list)  # solver health, one line per chunk that had trouble

    def append(self, diag: Diagnostics):
        d = {k: np.asarray(v) for k, v in vars(diag).items() if v is not None}
        for k, v in d.items():
            self.diagnostics.setdefault(k, []).append(v)

    def array(self, key):
        return np.concatenate(self.diagnostics[key]) if key in self.diagnostics else np.zeros(0)


class RunFailed(RuntimeError):
    def __init__(self, message, history: History, state: State):
        super().__init__(message)
        self.history = history
        self.state = state
        self.interrupted = False  # True: stopped by Ctrl-C, not by a guard


@functools.lru_cache(maxsize=32)
def make_chunk(step: Callable, chunk: int):
    """A jitted function running ``chunk`` steps: (state, params) -> (state, stacked Diagnostics).

    Cached per (step, chunk), so repeated ``simulate`` calls on one solver compile once."""

    @jax.jit
    def run_chunk(state, params):
        return jax.lax.scan(lambda s, _: step(s, params), state, None, length=chunk)

    return run_chunk


def rollout(step: Callable, state: State, params: Params, n_steps: int, chunk: int | None = None):
    """``n_steps`` of ``step`` under ``lax.scan``: pure, jittable and differentiable in ``params``.

    Derivatives (``jax.grad`` of any scalar of the result) go through every step: the pressure solve
    is differentiated implicitly (the CG adjoint, ``jisph.pressure``); the discrete choices of a step
    (neighbour lists, free-surface flags, dry markers) are integers and booleans and are held fixed.
    With ``chunk`` (a divisor of ``n_steps``) the steps run as checkpointed chunks (``jax.checkpoint``):
    reverse mode then keeps one state per chunk and recomputes the steps inside a chunk, so memory
    grows like n_steps / chunk + chunk states instead of n_steps. No re-allocation happens here: give
    the state a neighbour list with room (``solver.reallocate(state, params, extra_capacity)``) and
    check ``Diagnostics.overflow``. Returns (final state, Diagnostics stacked over the steps).
    """

    def one(s, _):
        return step(s, params)

    if chunk is None:
        return jax.lax.scan(one, state, None, length=n_steps)
    if n_steps % chunk:
        raise ValueError(f"rollout: chunk {chunk} does not divide n_steps {n_steps}")

    @jax.checkpoint
    def run_chunk(s, _):
        return jax.lax.scan(one, s, None, length=chunk)

    out, diag = jax.lax.scan(run_chunk, state, None, length=n_steps // chunk)
    return out, jax.tree_util.tree_map(lambda a: a.reshape((n_steps,) + a.shape[2:]), diag)


COURANT_LIMIT = 1.0  # a run fails once a particle moves more than this many smoothing lengths in one step
MAX_REDOS = 4  # an adaptive run's chunk is run again at most this many times in a row at a shorter step
SPEED_LIMIT = 3.0  # default: a run fails once a particle is faster than this multiple of the scene's velocity scale


def simulate(solver, state: State, params: Params, n_steps: int | None = None, chunk: int = 100, snapshot_every: int = 1,
             progress: Callable | None = None, speed_limit: float | None = SPEED_LIMIT,
             checkpoint: Callable | None = None, *, until: float | None = None,
             output_interval: float | None = None) -> tuple[State, History]:
    """Advance ``n_steps`` steps, or to the time ``until`` (s), in chunks of ``chunk`` (a last, shorter
    chunk makes up the rest: one more compilation, 5-10 s for a dam break; whole chunks avoid it).
    Returns the final state and History.

    Under ``Config.time_step`` adaptive (``jisph.timestep``) the run needs ``until``: every chunk has
    ``chunk`` steps (fewer where one output interval is fewer steps at the largest dt), its dt chosen
    before it from the speeds reached, the last ones fitted to end on ``until``; a snapshot is taken
    at the first chunk end at or after every ``output_interval`` (s; default: at the end only). With the
    fixed step, a snapshot is taken every ``snapshot_every`` chunks and at the end.

    ``speed_limit``: a particle faster than ``speed_limit * scene.velocity_scale`` (e.g. 3 x 2.5 sqrt(gH)
    in the dam break) means the run has gone unstable even if every value is still finite; the run
    stops with ``RunFailed`` naming the step, the time and the particle. None disables the check. A
    Courant number |u|max dt / h above ``COURANT_LIMIT`` (1) stops the run too, whatever speed_limit.
    ``checkpoint(state, history)`` is called after each snapshot (``jisph.driver`` saves the run there,
    for ``jisph run --resume``). Ctrl-C (KeyboardInterrupt) between or inside chunks ends the run with
    ``RunFailed`` (``interrupted`` True) carrying the history and state of the last finished chunk.
    """
    adaptive = solver.config.time_step.adaptive
    if (n_steps is None) == (until is None):
        raise ValueError("simulate: give n_steps or until (the end time), not both")
    if adaptive and until is None:
        raise ValueError("simulate: an adaptive time step (Config.time_step) runs to a time: give until, not n_steps")
    if output_interval is not None and not output_interval > 0:
        raise ValueError(f"simulate: output_interval must be > 0, got {output_interval}")
    if until is not None and not adaptive:
        n_steps = max(0, math.ceil((until - float(state.t)) / float(state.clock.dt) - 1e-9))
    if chunk < 1 or (n_steps is not None and n_steps < 0):
        raise ValueError(f"simulate: chunk must be >= 1 and n_steps >= 0 (got chunk={chunk}, n_steps={n_steps})")
    # the parameters may differ from make_solver's (a fit, a sweep by hand): the same ranges hold
    check_h_over_dx(params.h_over_dx, solver.config)
    check_params(params, solver.scene, warn=False)
    hist = History()
    t0 = time.perf_counter()
    if adaptive:
        chooser = Adaptive(solver, float(params.h_over_dx) * float(solver.scene.dx), chunk)
        if output_interval is not None:  # at most one output interval per chunk at the largest step
            chooser.steps = min(chunk, max(1, int(output_interval / chooser.dt_max)))
        plan = _AdaptivePlan(chooser, float(state.t), until, output_interval)
    else:
        plan = _FixedPlan([chunk] * (n_steps // chunk) + ([n_steps % chunk] if n_steps % chunk else []), snapshot_every)
    try:
        return _chunks(solver, state, params, plan, progress, speed_limit, checkpoint, hist, t0)
    except KeyboardInterrupt:
        hist.wall_time = time.perf_counter() - t0
        st = hist.last_state if hist.last_state is not None else state
        err = RunFailed(f"interrupted (Ctrl-C) after step {int(st.step)} (t = {float(st.t):.6g} s); output kept up to "
                        f"there", hist, st)
        err.interrupted = True
        raise err from None


class _FixedPlan:
    """Chunks of the given sizes at the state's own dt; a snapshot every ``every`` chunks and at the end."""

    def __init__(self, sizes, every):
        self.sizes, self.every, self.k = sizes, every, 0

    def next(self, state, speed):
        return (self.sizes[self.k], None) if self.k < len(self.sizes) else None

    def redo(self, state, diag):
        return False

    def done(self, state):  # the chunk was kept: is a snapshot due?
        self.k += 1
        return bool(self.every) and (self.k % self.every == 0 or self.k == len(self.sizes))


class _AdaptivePlan:
    """Chunks of ``chooser.steps`` steps, each at the dt ``chooser`` (jisph.timestep.Adaptive) picks,
    the last ones fitted to end on ``until``; a snapshot at the first chunk end at or after each
    output time, and at the end."""

    def __init__(self, chooser, t_start, until, output_interval):
        self.chooser, self.until, self.interval = chooser, float(until), output_interval
        self.tol = 1e-6 * max(abs(self.until), 1e-9)
        self.next_out = self._after(t_start)

    def next(self, state, speed):
        t = float(state.t)
        if t >= self.until - self.tol:
            return None
        dt = self.chooser.proposal(t, speed, float(state.clock.dt))  # the last chunk's dt (the fixed one at first)
        return self.chooser.steps, self.chooser.fitted(t, dt, self.until)

    def _after(self, t):
        if self.interval is None:
            return self.until
        return min((math.floor(t / self.interval + 1e-6) + 1) * self.interval, self.until)

    def redo(self, state, diag):
        """The chunk just run from ``state`` went too fast for its dt (run it again at the dt its speed asks)."""
        return self.chooser.too_fast(float(np.max(np.asarray(diag.max_speed))), float(state.clock.dt))

    def done(self, state):
        t = float(state.t)
        if t < self.next_out - self.tol and t < self.until - self.tol:
            return False
        self.next_out = self._after(t)
        return True


def _first_non_finite(solver, state, params, n):
    """Replays the ``n`` steps from ``state`` one at a time (one more compilation, on failure only)
    and returns (indices of the fluid particles non-finite after the first bad step, their positions
    before it); NaN spreads through the pressure solve to the whole chunk, the first step shows where
    it began."""
    run1 = make_chunk(solver.step, 1)
    s = state
    for _ in range(n):
        new, _ = run1(s, params)
        bad = ~(np.isfinite(np.asarray(new.x)).all(1) & np.isfinite(np.asarray(new.u)).all(1)
                & np.isfinite(np.asarray(new.p)))
        if bad.any():
            return np.where(bad)[0], np.asarray(s.x)
        s = new
    return np.zeros(0, int), np.asarray(s.x)


def extra_slots(state, tries: int) -> int:
    """Neighbour slots added beyond Config.neighbor_capacity x the most neighbours at the ``tries``-th
    re-allocation in a row: a tenth of the list's present width (at least 4), doubling each try."""
    return max(4, math.ceil(0.1 * int(state.nbrs.idx.shape[1]))) * 2 ** (tries - 1)


def _chunks(solver, state, params, plan, progress, speed_limit, checkpoint, hist, t0):
    tries = redos = 0
    hist.last_state = state
    speed = float(np.max(np.linalg.norm(np.asarray(state.u), axis=-1), initial=0.0))  # the fastest so far
    while (todo := plan.next(state, speed)) is not None:
        size, dt = todo
        if dt is not None:
            state = with_dt(state, dt)
        run_chunk = make_chunk(solver.step, size)
        tc = time.perf_counter()
        run_chunk.lower(state, params).compile()  # cached after the first time: timed apart from the run
        hist.compile_time += time.perf_counter() - tc
        new, diag = run_chunk(state, params)
        if bool(jnp.any(diag.overflow)):
            # redo the chunk from its start with a larger list: the most neighbours now times
            # Config.neighbor_capacity plus a tenth of the old width (at least 4 slots), doubling
            # each time it is not enough (the chunk may crowd particles more than its start state
            # shows; each try recompiles the chunk, so a 3-D splash must not creep up 2 slots at a time)
            tries += 1
            if tries > 12:
                raise RunFailed("neighbour list keeps overflowing after 12 re-allocations", hist, state)
            state = solver.reallocate(state, params, extra_capacity=extra_slots(state, tries))
            hist.reallocations += 1
            continue
        tries = 0
        if redos < MAX_REDOS and plan.redo(state, diag):  # the flow sped up within the chunk: again, at a shorter step
            speed = float(np.max(np.asarray(diag.max_speed)))
            redos += 1
            hist.redone += 1
            continue
        redos = 0
        if not bool(jnp.all(diag.finite)):
            bad = int(np.argmin(np.asarray(diag.finite)))
            hist.wall_time = time.perf_counter() - t0
            which, before = _first_non_finite(solver, state, params, bad + 1)
            named = ", ".join(f"{i} (last at {np.round(before[i], 4).tolist()})" for i in which[:5])
            raise RunFailed(
                f"non-finite values at step {int(state.step) + bad + 1} (t = {float(diag.t[bad]):.6g} s): "
                f"{len(which)} fluid particle(s) non-finite after that step, e.g. {named}; "
                f"output kept up to t = {float(state.t):.6g} s", hist, state)
        dt = float(state.clock.dt)
        courant = np.asarray(diag.max_speed) * dt / (float(params.h_over_dx) * float(solver.scene.dx))
        if courant.max() > COURANT_LIMIT:
            bad = int(np.argmax(courant > COURANT_LIMIT))
            hist.wall_time = time.perf_counter() - t0
            raise RunFailed(
                f"Courant number {courant[bad]:.3g} = |u|max dt / h above {COURANT_LIMIT:g} at step {int(state.step) + bad + 1} "
                f"(t = {float(diag.t[bad]):.6g} s, |u|max {float(diag.max_speed[bad]):.3g} m/s, dt {dt:.4g} s): "
                f"particles cross a smoothing length per step; output kept up to t = {float(state.t):.6g} s", hist, state)
        if speed_limit is not None:
            u_max = speed_limit * float(solver.scene.velocity_scale)
            ms = np.asarray(diag.max_speed)
            if ms.max() > u_max:
                bad = int(np.argmax(ms > u_max))
                hist.wall_time = time.perf_counter() - t0
                speeds = np.linalg.norm(np.asarray(new.u), axis=1)
                worst = int(np.argmax(speeds))
                raise RunFailed(
                    f"unstable: speed {ms[bad]:.3g} m/s at step {int(state.step) + bad + 1} (t = {float(diag.t[bad]):.6g} s) "
                    f"exceeds {speed_limit:g} x the scene's velocity scale ({u_max:.3g} m/s); at the chunk's end the fastest "
                    f"is fluid particle {worst} at x = {np.round(np.asarray(new.x)[worst], 4).tolist()}; "
                    f"output kept up to t = {float(state.t):.6g} s", hist, state)
        res = float(jnp.max(diag.cg_residual))
        if res > 10 * solver.config.ppe.tol:
            hist.warnings.append(f"t = {float(new.t):.4g} s: CG relative residual up to {res:.2e} (cg_tol {solver.config.ppe.tol:g})")
        if solver.scene.free_surface and int(jnp.min(diag.n_surface)) == 0:  # a closed box has none by design
            hist.warnings.append(f"t = {float(new.t):.4g} s: no free-surface particle (the PPE has no Dirichlet row)")
        state = new
        # the next dt from the speeds at the chunk's end (a resumed run sees the same state)
        speed = float(np.max(np.linalg.norm(np.asarray(state.u), axis=-1), initial=0.0))
        hist.append(diag)
        hist.last_state = state
        if plan.done(state):
            hist.snapshots.append(dict(t=float(state.t), x=np.asarray(state.x), u=np.asarray(state.u), p=np.asarray(state.p),
                                       p_wall=np.asarray(state.p_wall)))
            if checkpoint is not None:
                hist.wall_time = time.perf_counter() - t0
                checkpoint(state, hist)
        if progress is not None:
            progress(state, diag, time.perf_counter() - t0)
    hist.wall_time = time.perf_counter() - t0
    return state, hist
