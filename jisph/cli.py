"""The ``jisph`` command line (a thin layer over jisph.scenefile, jisph.driver and jisph.plotting).

    jisph run SCENE_OR_FILE [--set key=value ...] [--out DIR] [--quiet]
    jisph scenes
    jisph plot DIR [--data DATA_DIR]
    jisph calibrate SCENE_FILE DATA... [--fit PATH=LO:HI ...] [--loss KIND] [--iterations N] [--landscape K]
                    [--smoothing S [--samples M]] [--out DIR]

``run`` takes a scene file (see jisph.scenefile for the format) or a bare scene name, writes run.h5,
run.xdmf (ParaView), sensors.csv and scene.toml into DIR (default runs/<name>-<timestamp>) and prints
DIR on stdout; progress goes to stderr. Exit status: 0 done, 1 the run failed (partial output written),
2 a bad scene file, override or argument, 130 interrupted.

``calibrate`` fits parameters of a scene file to measured sensor traces (jisph.calibrate): DATA is
SENSOR=FILE (columns t, p) or a directory holding lobovsky2014_H300/; it writes history.csv,
calibration.json, fitted.toml (the scene file with the fitted [params]) and before_after.png. With
``--landscape K`` it first writes landscape.md: per fitted parameter, the loss at K values across its
bounds, its derivative and the landscape's own slope (``jisph.calibrate.landscape``).
``--smoothing S`` takes the derivative as the loss's slope smoothed over S of each parameter's span,
from M + 1 forward runs (``jisph.calibrate.Gradient``: the one that follows the loss through an
impact), for the landscape and the fit alike.
"""
from __future__ import annotations

import argparse
import inspect
import os
import sys
import time

EXAMPLES = """examples:
  jisph scenes
  jisph run scenes/hydrostatic_2d.toml
  jisph run scenes/lobovsky_H300_2d.toml --set parameters.dx=0.01 --out runs/lob10
  jisph run hydrostatic --set end_time=0.5 parameters.dx=0.02 config.boundary=pseudo_neumann
  jisph plot runs/lob10
  jisph calibrate scenes/lobovsky_H300_2d.toml ../shared/data --set parameters.dx=0.02 end_time=0.6 \
      --fit h_over_dx=1.1:1.6 marker_scale=0.5:1.5 --iterations 10 --out runs/cal
"""


DATA_HELP = ("the data folder, holding lobovsky2014_H300/ and stanford_bunny/ (default $JISPH_DATA, else ../shared/data "
             "beside a source checkout)")


