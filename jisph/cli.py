"""The ``jisph`` command line (a thin layer over jisph.scenefile, jisph.driver and jisph.plotting).

    jisph run SCENE_OR_FILE [--set key=value ...] [--out DIR] [--quiet]
    jisph scenes
    jisph plot DIR [--data DATA_DIR]

``run`` takes a scene file (see jisph.scenefile for the format) or a bare scene name, writes run.h5,
run.xdmf (ParaView), sensors.csv and scene.toml into DIR (default runs/<name>-<timestamp>) and prints
DIR on stdout; progress goes to stderr. Exit status: 0 done, 1 the run failed (partial output written),
2 a bad scene file, override or argument, 130 interrupted.
"""
from __future__ import annotations

import argparse
import inspect
import sys
import time

EXAMPLES = """examples:
  jisph scenes
  jisph run scenes/hydrostatic_2d.toml
  jisph run scenes/lobovsky_H300_2d.toml --set parameters.dx=0.01 --out runs/lob10
  jisph run hydrostatic --set end_time=0.5 parameters.dx=0.02 config.boundary=pseudo_neumann
  jisph plot runs/lob10
"""


def _parser():
    ap = argparse.ArgumentParser(prog="jisph", description="Differentiable incompressible SPH: run scenes, list them, "
                                 "plot runs.", epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scene file or a scene by name", description="Run a scene file (TOML, see "
                       "`python -c 'import jisph.scenefile as s; print(s.__doc__)'`) or a bare scene name.")
    r.add_argument("scene", metavar="SCENE_OR_FILE", help="a .toml scene file or a scene name (`jisph scenes`)")
    r.add_argument("--set", dest="overrides", metavar="KEY=VALUE", nargs="+", action="extend", default=[],
                   help="override a key of the file, e.g. parameters.dx=0.02 config.boundary=pseudo_neumann end_time=1")
    r.add_argument("--out", metavar="DIR", default=None, help="output directory (default runs/<name>-<timestamp>)")
    r.add_argument("--quiet", action="store_true", help="no progress or summary on stderr")
    sub.add_parser("scenes", help="list the scenes, their parameters, the Config fields and the effects")
    p = sub.add_parser("plot", help="write sensors.png and snapshots.png for a run directory")
    p.add_argument("run_dir", metavar="DIR")
    p.add_argument("--data", metavar="DATA_DIR", default=None,
                   help="directory holding lobovsky2014_H300/ (default ../shared/data)")
    return ap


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


def cmd_scenes(out=None):
    from . import effects as fx
    from .scenefile import builder_parameters, config_fields, params_fields
    from .scenes import SCENES

    out = out or sys.stdout
    w = lambda s="": print(s, file=out)  # noqa: E731
    w("Scenes (`jisph run NAME`, or scene = \"NAME\" in a scene file; builder arguments go in [parameters]):")
    for name, builder in SCENES.items():
        w(f"\n  {name}  ({builder.__module__}.{builder.__name__})")
        w(f"    {_first_line(builder)}")
        for k, (_, d) in builder_parameters(builder).items():
            w(f"      {k} = {_fmt(d)}")
    w("\n[config] (jisph.Config):")
    for k, (_, d) in config_fields().items():
        w(f"      {k} = {_fmt(d)}")
    w("\n[params] (jisph.default_params; marker_scale defaults to 1 for mvmrg, 2 for pseudo_neumann):")
    for k, (_, d) in params_fields().items():
        w(f"      {k} = {_fmt(d)}")
    w("\n[effects.NAME] (jisph.effects.EFFECTS; effects.NAME = false removes one, true adds one):")
    from .scenefile import effect_parameters

    for k in fx.EFFECTS:
        args = ", ".join(f"{a} = {_fmt(d)}" for a, (_, d) in effect_parameters(k).items())
        w(f"  {k}: {args or '(no parameters)'}")
        w(f"    {_first_line(fx.EFFECTS[k])}")
    return 0


def cmd_run(a):
    from .driver import run_spec
    from .run import RunFailed
    from .scenefile import load_scene_file

    err = sys.stderr
    try:
        spec = load_scene_file(a.scene, a.overrides)
    except ValueError as e:  # SceneFileError and the builders' own errors
        print(f"jisph run: error: {e}", file=err)
        return 2
    t0 = time.perf_counter()
    try:
        res = run_spec(spec, a.out, progress=not a.quiet, stream=err)
    except RunFailed as e:
        print(f"jisph run: failed: {e}", file=err)
        out_dir = getattr(e, "out_dir", None)
        if out_dir:
            print(f"jisph run: partial output in {out_dir}", file=err)
            print(out_dir)
        return 1
    except ValueError as e:  # e.g. make_solver rejecting a combination
        print(f"jisph run: error: {spec.source}: {e}", file=err)
        return 2
    except KeyboardInterrupt:
        print("\njisph run: interrupted (simulate keeps no partial history: nothing written but scene.toml)", file=err)
        return 130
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


def main(argv=None) -> int:
    a = _parser().parse_args(argv)
    if a.command == "scenes":
        return cmd_scenes()
    if a.command == "run":
        return cmd_run(a)
    return cmd_plot(a)


if __name__ == "__main__":
    sys.exit(main())
