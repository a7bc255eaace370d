"""Seed paper §3.3: water falling onto the Stanford bunny between two opening gates (3-D).

    python experiments/bunny.py                                   # scenes/bunny_3d.toml (dx = 20 mm, 2 s)
    python experiments/bunny.py --set end_time=0.1 --out /tmp/bunny     # quick look (dx 20 mm is the coarsest the bunny allows)
    python experiments/bunny.py --out results/bunny --resume            # continue a stopped run
    python experiments/bunny.py --set parameters.at_rest=true end_time=1.0 --out results/bunny_at_rest
                                                  # start from the water at rest: the pressure check

Runs the scene file through jisph.driver (run.h5 + run.xdmf with pressure snapshots, sensors.csv),
writes the PNG snapshots (jisph plot: centre plane coloured by pressure), and checks at every
snapshot: fluid particles inside any solid (exact signed distance to the tank, the bunny mesh and
the gates at their positions), the particle count, non-finite values. At the end the pressure on the
bunny's surface (its first-layer wall particles' values carried from the wall particle to its surface
point, jisph.sensors.wall_surface_pressure) is compared with rho g (depth below the free surface),
with its spread at equal depth (the p10-p90 range of the relative error in bins of dx/2 of depth),
at the last snapshot and on the mean pressure of the snapshots of the last second (``--average``); ``at_rest`` says whether the water has come to rest (largest speed < 0.05 m/s):
without it the comparison is only a progress report. The kinetic and mechanical energy of every
snapshot go into the summary file.
Writes results/bunny/summary.json beside the run directory (--check-only: summary_check.json).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from jisph import driver, io
from jisph.geometry import body_clearance, inside_count
from jisph.plotting import plot_run
from jisph.run import RunFailed, enable_compilation_cache
from jisph.scenefile import load_scene_file
from jisph.sensors import settled_surface, wall_surface_pressure

HERE = os.path.dirname(os.path.abspath(__file__))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", nargs="?", default=os.path.join(HERE, "..", "scenes", "bunny_3d.toml"))
    ap.add_argument("--set", dest="overrides", nargs="+", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default="results/bunny")
    ap.add_argument("--resume", action="store_true",
                    help="continue the stopped run in OUT/run from its checkpoint (its own scene file and settings)")
    ap.add_argument("--check-only", action="store_true", help="do not run: check the finished run in OUT/run")
    ap.add_argument("--average", type=float, default=1.0,
                    help="seconds before the last snapshot over which the bunny's mean pressure is compared too")
    a = ap.parse_args()
    enable_compilation_cache()  # a repeated run loads its compiled step (JISPH_COMPILATION_CACHE=off: not)
    run_dir = os.path.join(a.out, "run")
    saved = a.resume or a.check_only
    spec = load_scene_file(os.path.join(run_dir, "scene.toml") if saved else a.scene, [] if saved else a.overrides)
    t0 = time.perf_counter()
    status = "done"
    try:
        if a.check_only:
            status = "checked only"
        elif a.resume:
            driver.resume_run(run_dir, progress=True, stream=sys.stderr)
        else:
            driver.run_spec(spec, run_dir, progress=True, stream=sys.stderr, overwrite=True)
    except RunFailed as e:
        status = f"failed: {e}"
        print(f"RUN FAILED: {e}", flush=True)
    wall = time.perf_counter() - t0
    run = io.read_run(run_dir)
    from jisph.scenefile import build

    solver, _ = build(spec)
    scene = spec.scene
    n_f = scene.n_fluid
    worst, n_inside, counts, finite = 0.0, 0, [], True
    for snap in run["snapshots"]:
        x = snap["x"][snap["kind"] == 0] if "kind" in snap else snap["x"][:n_f]
        counts.append(len(x))
        finite &= bool(np.all(np.isfinite(x)))
        k, deep = inside_count(body_clearance(scene.bodies, x, snap["t"]))
        n_inside, worst = max(n_inside, k), max(worst, deep)
    written, _ = plot_run(run_dir)
    last = run["snapshots"][-1]
    kind = last.get("kind")
    u = last["u"][kind == 0] if kind is not None else last["u"][:n_f]
    x = last["x"][kind == 0] if kind is not None else last["x"][:n_f]
    speed = np.linalg.norm(u, axis=1)
    rest = float(np.max(speed)) < 0.05
    # the bunny's wall pressure (marker values, on the surface) against rho g (depth below the free
    # surface), and its spread at equal depth (bins of dx/2); computed at rest or not, so that a run
    # that has not settled shows how far it is (at_rest says which). Once at the last snapshot, and
    # once on the mean over the snapshots of the last ``--average`` seconds (the pressure of settling
    # water, with the free surface's mean height)
    bunny_cmp = bunny_cmp_mean = bunny_cmp_stored = None
    if kind is not None:
        w = solver.walls
        sel = (w.body == 1) & (w.depth < 0.75 * scene.dx)
        surf = w.x[sel] + (w.depth[sel])[:, None] * w.normal[sel]
        bunny_cmp = compare_hydrostatic(*bunny_pressure(last, sel, scene, w), surf, scene)
        # the value stored at the wall particles, against rho g depth at the surface point (the
        # reading before it was carried to the surface: off by rho g (d n_y) where the surface is not vertical)
        bunny_cmp_stored = compare_hydrostatic(*bunny_pressure(last, sel, scene), surf, scene)
        # (not the initial snapshot: its wall pressures are not computed yet)
        window = [s for s in run["snapshots"] if s["t"] >= last["t"] - a.average - 1e-9 and s["t"] > 0]
        got = [bunny_pressure(s, sel, scene, w) for s in window]
        p_mean = np.mean([g[0] for g in got], axis=0)
        dry_any = np.any([g[0] == 0.0 for g in got], axis=0)
        p_mean[dry_any] = 0.0  # left out, as a dry marker
        bunny_cmp_mean = compare_hydrostatic(p_mean, float(np.mean([g[1] for g in got])), surf, scene)
        bunny_cmp_mean.update(snapshots=len(window), t_from=float(window[0]["t"]), t_to=float(last["t"]))
    energy = []
    for snap in run["snapshots"]:
        m = snap["kind"] == 0 if "kind" in snap else np.arange(len(snap["x"])) < n_f
        mass = scene.rho0 * scene.dx**scene.dim
        ke = 0.5 * mass * float(np.sum(snap["u"][m] ** 2))
        energy.append(dict(t=float(snap["t"]), kinetic_J=ke, mechanical_J=ke + mass * 9.81 * float(np.sum(snap["x"][m][:, 1])),
                           p99_speed=float(np.percentile(np.linalg.norm(snap["u"][m], axis=1), 99))))
    res = dict(status=status, n_fluid=n_f, n_wall=int(len(solver.walls.x)), n_bunny_wall=int(np.sum(solver.walls.body == 1)),
               dx=scene.dx, dt=solver.dt, steps=int(round(run["snapshots"][-1]["t"] / solver.dt)), wall_time_s=wall, resumed=a.resume,
               t_end=float(run["snapshots"][-1]["t"]), inside_solid=n_inside, deepest_inside_solid_m=worst, count_conserved=all(c == n_f for c in counts),
               finite=finite, at_rest=rest, max_speed_end=float(np.max(speed)), p99_speed_end=float(np.percentile(speed, 99)),
               bunny_pressure=bunny_cmp, bunny_pressure_mean=bunny_cmp_mean,
               bunny_pressure_stored_wall_value=bunny_cmp_stored, pngs=written, mesh_repairs=scene.info.get("mesh_repairs"))
    print(json.dumps(res, indent=1))
    res["energy"] = energy  # in the file only
    with open(os.path.join(a.out, "summary_check.json" if a.check_only else "summary.json"), "w") as f:
        json.dump(res, f, indent=1)


def bunny_pressure(snap, sel, scene, walls=None):
    """The pressures on the surface of the wall particles ``sel`` at a snapshot (0 = dry) and the
    free surface's height. The snapshot's wall pressure is the marker value carried to the wall
    particle, inside the bunny (up to 0.75 dx); with ``walls`` (the solver's) it is carried back to
    the particle's surface point (jisph.sensors.wall_surface_pressure; the bunny is at rest, so
    g - a_w = g), without them it is returned as stored. The free surface: jisph.sensors.settled_surface
    (a high percentile of all heights picked drops left under the lid: 1 cm high, 5 % at the bunny's
    depth)."""
    pw = snap["p"][snap["kind"] == 1][sel]
    if walls is not None:
        pw = wall_surface_pressure(pw, walls.depth[sel], walls.normal[sel], scene.rho0, scene.gravity)
    return pw, settled_surface(snap["x"][snap["kind"] == 0], scene.dx)


def compare_hydrostatic(pw, free, surf, scene):
    """Marker pressures ``pw`` at surface points ``surf`` against rho0 g (free - y), for the wet
    markers deeper than 2 dx (dry ones, in a pocket under an overhang, read exactly 0 and are left
    out): the median relative error, its 90th percentile in magnitude, and at equal depth (bins of
    dx/2) the largest p10-p90 spread of the relative error (so that a bin's own hydrostatic range
    does not count as disagreement)."""
    depth = free - surf[:, 1]
    dry = pw == 0.0
    ok = (depth > 2 * scene.dx) & ~dry
    p_b, d_b = pw[ok], depth[ok]
    if not ok.any():
        return dict(n=0, free_surface_y=free)
    rel = (p_b - scene.rho0 * 9.81 * d_b) / (scene.rho0 * 9.81 * d_b)
    spreads = []
    for k in np.unique(np.floor(d_b / (0.5 * scene.dx))):
        inbin = np.floor(d_b / (0.5 * scene.dx)) == k
        if inbin.sum() >= 3:
            q10, q90 = np.percentile(rel[inbin], [10, 90])
            spreads.append(float(q90 - q10))
    return dict(n=int(ok.sum()), n_dry_left_out=int(np.sum((depth > 2 * scene.dx) & dry)), free_surface_y=free,
                median_rel_error=float(np.median(rel)), p90_abs_rel_error=float(np.percentile(np.abs(rel), 90)),
                worst_equal_depth_spread_p10_p90=float(max(spreads)) if spreads else None)


if __name__ == "__main__":
    main()
