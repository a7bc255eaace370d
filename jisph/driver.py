"""Running a ``RunSpec`` (see ``jisph.scenefile``) to files: what ``jisph run`` does, importable.

``run_spec(spec, out_dir)`` builds the solver, runs ``simulate`` in chunks chosen by ``choose_chunks``
with a progress line on stderr, and writes into ``out_dir`` (``jisph.io.write_run``):

* ``scene.toml``: the effective scene file (written first, before the run starts);
* ``run.h5`` / ``run.xdmf``: an initial snapshot at t = 0, one every ``output_interval`` and one at the
  end. Each snapshot holds the fluid particles (kind 0) followed by the wall particles (kind 1): wall
  positions and velocities from ``solver.wall_state(t)`` at the snapshot's time (a moving gate moves),
  wall pressure the marker pressure ``State.p_wall`` of the step that ended at that snapshot (zeros at
  t = 0, and zeros for a snapshot that lacks it);
* ``sensors.csv`` and ``/sensors`` in ``run.h5``: the sensor pressures (Pa) every
  ``round(sensor_interval / dt)`` steps (every step without a sensor_interval): samples of the per-step
  series, not averages;
* ``/metadata``: the scene file text, the resolved parameters/config/params/effects/sensors, dt,
  particle counts, steps, wall time, CG iterations, the run's warnings and its status.

* ``checkpoint.npz``: the state (with its neighbour list) and the history so far, rewritten at every
  snapshot while the run goes; ``resume_run(out_dir)`` (``jisph run --resume DIR``) continues a run
  that was stopped (killed, Ctrl-C, a machine going away) from there, to the same result as an
  uninterrupted run (tested bit for bit). It is removed when the run completes.

The run stops at the first chunk boundary at or after ``end_time`` (``choose_chunks`` keeps the
overshoot under 2 % of the run and under 200 steps). If ``simulate`` raises ``RunFailed`` what it had is written (status
"failed", the message in the metadata) and the exception is re-raised with ``out_dir`` attached.
"""
from __future__ import annotations

import datetime
import math
import os
import sys
from dataclasses import dataclass

import jax
import numpy as np

from . import io
from .run import History, RunFailed, simulate
from .scenefile import RunSpec, build
from .validate import InputError, available_memory, check_out_dir, collected

CHECKPOINT = "checkpoint.npz"
MAX_CHUNK = 200  # steps
MIN_CHUNKS = 50  # a run has at least this many chunks (when it has that many steps)
SCENE_COPY = "scene.toml"


