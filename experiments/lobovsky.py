"""Lobovský et al. (2014) dam break with the gate lifted at 4.53 m/s, against the experiment.

    python experiments/lobovsky.py                      # 2-D, H = 300 mm, dx = 5 mm, to t* = 7
    python experiments/lobovsky.py --dx 0.01 --t-end 4  # quicker
    python experiments/lobovsky.py --fast               # twice the time step, one pressure solve per step
    python experiments/lobovsky.py --realisations 3     # three starts: each metric's mean, std and range
    python experiments/lobovsky.py --params relaxation_time=0.01 --scene shifting=0.1 wall_friction=false
                                 # the former defaults: S2 level +21 %, in band 22 %, noise 0.07 p*
    python experiments/lobovsky.py --gate-speed none --params relaxation_time=0.01 --scene turbulence=0.09 shifting=0.15 wall_friction=false
                                 # gate removed, SPS turbulence: sensor 2 in the band 52 % (docs/results.md)
    python experiments/lobovsky.py --paper3d --dx 0.02 --params sound_speed=inf relaxation_time=0.01 --scene shifting=0.05 wall_friction=false
                                 # seed paper §3.2: 3-D, H = 600 mm, as docs/results.md measured it

2-D H = 300 mm: prints for each sensor the first-impact arrival t*, first peak p* and impulse
(integral of p* dt* over 0.5 after arrival), with the errors against run 5 of the experiment
(sensors 2 and 4), and the fraction of t* in [2.4, 7] where sensor 2 (smoothed over 0.02 t*) lies in the
experimental 2.5-97.5 % band; for each sensor the noise (RMS of the raw trace minus its 0.05-t* moving
average over t* 3-5.5) and the level (mean over t* 3-5.5), against run 5 where it has the sensor. Also: NaN, particles inside the tank walls, particle count, wall time.
Writes results/lobovsky/{summary.json, traces.npz (raw p* of every sensor, every step), sensors.png, snapshot.png}.

The flow is chaotic after the first impact: a change at round-off level moves sensor 4's arrival by
0.1 t* and the band fraction by several points (docs/results.md). ``--realisations K`` runs K starts
(the first unperturbed, the others with each initial position moved by up to JITTER dx) into
OUT/realisation_k/ and writes each metric's mean, standard deviation and range to OUT/ensemble.json;
``--first-realisation N`` numbers them from seed N, so that processes run side by side (or later)
extend one ensemble: it is taken over every OUT/realisation_*/ with the same settings.

Defaults (the values tried: docs/history.md, Lobovský 2-D sensors): slightly compressible, ``Params.sound_speed`` = 60 m/s (SOUND_SPEED;
docs/method.md step 4; ``--params sound_speed=inf`` for the incompressible solver), relaxation time
0.003 s (RELAXATION_TIME; the library's default 0.01), particle shifting 0.15 (SHIFTING; the
scene's default 0.05), the log-law wall function on every wall (WALL_FRICTION; ``--scene
wall_friction=false`` turns it off) and the scene's inelastic collision (``--scene inelastic=0``).
At dx = 5 mm, three realisations: arrivals +0.103 / +0.095 t*, sensor 2 in the band 64.0 % of the
window, its level over t* 3-5.5 +4.0 %, noise 0.018-0.024 p* (docs/results.md).
"""
from __future__ import annotations

import argparse
import dataclasses
import glob
import json
import math
import os
import time
import tomllib

import numpy as np

import jisph
from jisph import traces
from jisph.geometry import body_clearance, inside_count, over_the_walls
from jisph.plotting import CMAP, lobovsky_panel
from jisph.reference import load_lobovsky