class _Parser(argparse.ArgumentParser):
    """argparse with its errors in one line (not the usage block), exit status 2 as before."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see `{self.prog} --help`)\n")


def _parser():
    ap = _Parser(prog="jisph", description="Differentiable incompressible SPH: run scenes, list them, "
                                 "plot runs.", epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run a scene file or a scene by name", description="Run a scene file (TOML, see "
                       "`python -c 'import jisph.scenefile as s; print(s.__doc__)'`) or a bare scene name.")
    r.add_argument("scene", metavar="SCENE_OR_FILE", nargs="?", help="a .toml scene file or a scene name (`jisph scenes`)")
    r.add_argument("--set", dest="overrides", metavar="KEY=VALUE", nargs="+", action="extend", default=[],
                   help="override a key of the file, e.g. parameters.dx=0.02 config.boundary=pseudo_neumann end_time=1")
    r.add_argument("--out", metavar="DIR", default=None, help="output directory (default runs/<name>-<timestamp>)")
    r.add_argument("--quiet", action="store_true", help="no progress or summary on stderr")
    r.add_argument("--resume", metavar="DIR", default=None,
                   help="continue the stopped run in DIR from its last checkpoint (no SCENE_OR_FILE; its scene.toml is used)")
    r.add_argument("--data", metavar="DATA_DIR", default=None, help=DATA_HELP)
    sub.add_parser("scenes", help="list the scenes, their parameters, the Config fields and the effects")
    p = sub.add_parser("plot", help="write sensors.png, snapshots.png and speed.png for a run directory")
    p.add_argument("run_dir", metavar="DIR")
    p.add_argument("--data", metavar="DATA_DIR", default=None, help=DATA_HELP)
    c = sub.add_parser("calibrate", help="fit parameters of a scene file to measured sensor traces",
                       description="Fit continuous parameters (h_over_dx, marker_scale, relaxation_time, sound_speed, "
                       "effects.NAME.PARAM) of a scene file to sensor data by gradients through the run (optax).")
    c.add_argument("scene", metavar="SCENE_FILE")
    c.add_argument("data", metavar="DATA", nargs="+", help="SENSOR=FILE (columns t, p) or a directory holding "
                   "lobovsky2014_H300/ (sensors 2 and 4)")
    c.add_argument("--fit", metavar="PATH=LO:HI", nargs="+", action="extend", default=[],
                   help="parameters and bounds (default h_over_dx=1.0:<config.h_over_dx_max> marker_scale=0.5:1.5)")
    c.add_argument("--set", dest="overrides", metavar="KEY=VALUE", nargs="+", action="extend", default=[],
                   help="override a key of the scene file (end_time sets the simulated window)")
    c.add_argument("--loss", choices=["smoothed", "shift", "impact"], default="smoothed")
    c.add_argument("--width", type=float, default=0.02, help="'smoothed' and 'shift' losses: the traces' Gaussian width (units of the scene's time scale)")
    c.add_argument("--max-shift", type=float, default=0.1, help="'shift' loss: largest time shift")
    c.add_argument("--window", metavar="SENSOR=T0:T1", nargs="+", action="extend", default=[],
                   help="'impact' loss: an impact window per sensor (units of the time scale)")
    c.add_argument("--units", choices=["si", "scaled"], default="si", help="units of SENSOR=FILE data")
    c.add_argument("--optimizer", choices=["adam", "lbfgs"], default="adam")
    c.add_argument("--lr", type=float, default=0.05, help="adam learning rate on the normalised parameters")
    c.add_argument("--iterations", type=int, default=20)
    c.add_argument("--landscape", type=int, default=0, metavar="K",
                   help="before the fit: the loss at K values across each fitted parameter's bounds, its derivative "
                   "(reverse mode, or --smoothing's) against the landscape's own slope (landscape.md; see whether the gradient can be trusted)")
    c.add_argument("--landscape-only", action="store_true", help="stop after the landscape (no fit)")
    c.add_argument("--landscape-serial", action="store_true", help="the landscape one value at a time (memory), "
                   "not one batched call")
    c.add_argument("--smoothing", type=float, default=None, metavar="S",
                   help="the derivative smoothed over S of each parameter's span (0 < S <= 0.5): the least-squares slope through "
                   "the loss at the parameters and --samples moved points, forward runs only (jisph.calibrate.Gradient)")
    c.add_argument("--samples", type=int, default=8, help="--smoothing: moved points, an even number (pairs of opposite moves)")
    c.add_argument("--out", metavar="DIR", default=None, help="output directory (default runs/calibrate-<timestamp>)")
    c.add_argument("--quiet", action="store_true")
    return ap


def _parse_fit(items, h_max):
    fit = {}
    for it in items or [f"h_over_dx=1.0:{h_max}", "marker_scale=0.5:1.5"]:
        try:
            path, rng = it.split("=", 1)
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise ValueError(f"--fit {it!r}: expected PATH=LO:HI, e.g. h_over_dx=1.1:1.6") from None
        if path in fit:
            raise ValueError(f"--fit {it!r}: {path} is given twice")
        fit[path] = (lo, hi)
    return fit


def cmd_calibrate(a):
    import json
    import os

    import numpy as np
    import optax

    from . import calibrate as cal
    from .scenefile import build, dump_toml, load_scene_file
    from .validate import check_out_dir

    err = sys.stderr
    say = (lambda *m: None) if a.quiet else (lambda *m: print(*m, file=err, flush=True))
    out = a.out if a.out is not None else os.path.join("runs", "calibrate-" + time.strftime("%Y%m%d-%H%M%S"))
    try:
        for opt, v, ok, rng in (("--lr", a.lr, a.lr > 0, "> 0"), ("--width", a.width, a.width > 0, "> 0"),
                                ("--max-shift", a.max_shift, a.max_shift >= 0, ">= 0"),
                                ("--iterations", a.iterations, a.iterations >= 0, ">= 0")):
            if not (ok and np.isfinite(v)):
                raise ValueError(f"{opt} must be a finite number {rng}, got {v}")
        cal.check_gradient_options(a.smoothing, a.samples, names=("--smoothing", "--samples"))
        if a.landscape != 0 and a.landscape < 3:  # the slope needs three losses
            raise ValueError(f"--landscape must be 0 (none) or at least 3 values, got {a.landscape}")
        if (a.landscape_only or a.landscape_serial) and not a.landscape:
            raise ValueError("--landscape-only and --landscape-serial go with --landscape K")
        check_out_dir(out)
        spec = load_scene_file(a.scene, a.overrides)
        fit = _parse_fit(a.fit, spec.config.h_over_dx_max)
        cal.check_gradient_options(a.smoothing, a.samples, names=("--smoothing", "--samples"), n_params=len(fit))
        solver, params = build(spec)
        data = cal.load_sensor_data(a.data, spec.scene, a.units)
        cal.check_bounds(params, fit, spec.config.h_over_dx_max)
        n_steps = max(1, int(np.ceil(spec.end_time / solver.dt - 1e-9)))
        T, _ = cal.scales(spec.scene)
        gradient = cal.Gradient(smoothing=a.smoothing, samples=a.samples)
        chunk = cal.checkpoint_chunk(n_steps)
        if a.width * T > spec.end_time or a.max_shift * T > spec.end_time:  # --width 1e9 tried to allocate 3 TiB
            raise ValueError(f"--width {a.width:g} and --max-shift {a.max_shift:g} (units of the time scale, "
                             f"{T:.4g} s) must be shorter than the run, end_time / T = {spec.end_time / T:.4g}")
        opts = {}
        if a.loss in ("smoothed", "shift"):
            opts["width"] = a.width
        if a.loss == "shift":
            opts["max_shift"] = a.max_shift
        if a.window and a.loss != "impact":
            raise ValueError(f"--window is for --loss impact; the {a.loss!r} loss uses the whole run")
        if a.loss == "impact":
            wins = {}
            for w in a.window:
                try:
                    name, rng = w.split("=", 1)
                    t0, t1 = (float(v) for v in rng.split(":"))
                except ValueError:
                    raise ValueError(f"--window {w!r}: expected SENSOR=T0:T1") from None
                if not (np.isfinite(t0) and np.isfinite(t1) and t0 < t1):
                    raise ValueError(f"--window {w!r}: T0 < T1, both finite (units of the time scale)")
                if name not in data:
                    raise ValueError(f"--window {w!r}: no data for sensor {name!r}; the data have {', '.join(data)}")
                wins.setdefault(name, []).append((t0, t1))
            if not wins:
                raise ValueError("--loss impact needs --window SENSOR=T0:T1 (one per impact)")
            opts["windows"] = wins
        loss = cal.sensor_loss(solver, data, n_steps, a.loss, **opts)
    except (ValueError, OSError) as e:  # OSError: a data folder without the Lobovsky traces
        print(f"jisph calibrate: error: {e}", file=err)
        return 2
    os.makedirs(out, exist_ok=True)
    opt = optax.lbfgs() if a.optimizer == "lbfgs" else optax.adam(a.lr)
    say(f"jisph calibrate: {spec.source}: {n_steps} steps (dt {solver.dt:.4g} s, checkpoint chunks of {chunk}), "
        f"{'the landscape of' if a.landscape_only else 'fitting'} {', '.join(f'{k} in [{lo:g}, {hi:g}]' for k, (lo, hi) in fit.items())} to {', '.join(data)} "
        f"({a.loss} loss; {cal.describe(gradient)})")
    if a.landscape:
        cal.landscapes(solver, params, loss, fit, a.landscape, n_steps, chunk=chunk, batch=not a.landscape_serial,
                       path=os.path.join(out, "landscape.md"), report=lambda text, land: say(text), gradient=gradient)
        if a.landscape_only:
            say(f"jisph calibrate: landscape written to {out}/landscape.md; no fit (--landscape-only)")
            print(out)
            return 0
    t0 = time.perf_counter()

    def progress(k, val, prm, grad):
        say(f"  iteration {k:3d}  loss {val:.5g}  " + "  ".join(f"{n} {v:.5g} (d/d {grad[n]:+.3g})" for n, v in prm.items())
            + f"  [{time.perf_counter() - t0:.0f} s]")

    res = cal.calibrate(solver, params, loss, fit, n_steps, opt, a.iterations, chunk=chunk, progress=progress,
                        gradient=gradient)
    if not res.loss:
        print(f"jisph calibrate: {res.status}; nothing evaluated, nothing written", file=err)
        return 130 if res.status.startswith("interrupted") else 1
    res.to_csv(os.path.join(out, "history.csv"))
    best_loss, best = res.best()
    fitted = dict(spec.data)
    best = {k: float(f"{v:.7g}") for k, v in best.items()}  # float32 values without their noise digits
    fitted["params"] = dict(fitted.get("params", {}), **{k: v for k, v in best.items() if "." not in k})
    for k, v in best.items():  # effect parameters
        if k.startswith("effects."):
            _, eff, name = k.split(".")
            fitted.setdefault("effects", {}).setdefault(eff, {})
            if isinstance(fitted["effects"][eff], dict):
                fitted["effects"][eff][name] = v
    with open(os.path.join(out, "fitted.toml"), "w") as f:
        f.write(f"# fitted by jisph calibrate from {spec.source}: loss {res.loss[0]:.5g} -> {best_loss:.5g}\n")
        f.write(dump_toml(fitted))
    summary = dict(source=spec.source, data=a.data, fit={k: list(v) for k, v in fit.items()}, loss_kind=a.loss,
                   optimizer=a.optimizer, iterations=len(res.loss), status=res.status, loss_before=res.loss[0],
                   loss_best=best_loss, params_before=res.params[0], params_best=best, n_steps=n_steps,
                   wall_time_s=float(sum(res.wall_time)))
    with open(os.path.join(out, "calibration.json"), "w") as f:
        json.dump(summary, f, indent=1)
    try:
        from .plotting import plot_calibration

        before = params
        after = params
        for k, v in best.items():
            after = cal.set_param(after, k, np.asarray(v, dtype=np.asarray(cal.get_param(params, k)).dtype))
        traces = {"before": cal.sensor_series(solver, before, n_steps), "after": cal.sensor_series(solver, after, n_steps)}
        plot_calibration(os.path.join(out, "before_after.png"), spec.scene, data, traces, res)
    except Exception as e:  # the fit is written; a plot failure must not lose it
        say(f"jisph calibrate: before/after plot not written: {e}")
    say(f"jisph calibrate: {res.status}; loss {res.loss[0]:.5g} -> {best_loss:.5g}; "
        + ", ".join(f"{k} {res.params[0][k]:.5g} -> {v:.5g}" for k, v in best.items()) + f"; wrote {out}")
    print(out)
    return 0 if res.status == "done" else 1


def _fmt(v):
    from .scenefile import _toml_value

    if v is inspect.Parameter.empty:
        return "(required)"
    try:
        return _toml_value(v)
    except TypeError:
        return repr(v)


def _first_line(obj):
    doc = inspect.getdoc(obj) or ""
    return doc.strip().split("\n\n")[0].replace("\n", " ")


def _range(key):
    """' in [lo, hi] unit (verified ...)' for a key of jisph.validate.RANGES, else ''."""
    from .validate import RANGES

    r = RANGES.get(key)
    if r is None:
        return ""
    return f" in {r.text()}" + (f" (verified {r.verified[0]:g}-{r.verified[1]:g})" if r.verified else "")


def cmd_scenes(out=None):
    from . import effects as fx
    from .scenefile import builder_parameters, config_fields, params_fields
    from .scenes import SCENES

    out = out or sys.stdout
    w = lambda s="": print(s, file=out)  # noqa: E731
    w("Scenes (`jisph run NAME`, or scene = \"NAME\" in a scene file; builder arguments go in [parameters]; a builder "
      "of your own: `jisph run FILE.py:FUNCTION`, README, \"Your own scene\"):")
    for name, builder in SCENES.items():
        w(f"\n  {name}  ({builder.__module__}.{builder.__name__})")
        w(f"    {_first_line(builder)}")
        for k, (_, d) in builder_parameters(builder).items():
            w(f"      {k} = {_fmt(d)}")
    w("\n[config] (jisph.Config):")
    tables = {}
    for k, v in config_fields().items():
        if isinstance(v, dict):
            tables[k] = v
        else:
            w(f"      {k} = {_fmt(v[1])}")
    for k, opts in tables.items():
        if k == "boundary":
            from .boundary import BOUNDARIES

            for b, bopts in opts.items():
                args = ", ".join(f"{o} = {_fmt(d)}" for o, (_, d) in bopts.items())
                w(f"  [config.boundary] name = \"{b}\" (marker_scale {BOUNDARIES[b].default_marker_scale:g}): "
                  f"{args or '(no options)'}")
        else:
            w(f"  [config.{k}]: " + ", ".join(f"{o} = {_fmt(d)}" for o, (_, d) in opts.items()))
    w("\n[params] (jisph.default_params; marker_scale defaults to the treatment's, above; ranges: jisph.validate.RANGES):")
    for k, (_, d) in params_fields().items():
        w(f"      {k} = {_fmt(d)}{_range(f'params.{k}')}")
    w("\n[effects.NAME] (jisph.effects.EFFECTS; effects.NAME = false removes one, true adds one):")
    from .scenefile import effect_parameters

    for k in fx.EFFECTS:
        args = ", ".join(f"{a} = {_fmt(d)}{_range(f'effects.{k}.{a}')}" for a, (_, d) in effect_parameters(k).items())
        w(f"  {k}: {args or '(no parameters)'}")
        w(f"    {_first_line(fx.EFFECTS[k])}")
    return 0


def cmd_run(a):
    from .driver import resume_run, run_spec
    from .scenefile import load_scene_file
    from .validate import check_out_dir

    err = sys.stderr
    if a.resume is not None:
        if a.scene is not None or a.overrides or a.out is not None:
            print("jisph run: error: --resume DIR takes no SCENE_OR_FILE, --set or --out (the run's scene.toml and "
                  "directory are used)", file=err)
            return 2
        return _finish_run(lambda: resume_run(a.resume, progress=not a.quiet, stream=err), a, a.resume)
    if a.scene is None:  # `jisph run --set k=v FILE`: --set took the file too
        names = [o for o in a.overrides if "=" not in o]
        if len(names) != 1:
            print("jisph run: error: give one SCENE_OR_FILE (a .toml file or a scene name)", file=err)
            return 2
        a.scene = names[0]
        a.overrides = [o for o in a.overrides if "=" in o]
    try:
        if a.out is not None:
            check_out_dir(a.out)
        spec = load_scene_file(a.scene, a.overrides)
    except ValueError as e:  # SceneFileError and the builders' own errors
        print(f"jisph run: error: {e}", file=err)
        return 2
    return _finish_run(lambda: run_spec(spec, a.out, progress=not a.quiet, stream=err), a, spec.source)


def _finish_run(go, a, source):
    from .driver import CHECKPOINT
    from .run import RunFailed

    err = sys.stderr
    t0 = time.perf_counter()
    try:
        res = go()
    except RunFailed as e:
        out_dir = getattr(e, "out_dir", None)
        print(f"\njisph run: {'interrupted' if e.interrupted else 'failed'}: {e}", file=err)
        if out_dir:
            print(f"jisph run: output up to there in {out_dir}"
                  + (f"; continue with `jisph run --resume {out_dir}`" if os.path.exists(os.path.join(out_dir, CHECKPOINT)) else ""),
                  file=err)
            print(out_dir)
        return 130 if e.interrupted else 1
    except FileNotFoundError as e:
        print(f"jisph run: error: {e}", file=err)
        return 2
    except ValueError as e:  # e.g. make_solver rejecting a combination
        print(f"jisph run: error: {source}: {e}", file=err)
        return 2
    if not a.quiet:
        m = res.metadata
        print(f"jisph run: {m['steps']} steps to t = {m['t_end']:.4g} s in {time.perf_counter() - t0:.1f} s "
              f"({m['steps_per_s']:.1f} steps/s, CG {m['mean_cg_iterations']:.1f} it/step); wrote {res.out_dir}",
              file=err)
        for wmsg in m["warnings"][:10]:
            print(f"  warning: {wmsg}", file=err)
        if len(m["warnings"]) > 10:
            print(f"  ... {len(m['warnings']) - 10} more warnings in the metadata", file=err)
    print(res.out_dir)
    return 0


def cmd_plot(a):
    from .plotting import plot_run

    try:
        written, notes = plot_run(a.run_dir, a.data)
    except (FileNotFoundError, ValueError) as e:
        print(f"jisph plot: error: {e}", file=sys.stderr)
        return 2
    for n in notes:
        print(f"jisph plot: {n}", file=sys.stderr)
    for p in written:
        print(p)
    return 0


def _show_jisph_warnings():
    """JisphWarnings as one line each, ``jisph: warning: ...`` (not Python's file:line form)."""
    import warnings

    from .validate import JisphWarning

    shown = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if issubclass(category, JisphWarning):
            print(f"jisph: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, filename, lineno, file, line)

    warnings.showwarning = show


def console():
    """The ``jisph`` command (pyproject's entry point): ``main`` with Ctrl-C anywhere (the scene build,
    the compilation) exiting 130 without a traceback. After an interrupt the process ends with
    ``os._exit``: a KeyboardInterrupt inside XLA's compilation left it in a state that crashed the
    interpreter's own exit (status 139 after the run's output was written)."""
    try:
        rc = main()
    except KeyboardInterrupt:
        print("\njisph: interrupted (Ctrl-C)", file=sys.stderr)
        rc = 130
    if rc == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    sys.exit(rc)


def main(argv=None) -> int:
    a = _parser().parse_args(argv)
    _show_jisph_warnings()
    if getattr(a, "data", None) is not None and a.command in ("run", "plot"):
        if not os.path.isdir(a.data):
            print(f"jisph {a.command}: error: --data {a.data}: no such directory", file=sys.stderr)
            return 2
        from .reference import ENV

        os.environ[ENV] = os.path.abspath(a.data)  # the scene builders (the bunny's mesh) and the plots read it
    if a.command in ("run", "calibrate"):
        from .run import enable_compilation_cache

        enable_compilation_cache()  # a repeated run loads its compiled step (JISPH_COMPILATION_CACHE=off: not)
    if a.command == "scenes":
        try:
            return cmd_scenes()
        except BrokenPipeError:  # `jisph scenes | head`: the reader left; not an error of ours
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return 0
    if a.command == "run":
        return cmd_run(a)
    if a.command == "calibrate":
        return cmd_calibrate(a)
    return cmd_plot(a)


if __name__ == "__main__":
    console()