def choose_chunks(dt: float, end_time: float, output_interval: float, max_chunk: int = MAX_CHUNK):
    """``(n_steps, chunk, snapshot_every)`` for ``simulate``: an output interval is a whole number
    ``snapshot_every`` = round(output_interval / (chunk dt)) >= 1 of chunks.

    A chunk has at most ``max_chunk`` steps and at most n_steps / MIN_CHUNKS (so the run, which ends at
    the first chunk boundary at or after end_time, overshoots it by less than 1/MIN_CHUNKS of its
    length). When end_time is a whole number of output intervals the chunk is sized from end_time,
    so the run ends within a few steps of it and each output interval may be a few steps longer than
    asked; otherwise the chunk is round(output_interval / dt) steps cut into equal pieces."""
    if not (dt > 0 and end_time > 0 and output_interval > 0):
        raise ValueError(f"choose_chunks: dt, end_time and output_interval must be > 0 (got {dt}, {end_time}, "
                         f"{output_interval})")
    n_steps = max(1, math.ceil(end_time / dt - 1e-9))
    cmax = max(1, min(max_chunk, n_steps // MIN_CHUNKS))
    ratio = end_time / output_interval
    n_out = round(ratio)
    if n_out >= 1 and abs(ratio - n_out) <= 1e-6 * ratio:  # the outputs divide the run
        per = math.ceil(math.ceil(n_steps / n_out) / cmax)  # chunks per output interval
        chunk = math.ceil(n_steps / (n_out * per))
    else:
        k_out = min(max(1, round(output_interval / dt)), n_steps)  # steps between snapshots
        per = math.ceil(k_out / cmax)
        chunk = math.ceil(k_out / per)
    snapshot_every = max(1, round(output_interval / (chunk * dt)))
    return n_steps, chunk, snapshot_every


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class Progress:
    """A one-line progress display for ``simulate(progress=...)``: simulated time and t/end, steps/s,
    mean CG iterations of the last chunk and ETA. On a terminal the line is rewritten with ``\\r``
    after every chunk; otherwise a full line is printed at most every ``log_every`` seconds."""

    def __init__(self, end_time: float, dt: float, n_steps: int, stream=None, log_every: float = 10.0, start_step: int = 0):
        self.end_time, self.dt, self.n_steps = end_time, dt, n_steps
        self.start_step = start_step  # a resumed run's steps done before (not timed here)
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.log_every = log_every
        self.first = None  # (step, elapsed) after the first chunk (it includes the compilation; rates start after it)
        self.last_print = -math.inf
        self.width = 0
        self.line = ""

    def __call__(self, state, diag, elapsed):
        step, t = int(state.step), float(state.t)
        cg = float(np.mean(np.asarray(diag.cg_iterations)))
        head = f"t = {t:.4f} s / {self.end_time:.4g} s ({100 * t / self.end_time:5.1f} %)  "
        if self.first is None or step <= self.first[0]:
            # the first chunk includes the compilation: its rate would put the ETA far off (14-21 min
            # said for runs that took 15-25 s), so the rate and the ETA start with the second chunk
            self.first, self.first_t = (step, elapsed), t
            self.line = (head + f"first chunk (compiling) {elapsed:.1f} s  CG {cg:5.1f} it/step  ETA after the next "
                         f"chunk  [{_hms(elapsed)} elapsed]")
        else:
            s0, e0 = self.first
            rate = (step - s0) / (elapsed - e0) if elapsed > e0 else float("nan")
            # the ETA from simulated time: an adaptive step's count is not known ahead
            t_rate = (t - self.first_t) / (elapsed - e0) if elapsed > e0 else float("nan")
            eta = (self.end_time - t) / t_rate if t_rate > 0 else float("nan")
            self.line = head + (f"{rate:7.1f} steps/s  CG {cg:5.1f} it/step  ETA {_hms(max(eta, 0.0))}  "
                                f"[{_hms(elapsed)} elapsed]")
        if self.tty:
            self.stream.write("\r" + self.line.ljust(self.width))
            self.width = len(self.line)
            self.stream.flush()
        elif elapsed - self.last_print >= self.log_every or step >= self.n_steps or t >= self.end_time * (1 - 1e-6):
            self.stream.write(self.line + "\n")
            self.stream.flush()
            self.last_print = elapsed

    def close(self):
        if self.tty and self.width:
            self.stream.write("\n")
            self.stream.flush()


def snapshot_with_walls(solver, snap: dict, p_wall=None) -> dict:
    """A snapshot dict of fluid + wall particles (``kind`` 0 / 1) at ``snap["t"]``."""
    xw, uw, _ = solver.wall_state(float(snap["t"]))
    xw, uw = np.asarray(xw), np.asarray(uw)
    n_w = xw.shape[0]
    pw = snap.get("p_wall", p_wall)
    pw = np.zeros(n_w, np.asarray(snap["p"]).dtype) if pw is None else np.asarray(pw)
    x, u, p = np.asarray(snap["x"]), np.asarray(snap["u"]), np.asarray(snap["p"])
    return dict(t=float(snap["t"]), x=np.concatenate([x, xw.astype(x.dtype)]), u=np.concatenate([u, uw.astype(u.dtype)]),
                p=np.concatenate([p, pw.astype(p.dtype)]),
                kind=np.concatenate([np.zeros(len(x), np.int32), np.ones(n_w, np.int32)]))


def sensor_series(spec: RunSpec, dt: float, hist: History, adaptive: bool = False):
    """``(sensors, every)``: the sensors dict for ``write_run`` (None when the scene has none or no step
    ran), sampled every ``every`` = round(sensor_interval / dt) steps (1 without a sensor_interval);
    with an adaptive step (``every`` 0) at the first step at or after each multiple of sensor_interval."""
    names = [s.name for s in spec.scene.sensors]
    every = 1 if spec.sensor_interval is None else (0 if adaptive else max(1, round(spec.sensor_interval / dt)))
    p = hist.array("sensors")
    if not names or p.size == 0:
        return None, every
    t = hist.array("t").astype(np.float64)
    if every:
        sel = (np.arange(1, len(t) + 1) % every) == 0  # step numbers 1, 2, ... (runs start at step 0)
    else:
        k = np.floor(t / spec.sensor_interval + 1e-6)
        sel = np.diff(np.concatenate([[-1.0], k])) > 0
    return dict(t=t[sel], names=names, p=np.asarray(p, np.float64).reshape(len(t), len(names))[sel]), every


def _dt_range(hist: History) -> dict:
    t = hist.array("t").astype(np.float64)
    if t.size < 2:
        return {}
    dts = np.diff(t)
    return dict(dt_min=float(dts.min()), dt_max=float(dts.max()), redone_chunks=int(hist.redone))


def default_out_dir(spec: RunSpec, root: str = "runs") -> str:
    """``runs/<file stem or scene>-<YYYYmmdd-HHMMSS>`` (a suffix -2, -3, ... if it exists)."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = os.path.join(root, f"{spec.name}-{stamp}")
    out, k = base, 2
    while os.path.exists(out):
        out, k = f"{base}-{k}", k + 1
    return out


@dataclass
class RunResult:
    out_dir: str
    solver: object
    params: object
    state: object
    history: History
    metadata: dict


def _write(out_dir, spec, solver, hist, state, chunk, snapshot_every, initial, status, error=None):
    snaps = [initial] + [snapshot_with_walls(solver, s) for s in hist.snapshots]
    if state is not None:  # the last state: its wall pressure is known even without p_wall in History
        final = snapshot_with_walls(solver, dict(t=float(state.t), x=state.x, u=state.u, p=state.p),
                                    p_wall=state.p_wall)
        if len(snaps) > 1 and abs(snaps[-1]["t"] - final["t"]) < 0.5 * solver.dt:
            snaps[-1] = final
        elif final["t"] > snaps[-1]["t"] + 0.5 * solver.dt:
            snaps.append(final)
    adaptive = solver.config.time_step.adaptive
    sensors, every = sensor_series(spec, solver.dt, hist, adaptive)
    cg = hist.array("cg_iterations")
    steps = int(hist.array("t").shape[0])
    meta = dict(
        status=status,
        scene=spec.scene_name,
        name=spec.name,
        description=spec.description,
        scene_source=spec.source,
        scene_file=spec.source_text,
        scene_toml=spec.effective_toml(),
        overrides=list(spec.overrides),
        dim=int(spec.scene.dim),
        dx=float(spec.scene.dx),
        rho0=float(spec.scene.rho0),
        gravity=[float(g) for g in spec.scene.gravity],
        scene_info={k: v for k, v in spec.scene.info.items() if isinstance(v, (int, float, str, bool, type(None)))},
        dt=float(solver.dt),  # the fixed step; an adaptive run's steps: dt_min, dt_max
        adaptive_time_step=adaptive,
        n_fluid=int(spec.scene.n_fluid),
        n_wall=int(len(solver.walls.x)),
        steps=steps,
        **(_dt_range(hist) if adaptive else {}),
        t_end=float(state.t) if state is not None else 0.0,
        chunk=int(chunk),
        snapshot_every=int(snapshot_every),
        sensor_every=int(every),
        wall_time=float(hist.wall_time),
        steps_per_s=float(steps / hist.wall_time) if hist.wall_time > 0 else 0.0,
        mean_cg_iterations=float(cg.mean()) if cg.size else 0.0,
        max_cg_iterations=int(cg.max()) if cg.size else 0,
        reallocations=int(hist.reallocations),
        warnings=list(hist.warnings),
        packing=solver.packing,  # how the initial fill was packed (jisph.packing; None: not packed)
    )
    meta.update(spec.resolved())
    if error is not None:
        meta["error"] = str(error)
    io.write_run(out_dir, snaps, sensors, meta)
    return meta


def save_checkpoint(path, state, hist: History, layout: dict):
    """The run so far, enough to resume it exactly: the state arrays, the neighbour list (indices,
    reference positions, capacity), the multigrid operators in use, the per-step diagnostics, the
    snapshots and the run layout.
    Written to a temporary file and renamed, so a kill while writing leaves the previous one."""
    import json

    arrays = dict(
        x=np.asarray(state.x), u=np.asarray(state.u), p=np.asarray(state.p), p_wall=np.asarray(state.p_wall),
        t=np.asarray(state.t), step=np.asarray(state.step), surface=np.asarray(state.surface),
        clock_dt=np.asarray(state.clock.dt), clock_t0=np.asarray(state.clock.t0), clock_step0=np.asarray(state.clock.step0),
        nbrs_idx=np.asarray(state.nbrs.idx), nbrs_reference=np.asarray(state.nbrs.reference_position),
        nbrs_overflow=np.asarray(state.nbrs.overflow), nbrs_wall_rows=np.asarray(state.nbrs.wall_rows),
        nbrs_wall_idx=np.asarray(state.nbrs.wall_idx),
    )
    if state.multigrid is not None:  # the multigrid operators kept between assemblies (config.ppe.multigrid_refresh)
        for i, leaf in enumerate(jax.tree_util.tree_leaves(state.multigrid)):
            arrays[f"multigrid_{i}"] = np.asarray(leaf)
    for k in hist.diagnostics:
        arrays[f"diag_{k}"] = hist.array(k)
    for i, sn in enumerate(hist.snapshots):
        for k, v in sn.items():
            arrays[f"snap{i}_{k}"] = np.asarray(v)
    info = dict(layout, n_snapshots=len(hist.snapshots), wall_time=hist.wall_time, reallocations=hist.reallocations,
                warnings=hist.warnings, cell_capacity=int(state.nbrs.cell_capacity),
                wall_rows_shape=[int(v) for v in state.nbrs.wall_rows_shape])
    arrays["info"] = np.frombuffer(json.dumps(info).encode(), dtype=np.uint8)
    tmp = path + ".tmp.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def load_checkpoint(path, solver, params):
    """(state, history, layout) from ``save_checkpoint``'s file, the state rebuilt on ``solver`` (a
    file without the multigrid operators: the next step assembles them)."""
    import json

    import jax.numpy as jnp

    try:
        with np.load(path) as ck:
            d = {k: ck[k] for k in ck.files}
        info = json.loads(bytes(d.pop("info")).decode())
        missing = [k for k in ("x", "u", "p", "p_wall", "t", "step", "nbrs_idx") if k not in d]
    except Exception as e:  # not an npz of ours
        raise ValueError(f"{path}: not a jisph checkpoint ({type(e).__name__}: {e})") from None
    if missing:
        raise ValueError(f"{path}: not a complete jisph checkpoint (missing {', '.join(missing)})")
    state = solver.init(params)
    if d["x"].shape != state.x.shape:
        raise ValueError(f"{path}: the checkpoint has {d['x'].shape[0]} fluid particles, the scene file builds "
                         f"{state.x.shape[0]}: not a checkpoint of this run")
    nbrs = state.nbrs.set(idx=jnp.asarray(d["nbrs_idx"]), reference_position=jnp.asarray(d["nbrs_reference"]),
                          overflow=jnp.asarray(d["nbrs_overflow"]), cell_capacity=info["cell_capacity"],
                          wall_rows=jnp.asarray(d["nbrs_wall_rows"]), wall_idx=jnp.asarray(d["nbrs_wall_idx"]),
                          wall_rows_shape=tuple(info.get("wall_rows_shape", state.nbrs.wall_rows_shape)))
    state = state.__class__(x=jnp.asarray(d["x"]), u=jnp.asarray(d["u"]), p=jnp.asarray(d["p"]),
                            p_wall=jnp.asarray(d["p_wall"]), t=jnp.asarray(d["t"]), step=jnp.asarray(d["step"]),
                            nbrs=nbrs, surface=jnp.asarray(d["surface"]), multigrid=state.multigrid,
                            clock=state.clock)
    if "clock_dt" in d:  # a checkpoint written before the clock existed ran at the fixed step from t = 0
        state = state.replace(clock=state.clock.replace(dt=jnp.asarray(d["clock_dt"]), t0=jnp.asarray(d["clock_t0"]),
                                                        step0=jnp.asarray(d["clock_step0"])))
    if state.multigrid is not None:
        leaves, tree = jax.tree_util.tree_flatten(state.multigrid)
        if all(f"multigrid_{i}" in d for i in range(len(leaves))):
            state = state.replace(multigrid=jax.tree_util.tree_unflatten(
                tree, [jnp.asarray(d[f"multigrid_{i}"]) for i in range(len(leaves))]))
    hist = History()
    for k in [k[5:] for k in d if k.startswith("diag_")]:
        hist.diagnostics[k] = [d[f"diag_{k}"]]
    for i in range(info["n_snapshots"]):
        pre = f"snap{i}_"
        hist.snapshots.append({k[len(pre):]: (float(v) if k == pre + "t" else v) for k, v in d.items() if k.startswith(pre)})
    hist.wall_time, hist.reallocations, hist.warnings = info["wall_time"], info["reallocations"], list(info["warnings"])
    return state, hist, info


def _merge(first: History, then: History) -> History:
    out = History(wall_time=first.wall_time + then.wall_time, reallocations=first.reallocations + then.reallocations,
                  redone=first.redone + then.redone,
                  warnings=first.warnings + then.warnings, snapshots=first.snapshots + then.snapshots)
    for k in set(first.diagnostics) | set(then.diagnostics):
        out.diagnostics[k] = first.diagnostics.get(k, []) + then.diagnostics.get(k, [])
    return out


def run_spec(spec: RunSpec, out_dir: str | None = None, progress=True, stream=None, overwrite: bool = False) -> RunResult:
    """Run ``spec`` and write its output into ``out_dir`` (default ``default_out_dir(spec)``).

    ``progress``: True for the progress line on ``stream`` (default stderr), False for none, or a
    callable ``(state, diag, elapsed)`` passed to ``simulate``. A folder that holds a run already is
    refused unless ``overwrite`` (the experiments and notebooks re-run into theirs; ``jisph run`` does
    not overwrite). Raises ``RunFailed`` (after writing what the run had; ``err.out_dir`` says where)."""
    out_dir = out_dir or default_out_dir(spec)
    check_out_dir(out_dir)
    for f in () if overwrite else (io.RUN_FILE, CHECKPOINT):
        if os.path.exists(os.path.join(out_dir, f)):  # it was overwritten without a word
            raise InputError("--out", f"{out_dir}: holds a run already ({f}); choose another folder, remove it, or "
                             f"continue it with `jisph run --resume {out_dir}`")
    built = prepare(spec)  # a value the solver refuses leaves no output folder behind
    try:
        os.makedirs(out_dir, exist_ok=True)
        with open(os.path.join(out_dir, SCENE_COPY), "w", encoding="utf-8") as f:
            f.write(spec.effective_toml())
    except OSError as e:
        raise InputError("--out", f"{out_dir}: cannot be written: {e.strerror}") from None
    return _run(spec, out_dir, progress, stream, built=built)


HISTORY_BYTES_PER_STEP = 8 * 12  # the per-step diagnostics simulate keeps (t, CG iterations, residual, ...)


def prepare(spec: RunSpec):
    """``(solver, params, warnings, layout)``: the solver built (everything make_solver refuses is refused
    here, its JisphWarnings collected) and the run's chunks, the step count checked against memory."""
    with collected() as msgs:
        solver, params = build(spec)
    n_steps, chunk, snapshot_every = choose_chunks(solver.dt, spec.end_time, spec.output_interval)
    need = n_steps * (HISTORY_BYTES_PER_STEP + 8 * len(spec.scene.sensors))
    if need > available_memory() // 4:
        raise InputError("end_time", f"{spec.end_time:g} s is {n_steps:.3g} steps of dt = {solver.dt:.3g} s"
                         + (" (config.dt)" if spec.config.dt is not None else "") + ", whose "
                         f"per-step history alone needs {need / 2**30:.3g} GiB (this machine has "
                         f"{available_memory() / 2**30:.3g} GiB); run shorter pieces or a larger dx")
    u0 = float(np.max(np.linalg.norm(spec.scene.fluid_u, axis=1)))
    if spec.speed_limit is not None and u0 > spec.speed_limit * spec.scene.velocity_scale:  # the guard's stop at step 1
        raise InputError("velocity_scale", f"the initial speed {u0:.3g} m/s is above speed_limit x the scene's "
                         f"velocity_scale ({spec.speed_limit:g} x {spec.scene.velocity_scale:.3g} m/s): raise the "
                         f"scene's velocity_scale (it sets dt too) or speed_limit")
    return solver, params, msgs, (n_steps, chunk, snapshot_every)


def resume_run(out_dir: str, progress=True, stream=None) -> RunResult:
    """Continue the run in ``out_dir`` (its ``scene.toml`` and ``checkpoint.npz``) to its end time and
    write its output as ``run_spec`` would have. Raises FileNotFoundError if there is nothing to resume."""
    from .scenefile import load_scene_file

    ck = os.path.join(out_dir, CHECKPOINT)
    if not os.path.isfile(ck):
        done = os.path.isfile(os.path.join(out_dir, io.RUN_FILE))
        raise FileNotFoundError(f"{out_dir}: no {CHECKPOINT} to resume from"
                                + (" (the run is complete, or was written before checkpoints existed)" if done else ""))
    spec = load_scene_file(os.path.join(out_dir, SCENE_COPY))
    return _run(spec, out_dir, progress, stream, resume_from=ck)


def _run(spec, out_dir, progress, stream, resume_from=None, built=None):
    solver, params, build_warnings, (n_steps, chunk, snapshot_every) = built or prepare(spec)
    total = -(-n_steps // chunk) * chunk  # whole chunks (the end time is passed by less than one): one compilation
    import hashlib

    # the scene file as run: a checkpoint resumes only the run it was written by (an edited scene.toml
    # resumed silently into a run of two settings)
    layout = dict(total_steps=total, chunk=chunk, snapshot_every=snapshot_every,
                  scene_sha256=hashlib.sha256(spec.effective_toml().encode()).hexdigest())
    state0 = solver.init(params)
    initial = snapshot_with_walls(solver, dict(t=0.0, x=state0.x, u=state0.u, p=state0.p))
    before = History()
    if resume_from is not None:
        state0, before, saved = load_checkpoint(resume_from, solver, params)
        if saved.get("scene_sha256", layout["scene_sha256"]) != layout["scene_sha256"]:
            raise ValueError(f"{out_dir}: {SCENE_COPY} was changed after the checkpoint was written: the run cannot "
                             f"continue under other settings (start a new run with the edited file)")
        if any(saved[k] != v for k, v in layout.items() if k != "scene_sha256"):
            raise ValueError(f"{resume_from}: saved for {saved['total_steps']} steps in chunks of {saved['chunk']}, "
                             f"the scene file now gives {total} in chunks of {chunk}: not a checkpoint of this run")
    done = int(state0.step)
    ck_path = os.path.join(out_dir, CHECKPOINT)
    printer = None
    if progress is True:
        printer = Progress(spec.end_time, solver.dt, total, stream=stream, start_step=done)
        cb = printer
        printer.stream.write(
            f"{spec.name}: {spec.scene.dim}-D {spec.scene_name}, {spec.scene.n_fluid} fluid + {len(solver.walls.x)} wall "
            f"particles, "
            + (f"dt adaptive up to {solver.config.time_step.max_ratio:g} x {solver.dt:.4g} s, chunks of at most {chunk} steps "
               f"(the first one compiles), a snapshot every {spec.output_interval:g} s" if solver.config.time_step.adaptive else
               f"dt = {solver.dt:.4g} s, {total} steps in chunks of {chunk} (the first one compiles), "
               f"a snapshot every {snapshot_every} chunk(s)")
            + f"; output in {out_dir}"
            + (f"; resumed at step {done} (t = {float(state0.t):.4g} s)" if resume_from else "") + "\n")
        for w in build_warnings:
            printer.stream.write(f"warning: {w}\n")
        printer.stream.flush()
    else:
        cb = progress or None

    def checkpoint(state, hist):
        save_checkpoint(ck_path, state, _merge(before, hist), layout)

    if resume_from is None:
        before.warnings = list(spec.warnings) + list(build_warnings)  # into the metadata with the run's own
    try:
        if solver.config.time_step.adaptive:
            state, hist = simulate(solver, state0, params, chunk=chunk, progress=cb, speed_limit=spec.speed_limit,
                                   checkpoint=checkpoint, until=spec.end_time, output_interval=spec.output_interval)
        else:
            state, hist = simulate(solver, state0, params, total - done, chunk=chunk, snapshot_every=snapshot_every,
                                   progress=cb, speed_limit=spec.speed_limit, checkpoint=checkpoint)
    except RunFailed as e:
        status = "interrupted" if e.interrupted else "failed"
        _write(out_dir, spec, solver, _merge(before, e.history), e.state, chunk, snapshot_every, initial, status, error=e)
        e.out_dir = out_dir
        raise
    finally:
        if printer is not None:
            printer.close()
    hist = _merge(before, hist)
    meta = _write(out_dir, spec, solver, hist, state, chunk, snapshot_every, initial, "completed")
    if os.path.exists(ck_path):
        os.remove(ck_path)
    return RunResult(out_dir, solver, params, state, hist, meta)