THRESHOLD = 0.1  # p* that counts as the arrival of the first impact
WINDOW = 0.5  # t* after arrival over which the first peak and impulse are taken
SMOOTH = 0.02  # t* moving-average width before comparing with the band
NOISE = (0.05, (3.0, 5.5))  # the noise metric: RMS of raw minus its 0.05-t* moving average over t* 3-5.5
LEVEL = (3.0, 5.5)  # t* over which the sensor's mean level is compared with run 5
SOUND_SPEED = 60.0  # m/s, the default Params.sound_speed (WCSPH codes use 20-40 m/s for this case)
SHIFTING = 0.15  # the default particle-shifting coefficient of the scene (D = SHIFTING h^2)
RELAXATION_TIME = 0.003  # s, the default Params.relaxation_time (the library's default: 0.01)
WALL_FRICTION = True  # the log-law wall function (jisph.effects.wall_friction) as the bed friction
JITTER = 1e-4  # --realisations: initial positions moved by up to this many dx (0.5 um at 5 mm)
FAST = {"cfl": 0.4, "boundary.lagged": True, "boundary.sweeps": 0}  # --fast (docs/results.md, throughput)


def gate_speed_arg(text):
    """--gate-speed: a speed > 0 (m/s) or "none" (no gate); 0 is refused, as in the scene files (it would
    keep the gate shut)."""
    if text.strip().lower() == "none":
        return None
    v = float(text)
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f'must be a speed > 0 (m/s) or "none" (no gate), got {text}')
    return v


def run(dim, dx, H, t_end_star, gate_speed, out, snapshot_star, verbose=True, config_overrides=None,
        params_overrides=None, scene_overrides=None, seed=0):
    scene = jisph.scenes.lobovsky_dam_break(dim=dim, dx=dx, water_height=H, gate_speed=gate_speed,
                                            **(scene_overrides or {}))
    if seed:  # another realisation: the initial positions moved by at most JITTER dx (uniform, per axis)
        rng = np.random.default_rng(seed)
        scene = dataclasses.replace(scene, fluid_x=scene.fluid_x + JITTER * dx * rng.uniform(-1, 1, scene.fluid_x.shape))
    params = jisph.default_params(scene, **(params_overrides or {}))
    config = jisph.Config().updated({"h_over_dx_max": 1.4, **(config_overrides or {})})
    solver = jisph.make_solver(scene, config, params)
    T = scene.info["time_scale"]
    chunk = 100
    n = int(math.ceil(t_end_star * T / solver.dt / chunk)) * chunk  # whole chunks: one compilation
    snap_every = max(1, int(round(0.1 * T / solver.dt / chunk)))  # a snapshot every ~0.1 t*
    print(f"{dim}-D H = {H} m dx = {dx} m: {scene.n_fluid} fluid + {len(solver.walls.x)} wall particles, "
          f"dt = {solver.dt:.3e} s, {n} steps", flush=True)

    stamps = []  # elapsed time after each chunk: the first includes the compilation

    shown = [0]  # the last whole t* with a progress line

    def progress(st, diag, el):
        stamps.append(el)
        if verbose and float(st.t) / T >= shown[0] + 1:
            shown[0] = math.floor(float(st.t) / T)
            print(f"  t* = {float(st.t) / T:.2f}  {int(st.step)} steps (dt {float(st.clock.dt):.3e} s)  {el:.0f} s  "
                  f"CG {float(np.mean(np.asarray(diag.cg_iterations))):.0f} it/step", flush=True)

    t0 = time.perf_counter()
    failed = None
    try:
        if solver.config.time_step.adaptive:  # to t_end, a snapshot every 0.1 t*
            state, hist = jisph.simulate(solver, solver.init(params), params, until=n * solver.dt, chunk=chunk,
                                         output_interval=snap_every * chunk * solver.dt, progress=progress)
        else:
            state, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=chunk,
                                         snapshot_every=snap_every, progress=progress)
    except jisph.RunFailed as e:  # report what was computed up to the last good chunk
        failed, state, hist = str(e), e.state, e.history
        print(f"RUN FAILED: {failed}", flush=True)
        np.savez(os.path.join(out, "failed_state.npz"), x=np.asarray(state.x), u=np.asarray(state.u),
                 p=np.asarray(state.p), t=float(state.t))
    wall = time.perf_counter() - t0
    # compilation: the first chunk's time less a typical chunk's
    per_chunk = float(np.median(np.diff(stamps))) if len(stamps) > 2 else 0.0
    compile_s = max(0.0, stamps[0] - per_chunk) if stamps else 0.0
    t_star = hist.array("t") / T
    p_star = hist.array("sensors") / (scene.rho0 * 9.81 * H)
    tank = scene.bodies[:1]
    counts = [inside_count(body_clearance(tank, s["x"])) for s in hist.snapshots]
    over = max(over_the_walls(tank, s["x"]) for s in hist.snapshots)  # spray thrown over a wall's top
    inside = max(k for k, _ in counts)
    deepest = max(d for _, d in counts)  # m behind the tank's wall surface
    gate_inside, gate_dragged = gate_checks(scene, hist)
    res = dict(dim=dim, dx=dx, H=H, failed=failed, t_end_reached=float(state.t) / T, n_fluid=scene.n_fluid, n_wall=len(solver.walls.x), steps=len(t_star),
               wall_s=wall, compile_s=compile_s, run_s=wall - compile_s, steps_per_s=len(t_star) / wall, finite=bool(np.all(hist.array("finite"))),
               inside_tank=inside, deepest_in_tank_mm=1000 * deepest, over_the_walls=over, inside_gate=gate_inside, dragged_by_gate=gate_dragged, count_conserved=int(state.x.shape[0]) == scene.n_fluid,
               mean_cg=float(hist.array("cg_iterations").mean()),
               median_cg=float(np.median(hist.array("cg_iterations"))), reallocations=hist.reallocations, redone_chunks=hist.redone,
               multigrid_assemblies=int(np.sum(hist.array("multigrid_assembled"))), sensors={})
    return scene, solver, state, hist, t_star, p_star, res


