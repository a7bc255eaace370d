"""Seed paper §3.3: water falling onto the Stanford bunny between two opening gates (3-D).

    python experiments/bunny.py                                   # scenes/bunny_3d.toml (dx = 20 mm, 2 s)
    python experiments/bunny.py --set parameters.dx=0.04 end_time=0.4   # quick look
    python experiments/bunny.py --out results/bunny --resume            # continue a stopped run
    python experiments/bunny.py --set parameters.at_rest=true end_time=1.0 --out results/bunny_at_rest
                                                  # start from the water at rest: the pressure check

Runs the scene file through jisph.driver (run.h5 + run.xdmf with pressure snapshots, sensors.csv),
writes the PNG snapshots (jisph plot: centre plane coloured by pressure), and checks at every
snapshot: fluid particles inside any solid (exact signed distance to the tank, the bunny mesh and
the gates at their positions), the particle count, non-finite values. At the end the pressure of the
bunny's wall particles (their marker values, on the surface) is compared with rho g (depth below the
free surface), with its spread at equal depth (the p10-p90 range of the relative error in bins of dx/2
of depth); ``at_rest`` says whether the water has
come to rest (largest speed < 0.05 m/s): without it the comparison is only a progress report.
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
from jisph.run import RunFailed
from jisph.scenefile import load_scene_file

HERE = os.path.dirname(os.path.abspath(__file__))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", nargs="?", default=os.path.join(HERE, "..", "scenes", "bunny_3d.toml"))
    ap.add_argument("--set", dest="overrides", nargs="+", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default="results/bunny")
    ap.add_argument("--resume", action="store_true",
                    help="continue the stopped run in OUT/run from its checkpoint (its own scene file and settings)")
    ap.add_argument("--check-only", action="store_true", help="do not run: check the finished run in OUT/run")
    a = ap.parse_args()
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
            driver.run_spec(spec, run_dir, progress=True, stream=sys.stderr)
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
    # that has not settled shows how far it is (at_rest says which)
    pw = last["p"][kind == 1] if kind is not None else None
    bunny_cmp = None
    if pw is not None:
        w = solver.walls
        sel = (w.body == 1) & (w.depth < 0.75 * scene.dx)
        surf = w.x[sel] + (w.depth[sel])[:, None] * w.normal[sel]
        # the free surface: the median over columns of dx x dx (x, z) of the top particle's height,
        # plus dx/2 (the physical surface lies dx/2 above the top particle centres, as the Dirichlet
        # value says); a high percentile of all heights picked the bumps of a ragged surface and
        # drops left under the lid (1 cm high, 5 % at the bunny's depth)
        cols = np.floor(x[:, [0, 2]] / scene.dx).astype(int)
        _, col = np.unique(cols, axis=0, return_inverse=True)
        tops = np.full(col.max() + 1, -np.inf)
        np.maximum.at(tops, col.ravel(), x[:, 1])
        free = float(np.median(tops)) + 0.5 * scene.dx
        depth = free - surf[:, 1]
        # dry markers (no fluid within reach of the marker: a pocket under an overhang) read exactly 0
        dry = pw[sel] == 0.0
        ok = (depth > 2 * scene.dx) & ~dry
        p_b, d_b = pw[sel][ok], depth[ok]
        rel = (p_b - scene.rho0 * 9.81 * d_b) / (scene.rho0 * 9.81 * d_b)
        # at equal depth: in bins of dx/2 of depth, the p10-p90 spread of the relative error (the
        # pressure less rho g depth of each point, over rho g depth), so that the bin's own
        # hydrostatic range does not count as disagreement
        spreads = []
        for k in np.unique(np.floor(d_b / (0.5 * scene.dx))):
            inbin = np.floor(d_b / (0.5 * scene.dx)) == k
            if inbin.sum() >= 3:
                q10, q90 = np.percentile(rel[inbin], [10, 90])
                spreads.append(float(q90 - q10))
        bunny_cmp = dict(n=int(ok.sum()), n_dry_left_out=int(np.sum((depth > 2 * scene.dx) & dry)), free_surface_y=free, median_rel_error=float(np.median(rel)),
                         p90_abs_rel_error=float(np.percentile(np.abs(rel), 90)),
                         worst_equal_depth_spread_p10_p90=float(max(spreads)) if spreads else None)
    res = dict(status=status, n_fluid=n_f, n_wall=int(len(solver.walls.x)), n_bunny_wall=int(np.sum(solver.walls.body == 1)),
               dx=scene.dx, dt=solver.dt, steps=int(round(run["snapshots"][-1]["t"] / solver.dt)), wall_time_s=wall, resumed=a.resume,
               t_end=float(run["snapshots"][-1]["t"]), inside_solid=n_inside, deepest_inside_solid_m=worst, count_conserved=all(c == n_f for c in counts),
               finite=finite, at_rest=rest, max_speed_end=float(np.max(speed)), p99_speed_end=float(np.percentile(speed, 99)),
               bunny_pressure=bunny_cmp, pngs=written, mesh_repairs=scene.info.get("mesh_repairs"))
    print(json.dumps(res, indent=1))
    with open(os.path.join(a.out, "summary_check.json" if a.check_only else "summary.json"), "w") as f:
        json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
