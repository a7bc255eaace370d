"""Calibrate h/dx and the marker distance of the 2-D Lobovský dam break (H = 300 mm) against the
experiment's sensor 2 (run 5), and report every sensor before and after.

    python experiments/calibrate_lobovsky.py                       # dx = 20 mm, to t* = 3.4, 8 adam steps
    python experiments/calibrate_lobovsky.py --fit-sensors sensor2 sensor4 --loss shift
    python experiments/calibrate_lobovsky.py --dx 0.01 --t-end 3.2 --fit-sensors sensor2 sensor4 --landscape 8 --landscape-only
    python experiments/calibrate_lobovsky.py --dx 0.01 --t-end 3.2 --fit-sensors sensor2 sensor4 --default-physics \
        --smoothing 0.15 --start 1.5 1.4 --iterations 12   # the fit through the first impact, from an off start (51 min)
    python experiments/calibrate_lobovsky.py ... --twin 1.3 1.0   # the same against the model's own traces at known values

The fit minimises one of jisph.losses (default ``impact``: centroid time and impulse of the first
impact, windows t* in [2.2, 3.4]; run-to-run scatter of the peaks makes a point-wise loss against one
run mostly a measure of that scatter). For every sensor with data (2 and 4) the first-impact arrival
t*, first peak p* and impulse (as experiments/lobovsky.py) are printed before and after, with their
errors, sensors not used in the fit included. Writes results/calibrate_lobovsky/{history.csv,
summary.json, before_after.png}.

``--landscape K`` first (before any fit) runs the loss along h/dx, marker_scale and the relaxation time
(K values each across their bounds, the others at their defaults, one batched call per parameter,
``jisph.calibrate.landscape``) and prints and plots, per value, the loss, its reverse-mode
derivative and the landscape's own central-difference slope: where they disagree, the gradient does
not describe the loss and a fit on it is not to be trusted (landscape.md, landscape.png).

Through the impact the loss is rough far below any step a fit takes, and the reverse-mode
derivative is that roughness: ``--smoothing S`` takes instead the least-squares slope through the
loss at the parameters and ``--samples`` points moved by S of each span (forward runs only,
``jisph.calibrate.Gradient``); the landscape then also gives its own trend at that scale.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import optax

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import jisph  # noqa: E402
from jisph import traces  # noqa: E402
from jisph.calibrate import (Gradient, calibrate, check_bounds, checkpoint_chunk, describe, load_sensor_data, rollout_loss,  # noqa: E402
                             sensor_loss, sensor_series, set_param)
from jisph.calibrate import landscapes as calibration_landscapes  # noqa: E402
from jisph.plotting import plot_calibration  # noqa: E402
from jisph.reference import default_data_dir  # noqa: E402
from lobovsky import RELAXATION_TIME, SHIFTING, SOUND_SPEED, THRESHOLD, WALL_FRICTION, WINDOW  # noqa: E402

IMPACT_WINDOW = (2.2, 3.4)  # t*: the first impact at sensors 2 and 4 (experiment: 2.46 and 2.77)


def features(t_star, p_star):
    return traces.first_impact(t_star, p_star, THRESHOLD, WINDOW)


def landscapes(solver, params, loss, n, bounds, k, out, batch=True, gradient=None):
    """The loss, its gradient and the landscape's slope along each parameter (see the docstring)."""
    def report(text, land):
        print(text, flush=True)
        plot_landscape(land, os.path.join(out, f"landscape_{land.name}.png"))

    calibration_landscapes(solver, params, loss, bounds, k, n, chunk=checkpoint_chunk(n),
                           batch=batch, path=os.path.join(out, "landscape.md"), report=report, gradient=gradient)