def gate_checks(scene, hist):
    """No particle may pass through or stick to the gate: the most fluid particles inside the moving
    gate at any snapshot (exact distance to the box at its position), and the most lifted above the
    initial water level within 2 dx of the gate while it moves up (fluid carried up with it)."""
    gate = [b for b in scene.bodies if b.name == "gate"]
    if not gate:
        return 0, 0
    body, H, dx = gate[0], scene.info["water_height"], scene.dx
    inside = dragged = 0
    for s in hist.snapshots:
        off, vel, _ = (np.asarray(a) for a in body.motion(s["t"]))
        x = s["x"] - off[None]  # in the gate's frame
        phi, _ = body.shape.distance(x)
        inside = max(inside, inside_count(phi)[0])
        if vel[1] > 0:
            dragged = max(dragged, int(np.sum((phi < 2 * dx) & (s["x"][:, 1] > H + dx))))
    return inside, dragged


def sensor_metrics(names, t_star, p_star, exp, t_hi, t_window_end=7.0):
    """Per sensor: first-impact arrival t*, first peak p*, impulse (traces.first_impact on the trace
    smoothed over SMOOTH t*) and, where the experiment has the sensor, the same from the experiment
    and the errors. For sensor 2 also the fraction of t* in [2.4, t_hi] inside the 2.5-97.5 % band,
    that fraction counting the unreached part of [2.4, t_window_end] as outside, and the trace
    distance: RMS of (jisph - experiment run), both smoothed, over t* in [2.4, t_hi]. Every sensor: the
    noise (traces.noise of the raw trace, NOISE) and the level (mean of the smoothed trace over
    LEVEL t*), with the experiment's and the level's error where it has the sensor."""
    out = {}
    for k, name in enumerate(names):
        ps = traces.smooth(t_star, p_star[:, k], SMOOTH)
        ta, pk, imp = traces.first_impact(t_star, ps, THRESHOLD, WINDOW)
        row = dict(arrival=ta, first_peak=pk, impulse=imp, noise=traces.noise(t_star, p_star[:, k], *NOISE),
                   level=traces.level(t_star, ps, LEVEL))
        if exp is not None and name in exp:
            e = exp[name]
            pe = traces.smooth(e["t"], e["p"], SMOOTH)
            ea, epk, eimp = traces.first_impact(e["t"], pe, THRESHOLD, WINDOW)
            row.update(exp_arrival=ea, exp_first_peak=epk, exp_impulse=eimp, arrival_error=ta - ea,
                       first_peak_error=pk / epk - 1, impulse_error=imp / eimp - 1,
                       exp_noise=traces.noise(e["t"], e["p"], *NOISE), exp_level=traces.level(e["t"], pe, LEVEL))
            row["level_error"] = row["level"] / row["exp_level"] - 1
            sel = (t_star >= 2.4) & (t_star <= t_hi)
            row["trace_rms"] = (float(np.sqrt(np.mean((ps[sel] - np.interp(t_star[sel], e["t"], pe)) ** 2)))
                                if np.any(sel) else float("nan"))
        if exp is not None and name == "sensor2":
            b = exp["sensor2_band"]
            row["band_fraction_2.4_7"] = traces.band_fraction(t_star, ps, b["t"], b["lo"], b["hi"], (2.4, t_hi))
            # the same, counting the part of [2.4, 7] a failed run did not reach as outside the band
            row["band_fraction_of_full_window"] = row["band_fraction_2.4_7"] * max(0.0, t_hi - 2.4) / (t_window_end - 2.4)
        out[name] = row
    return out


def parse(kvs):
    """KEY=VALUE command-line pairs as a dict, each value read as TOML."""
    return {k: tomllib.loads(f"v = {v}")["v"] for k, v in (kv.split("=", 1) for kv in kvs)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dx", type=float, default=0.005)
    ap.add_argument("--t-end", type=float, default=7.0, help="end time t* = t sqrt(g/H)")
    ap.add_argument("--gate-speed", type=gate_speed_arg, default=4.53,
                    help='m/s (> 0); "none" removes the gate at t = 0, as gate_speed = "none" in a scene file')
    ap.add_argument("--paper3d", action="store_true", help="3-D, H = 600 mm (seed paper §3.2), no experiment")
    ap.add_argument("--data", default=None, help="directory holding lobovsky2014_H300/ (default ../shared/data)")
    ap.add_argument("--out", default="results/lobovsky")
    ap.add_argument("--config", nargs="*", default=[], metavar="KEY=VALUE",
                    help="jisph.Config fields and dotted options, e.g. max_gradient_gain=3 ppe.tol=1e-4 (values read as TOML)")
    ap.add_argument("--params", nargs="*", default=[], metavar="KEY=VALUE",
                    help="jisph.default_params arguments: h_over_dx, marker_scale, relaxation_time, sound_speed "
                         "(default sound_speed=60; inf: incompressible)")
    ap.add_argument("--scene", nargs="*", default=[], metavar="KEY=VALUE",
                    help="jisph.scenes.lobovsky_dam_break arguments: nu, shifting (default 0.1), collision")
    ap.add_argument("--fast", action="store_true",
                    help=f"the speed preset: Config {FAST} (twice the time step, one pressure solve per step)")
    ap.add_argument("--realisations", type=int, default=1,
                    help="run this many realisations (the first unperturbed, the others with the initial positions "
                         f"moved by up to {JITTER} dx) and print each metric's mean, std and range (ensemble.json)")
    ap.add_argument("--first-realisation", type=int, default=0,
                    help="number the realisations from this seed (extends an ensemble in the same --out: the "
                         "ensemble is taken over every realisation_*/summary.json found there)")
    a = ap.parse_args(argv)
    jisph.enable_compilation_cache()  # a repeated run loads its compiled step (JISPH_COMPILATION_CACHE=off: not)
    os.makedirs(a.out, exist_ok=True)
    dim, H = (3, 0.6) if a.paper3d else (2, 0.3)
    overrides, p_over, s_over = {**(FAST if a.fast else {}), **parse(a.config)}, {"sound_speed": SOUND_SPEED, "relaxation_time": RELAXATION_TIME, **parse(a.params)}, {"shifting": SHIFTING, "wall_friction": WALL_FRICTION, **parse(a.scene)}
    if a.realisations < 1:
        ap.error(f"--realisations must be at least 1, got {a.realisations}")
    if a.first_realisation < 0:
        ap.error(f"--first-realisation must be >= 0, got {a.first_realisation}")
    if a.realisations == 1 and a.first_realisation == 0:
        one_run(a, dim, H, overrides, p_over, s_over, a.out, seed=0)
        return
    for seed in range(a.first_realisation, a.first_realisation + a.realisations):
        out = os.path.join(a.out, f"realisation_{seed}")
        os.makedirs(out, exist_ok=True)
        print(f"--- realisation {seed}" + (" (the unperturbed start)" if seed == 0 else
                                          f" (initial positions moved by up to {JITTER} dx, seed {seed})"), flush=True)
        one_run(a, dim, H, overrides, p_over, s_over, out, seed=seed)
    ensemble(a.out)


ENSEMBLE_KEYS = (("sensor2", "arrival_error"), ("sensor2", "first_peak_error"), ("sensor2", "impulse_error"),
                 ("sensor2", "band_fraction_2.4_7"), ("sensor2", "trace_rms"), ("sensor4", "arrival_error"),
                 ("sensor4", "first_peak_error"), ("sensor2", "level_error"), ("sensor4", "level_error"),
                 ("sensor1", "noise"), ("sensor2", "noise"), ("sensor3", "noise"), ("sensor4", "noise"))


def ensemble(out):
    """Mean, standard deviation and range over the realisations found in ``out`` (realisation_*/
    summary.json) of each sensor metric (the case is chaotic after the first impact: one realisation
    is one sample). Runs with other settings must not share ``out``: their config is checked."""
    paths = sorted(glob.glob(os.path.join(out, "realisation_*", "summary.json")),
                   key=lambda q: int(q.split("realisation_")[-1].split(os.sep)[0]))
    rows = [json.load(open(q)) for q in paths]
    settings = {json.dumps([r.get("config"), r.get("params"), r.get("scene"), r.get("dx")], sort_keys=True) for r in rows}
    if len(settings) > 1:
        raise SystemExit(f"{out}: the realisations there were run with different settings; use another --out")
    table = {}
    print(f"over {len(rows)} realisations, seeds {[r.get('seed') for r in rows]} (mean, std, min, max):")
    for sensor, key in ENSEMBLE_KEYS:
        v = np.array([r["sensors"].get(sensor, {}).get(key, np.nan) for r in rows], float)
        table[f"{sensor}.{key}"] = dict(values=v.tolist(), mean=float(np.mean(v)), std=float(np.std(v, ddof=1)),
                                        min=float(np.min(v)), max=float(np.max(v)))
        t = table[f"{sensor}.{key}"]
        print(f"  {sensor} {key}: {t['mean']:+.3f} +- {t['std']:.3f}  [{t['min']:+.3f}, {t['max']:+.3f}]")
    with open(os.path.join(out, "ensemble.json"), "w") as f:
        json.dump(dict(realisations=len(rows), seeds=[r.get("seed") for r in rows], jitter_dx=JITTER, metrics=table,
                       wall_s=[r["wall_s"] for r in rows]), f, indent=1)
    print(f"wrote {out}/ensemble.json")


def one_run(a, dim, H, overrides, p_over, s_over, out, seed):
    gate = a.gate_speed
    scene, solver, state, hist, t_star, p_star, res = run(dim, a.dx, H, a.t_end, gate, out, 1.87,
                                                          config_overrides=overrides, params_overrides=p_over,
                                                          scene_overrides=s_over, seed=seed)
    res["config"], res["params"], res["scene"], res["seed"] = overrides, p_over, s_over, seed
    names = [s.name for s in scene.sensors]
    exp = None if a.paper3d else load_lobovsky(a.data)
    res["sensors"] = sensor_metrics(names, t_star, p_star, exp, min(7.0, a.t_end, res["t_end_reached"]), min(7.0, a.t_end))
    for name, row in res["sensors"].items():
        print(f"{name}: arrival t* {row['arrival']:.3f}  first peak p* {row['first_peak']:.3f}  impulse {row['impulse']:.4f}" +
              (f"   experiment {row['exp_arrival']:.3f} / {row['exp_first_peak']:.3f} / {row['exp_impulse']:.4f}"
               f"   errors {row['arrival_error']:+.3f} t*, {100 * row['first_peak_error']:+.0f} %, {100 * row['impulse_error']:+.0f} %"
               if "exp_arrival" in row else "") +
              (f"   in band {100 * row['band_fraction_2.4_7']:.0f} % of t* in [2.4, 7], trace RMS {row['trace_rms']:.3f} p*"
               if "band_fraction_2.4_7" in row else ""))
        print(f"    noise {row['noise']:.4f} p*" + (f" (experiment {row['exp_noise']:.4f})" if "exp_noise" in row else "") +
              f", level over t* {LEVEL[0]}-{LEVEL[1]} {row['level']:.3f} p*" +
              (f" (experiment {row['exp_level']:.3f}, {100 * row['level_error']:+.0f} %)" if "level_error" in row else ""))
    if res["failed"]:
        print(f"run failed at t* {res['t_end_reached']:.2f}; sensor-2 band fraction over the whole window "
              f"{100 * res['sensors'].get('sensor2', {}).get('band_fraction_of_full_window', float('nan')):.0f} %")
    print(f"finite {res['finite']}, particles inside the tank walls {res['inside_tank']} (deepest {res['deepest_in_tank_mm']:.2f} mm), thrown over the walls' top {res['over_the_walls']}, inside the gate "
          f"{res['inside_gate']}, carried up by the gate {res['dragged_by_gate']}, count conserved "
          f"{res['count_conserved']}, wall time {res['wall_s']:.0f} s ({res['steps_per_s']:.1f} steps/s), "
          f"CG {res['mean_cg']:.1f} mean / {res['median_cg']:.0f} median it/step, multigrid assemblies "
          f"{res['multigrid_assemblies']} of {res['steps']} steps, neighbour-list re-allocations {res['reallocations']}")
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(res, f, indent=1)
    # the raw traces (every step), for the noise and any other metric computed later
    np.savez(os.path.join(out, "traces.npz"), t_star=t_star, p_star=p_star, names=np.array(names))
    plot(out, scene, hist, t_star, p_star, names, exp, solver)
    return res


def plot(out, scene, hist, t_star, p_star, names, exp, solver):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    show = [n for n in ("sensor2", "sensor4") if n in names]
    fig, axes = plt.subplots(len(show), 1, figsize=(9, 3.2 * len(show)), sharex=True)
    for ax, name in zip(np.atleast_1d(axes), show):  # the figure of `jisph plot`: band, run 5, raw + smoothed, peaks marked
        lobovsky_panel(ax, t_star, p_star[:, names.index(name)], name, exp)
        ax.legend(loc="upper left", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("t* = t sqrt(g/H)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "sensors.png"), dpi=110)
    plt.close(fig)
    T = scene.info["time_scale"]
    snaps = hist.snapshots
    fig, axes = plt.subplots(2, 2, figsize=(12, 5))
    for ax, ts in zip(axes.ravel(), (1.0, 1.87, 3.0, 6.0)):
        s = min(snaps, key=lambda sn: abs(sn["t"] / T - ts))
        x, p = s["x"], s["p"]
        if scene.dim == 3:  # the centre plane: particles within dx of z = B / 2
            keep = np.abs(x[:, 2] - 0.075) < scene.dx
            x, p = x[keep], p[keep]
        sc = ax.scatter(x[:, 0], x[:, 1], c=p / (scene.rho0 * 9.81 * scene.info["water_height"]), s=1 if scene.dim == 2 else 6,
                        cmap=CMAP, vmin=0, vmax=1.2)
        ax.set_title(f"t* = {s['t'] / T:.2f}")
        ax.set_aspect("equal")
        ax.set_xlim(0, 1.61)
        ax.set_ylim(0, 0.6)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.colorbar(sc, ax=axes.ravel().tolist(), extend="max",
                 label="p* = p / (rho g H)" + (", centre plane" if scene.dim == 3 else ""))
    fig.savefig(os.path.join(out, "snapshot.png"), dpi=100)
    plt.close(fig)
    print(f"wrote {out}/summary.json, traces.npz, sensors.png, snapshot.png")


if __name__ == "__main__":
    main()