def plot_landscape(land, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
    ax[0].plot(land.values, land.loss, "o-")
    ax[0].set_xlabel(land.name)
    ax[0].set_ylabel("loss")
    ax[1].plot(land.values, land.slope, "o-", label="landscape slope (central differences)")
    ax[1].plot(land.values, land.grad, "s", label=f"{land.derivative} derivative")
    ax[1].set_xlabel(land.name)
    ax[1].set_ylabel(f"d loss / d {land.name}")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_fitted(path, a, best, loss_start, loss_best):
    """The scene file of the fitted model (scenes/lobovsky_H300_2d.toml with this run's dx, physics and
    the best parameters, to t* 7): ``jisph run`` takes it."""
    from jisph.scenefile import dump_toml, load_scene_file

    here = os.path.dirname(os.path.abspath(__file__))
    data = dict(load_scene_file(os.path.join(here, "..", "scenes", "lobovsky_H300_2d.toml")).data)
    data["parameters"] = dict(data["parameters"], dx=a.dx)
    data["config"] = dict(data.get("config", {}), h_over_dx_max=a.h_bounds[1])
    data["params"] = dict(data.get("params", {}), **{k: float(f"{v:.7g}") for k, v in best.items()})
    if a.default_physics:
        data["parameters"].update(shifting=SHIFTING, wall_friction=WALL_FRICTION)
        data["params"].update(sound_speed=SOUND_SPEED, relaxation_time=RELAXATION_TIME)
    else:  # the library's defaults, as this script's scene
        data["parameters"].pop("shifting", None)
        data["params"].pop("sound_speed", None)
    with open(path, "w") as f:
        f.write(f"# fitted by experiments/calibrate_lobovsky.py ({'twin' if a.twin else 'run 5'}, sensors {' '.join(a.fit_sensors)}, "
                f"{a.loss} loss to t* {a.t_end}): loss {loss_start:.5g} -> {loss_best:.5g}\n")
        f.write(dump_toml(data))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dx", type=float, default=0.02)
    ap.add_argument("--t-end", type=float, default=3.4, help="t* = t sqrt(g/H)")
    ap.add_argument("--fit-sensors", nargs="+", default=["sensor2"])
    ap.add_argument("--loss", choices=["impact", "smoothed", "shift"], default="impact")
    ap.add_argument("--iterations", type=int, default=8)
    ap.add_argument("--lr", type=float, default=0.08, help="adam, on parameters normalised to their bounds")
    ap.add_argument("--start", type=float, nargs=2, default=None, metavar=("H", "M"),
                    help="h/dx and marker_scale to start the fit from (default the library's 1.3 and 1.0); the loss at "
                    "the defaults is reported beside it")
    ap.add_argument("--twin", type=float, nargs=2, default=None, metavar=("H", "M"),
                    help="a twin experiment: the data are this model's own sensor traces at h/dx H and marker_scale M "
                    "(same window and loss), not the experiment's")
    ap.add_argument("--h-bounds", type=float, nargs=2, default=(1.1, 1.6))
    ap.add_argument("--marker-bounds", type=float, nargs=2, default=(0.5, 1.5))
    ap.add_argument("--landscape", type=int, default=0, metavar="K", help="K values per parameter, before the fit")
    ap.add_argument("--landscape-only", action="store_true", help="stop after the landscape")
    ap.add_argument("--landscape-params", nargs="+", default=["h_over_dx", "marker_scale", "relaxation_time"],
                    choices=["h_over_dx", "marker_scale", "relaxation_time"], help="the parameters to run it along")
    ap.add_argument("--landscape-serial", action="store_true", help="one value at a time (memory), not one batched call")
    ap.add_argument("--tau-bounds", type=float, nargs=2, default=(0.005, 0.05), help="relaxation time (s), landscape only")
    ap.add_argument("--smoothing", type=float, default=None, metavar="S",
                    help="the derivative smoothed over S of each parameter's span: least-squares slope through the loss at the "
                    "parameters and --samples moved points, forward runs only (jisph.calibrate.Gradient)")
    ap.add_argument("--samples", type=int, default=8, help="--smoothing: moved points (an even number)")
    ap.add_argument("--default-physics", action="store_true",
                    help="the physics of experiments/lobovsky.py's default command (sound speed, relaxation time, shifting, "
                    "wall friction), not the library's defaults")
    ap.add_argument("--data", default=None, help="directory holding lobovsky2014_H300/ (default ../shared/data)")
    ap.add_argument("--out", default="results/calibrate_lobovsky")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)

    physics = dict(shifting=SHIFTING, wall_friction=WALL_FRICTION) if a.default_physics else {}
    scene = jisph.scenes.lobovsky_dam_break(dim=2, dx=a.dx, water_height=0.3, **physics)
    params = jisph.default_params(scene, **(dict(sound_speed=SOUND_SPEED, relaxation_time=RELAXATION_TIME)
                                            if a.default_physics else {}))
    solver = jisph.make_solver(scene, jisph.Config(h_over_dx_max=a.h_bounds[1]), params)
    T, P = scene.info["time_scale"], scene.info["pressure_scale"]
    n = int(math.ceil(a.t_end * T / solver.dt))
    gradient = Gradient(smoothing=a.smoothing, samples=a.samples)
    data = load_sensor_data([a.data or default_data_dir()], scene)
    unknown = [s for s in a.fit_sensors if s not in data]
    if unknown:
        raise SystemExit(f"--fit-sensors {unknown}: the experiment has data for {sorted(data)} only")
    if a.twin is not None:  # the model's own traces at known parameters, sampled at its steps
        truth = set_param(set_param(params, "h_over_dx", np.float32(a.twin[0])), "marker_scale", np.float32(a.twin[1]))
        ts, ps = sensor_series(solver, truth, n)
        names = [s_.name for s_ in scene.sensors]
        data = {k: (ts, ps[:, names.index(k)]) for k in data}
    fit_data = {k: data[k] for k in a.fit_sensors}
    opts = dict(windows={k: [IMPACT_WINDOW] for k in fit_data}) if a.loss == "impact" else dict(width=0.05, t_range=(2.0, a.t_end))
    loss = sensor_loss(solver, fit_data, n, a.loss, **opts)
    fit = {"h_over_dx": tuple(a.h_bounds), "marker_scale": tuple(a.marker_bounds)}
    if a.landscape:
        along = {**fit, "relaxation_time": tuple(a.tau_bounds)}
        landscapes(solver, params, loss, n, {k: along[k] for k in a.landscape_params}, a.landscape, a.out,
                   batch=not a.landscape_serial, gradient=gradient)
        if a.landscape_only:
            return
    defaults = params
    if a.start is not None:
        params = set_param(set_param(params, "h_over_dx", np.float32(a.start[0])), "marker_scale", np.float32(a.start[1]))
        check_bounds(params, fit)
    print(f"2-D Lobovsky H = 0.3 m, dx = {a.dx} m: {scene.n_fluid} fluid + {len(solver.walls.x)} wall particles, "
          f"{n} steps to t* {a.t_end}; fitting {list(fit)} to {a.fit_sensors} ({a.loss} loss), adam lr {a.lr}", flush=True)
    t0 = time.perf_counter()
    res = calibrate(solver, params, loss, fit, n, optax.adam(a.lr), a.iterations, chunk=checkpoint_chunk(n),
                    gradient=gradient,
                    progress=lambda k, l, p, g: print(f"  {k:3d} loss {l:.4g}  " + "  ".join(
                        f"{n_} {v:.4f} (grad {g[n_]:+.3g})" for n_, v in p.items()) + f"  [{time.perf_counter() - t0:.0f} s]",
                        flush=True))
    wall = time.perf_counter() - t0
    best_loss, best = res.best()
    loss_default = float(rollout_loss(solver, loss, solver.reallocate(solver.init(defaults), defaults, extra_capacity=16), n,
                                      checkpoint_chunk(n))(defaults)[0])
    after = params
    for k, v in best.items():
        after = set_param(after, k, np.asarray(v, np.float32))
    if a.twin is not None:
        print(f"twin: truth h/dx {a.twin[0]:g}, marker_scale {a.twin[1]:g}; best h/dx {best['h_over_dx']:.4f} "
              f"({100 * (best['h_over_dx'] / a.twin[0] - 1):+.2f} %), marker_scale {best['marker_scale']:.4f} "
              f"({100 * (best['marker_scale'] / a.twin[1] - 1):+.2f} %)")
    print(f"loss at the defaults (h/dx {float(defaults.h_over_dx):g}, marker_scale {float(defaults.marker_scale):g}): {loss_default:.4g}")
    series = {"before": sensor_series(solver, params, n), "after": sensor_series(solver, after, n)}
    names = [s.name for s in scene.sensors]
    report = {}
    print(f"{res.status}: loss {res.loss[0]:.4g} -> {best_loss:.4g}; h/dx {res.params[0]['h_over_dx']:.4f} -> "
          f"{best['h_over_dx']:.4f}, marker_scale {res.params[0]['marker_scale']:.4f} -> {best['marker_scale']:.4f} "
          f"({len(res.loss)} gradient evaluations, {wall:.0f} s)")
    for j, name in enumerate(names):
        row = {}
        for label, (ts, s) in series.items():
            row[label] = features(ts / T, s[:, j] / P)
        line = f"  {name}{' (fitted)' if name in fit_data else ''}:"
        if name in data:
            te, pe = data[name][0] / T, data[name][1] / P
            row["experiment"] = features(te, pe)
            for label in ("before", "after"):
                err = [row[label][0] - row["experiment"][0], row[label][1] / row["experiment"][1] - 1,
                       row[label][2] / row["experiment"][2] - 1]
                row[label + "_error"] = err
                line += (f"  {label}: arrival {row[label][0]:.3f} ({err[0]:+.3f}), peak {row[label][1]:.2f} "
                         f"({100 * err[1]:+.0f} %), impulse {row[label][2]:.3f} ({100 * err[2]:+.0f} %)")
            line += f"  [experiment {row['experiment'][0]:.3f} / {row['experiment'][1]:.2f} / {row['experiment'][2]:.3f}]"
        else:
            line += "  (no data) " + "  ".join(f"{label}: {row[label][0]:.3f} / {row[label][1]:.2f} / {row[label][2]:.3f}"
                                             for label in ("before", "after"))
        print(line)
        report[name] = row
    res.to_csv(os.path.join(a.out, "history.csv"))
    write_fitted(os.path.join(a.out, "fitted.toml"), a, best, res.loss[0], best_loss)
    plot_calibration(os.path.join(a.out, "before_after.png"), scene, data, series, res)
    with open(os.path.join(a.out, "summary.json"), "w") as f:
        json.dump(dict(dx=a.dx, t_end_star=a.t_end, steps=n, fit_sensors=a.fit_sensors, loss=a.loss, status=res.status,
                       loss_before=res.loss[0], loss_best=best_loss, loss_default=loss_default, derivative=describe(gradient), twin=a.twin, params_before=res.params[0], params_best=best,
                       sensors=report, wall_time_s=wall), f, indent=1, default=float)
    print(f"wrote {a.out}/history.csv, summary.json, before_after.png, fitted.toml (jisph run {a.out}/fitted.toml: the full run to t* 7)")


if __name__ == "__main__":
    main()
