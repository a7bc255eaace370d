"""Hydrostatic tank (seed paper §3.1): pressure against depth for every wall treatment, on and off
the wall grid.

    python experiments/hydrostatic.py            # every case below
    python experiments/hydrostatic.py --cases 2d 2d_offset_0.3 --t-end 1.5

Cases: the grid-conforming tank; the 2-D tank 0.1, 0.3 and 0.5 dx off the wall grid; the 0.3-dx tank
with its right wall sloped at 60 and 45 degrees; 3-D, on and 0.3 dx off the grid; 3-D with a fixed
sphere (icosphere, r = 0.05 m) at mid-depth. For each case and treatment it runs the still tank until
it has settled, then prints the bottom measuring point (mean over the last 0.2 s) against rho g H (H
the physical depth), against rho g (H - dx/2) (the top particle centres) and against rho g H_v (H_v
the depth this water volume has once it fills the tank: the physical depth of the settled water;
the lattice fill leaves gaps along a slope), the floor's wall pressure, the pressure RMS error over
all fluid particles against rho g (H_v - y), the largest speed over the last 0.2 s (limit 0.01
sqrt(g H)), the bed layer's height above the floor (the lowest particles over the middle half, dx/2
on a conforming wall), whether any fluid particle is inside a solid (exact signed distance, every
output), how the fill was packed (jisph.packing), steps per second and CG iterations per step; with
the sphere, its wall pressure against rho g (depth below the settled surface). Writes
results/hydrostatic/{summary.md, summary.json, pressure_<case>.png}.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time
import tomllib

import numpy as np

import jisph
from jisph.geometry import body_clearance, inside_count
from jisph.sensors import settled_surface, wall_surface_pressure

# the wall treatments compared (a registered name, or a table with the treatment's options): the
# seed paper's pseudo-Neumann with its plain marker value shows its Fig. 7-8 deficit
TREATMENTS = {
    "mvmrg": "mvmrg",
    "pseudo_neumann": "pseudo_neumann",
    "pseudo_neumann_plain": {"name": "pseudo_neumann", "marker": "plain"},
    "generalised_wall": "generalised_wall",
}
CASES = {
    "2d": dict(dim=2),
    "2d_offset_0.1": dict(dim=2, offset=0.1),
    "2d_offset_0.3": dict(dim=2, offset=0.3),
    "2d_offset_0.5": dict(dim=2, offset=0.5),
    "2d_slope_60": dict(dim=2, offset=0.3, slope_deg=60.0),
    "2d_slope_45": dict(dim=2, offset=0.3, slope_deg=45.0),
    "3d": dict(dim=3),
    "3d_offset_0.3": dict(dim=3, offset=0.3),
    "3d_sphere": dict(dim=3, offset=0.3, sphere_radius=0.05),
}


def run_case(scene_kw, boundary, t_end, chunk=50, dx=0.01, h_max=1.6, verbose=False, config_overrides=None,
             params_overrides=None):
    scene = jisph.scenes.hydrostatic_tank(dx=dx, **scene_kw)
    config = jisph.Config().updated({"boundary": boundary, "h_over_dx_max": h_max, **(config_overrides or {})})
    params = jisph.default_params(scene, boundary=boundary, **(params_overrides or {}))
    solver = jisph.make_solver(scene, config, params)
    state = solver.init(params)
    n_steps = int(math.ceil(t_end / solver.dt / chunk)) * chunk  # whole chunks: one compilation
    # compile once, outside the timing
    run_chunk = jisph.run.make_chunk(solver.step, chunk)
    run_chunk(state, params)[0].x.block_until_ready()
    t0 = time.perf_counter()
    def progress(st, diag, elapsed):
        if verbose:
            print(f"  t = {float(st.t):.3f} s  {int(st.step)} steps  {elapsed:.0f} s", flush=True)

    if solver.config.time_step.adaptive:  # to t_end at the step the flow allows, a snapshot about every chunk
        state, hist = jisph.simulate(solver, state, params, chunk=chunk, progress=progress, until=n_steps * solver.dt,
                                     output_interval=chunk * solver.dt)
    else:
        state, hist = jisph.simulate(solver, state, params, n_steps, chunk=chunk, progress=progress)
    wall = time.perf_counter() - t0
    H = scene.info["depth"]
    H_v = scene.info["depth_volume"]
    rho_g_h = scene.rho0 * 9.81 * H
    t = hist.array("t")
    last = t >= t[-1] - 0.2
    bottom = hist.array("sensors")[:, 0]
    p_mean = float(bottom[last].mean())
    x, p = np.asarray(state.x), np.asarray(state.p)
    floor_y = scene.info["floor_y"]
    ref = scene.rho0 * 9.81 * (floor_y + H_v - x[:, 1])  # against the settled water's surface
    inside = [inside_count(body_clearance(scene.bodies, s["x"]))[0] for s in hist.snapshots]
    # the floor's wall pressure (the seed paper's Fig. 7-8): first-layer floor particles of the middle
    # half, their stored values carried to the surface point, against rho g H
    w = solver.walls
    x0, width = floor_y, scene.info["width"]  # the tank's corner is at (offset dx, offset dx)
    middle = lambda pts: np.abs(pts[:, 0] - (x0 + width / 2)) < width / 4  # noqa: E731
    if scene.dim == 3:  # and the middle half along z
        breadth = scene.info["breadth"]
        middle = lambda pts: ((np.abs(pts[:, 0] - (x0 + width / 2)) < width / 4)  # noqa: E731
                              & (np.abs(pts[:, 2] - (x0 + breadth / 2)) < breadth / 4))
    sel = (w.depth <= dx) & (np.abs(w.normal[:, 1] - 1.0) < 1e-6) & (w.x[:, 1] < floor_y) & middle(w.x) & (w.body == 0)
    # the bed layer: the fluid particles of the middle half within a spacing of the floor
    bed = middle(x) & (x[:, 1] - floor_y < dx)
    p_floor = wall_surface_pressure(np.asarray(state.p_wall)[sel], w.depth[sel], w.normal[sel], scene.rho0,
                                    scene.gravity)
    sphere = sphere_pressure(scene, solver, state, H_v) if scene.info.get("sphere_radius") else {}
    pk = solver.packing or {}
    return dict(
        scene=scene, state=state, **sphere,
        packed=bool(pk), packing_iterations=pk.get("iterations", 0), packing_s=pk.get("seconds", 0.0),
        packing_gap_dx=(pk.get("gap_start_dx"), pk.get("gap_dx")),
        packing_density_error=(pk.get("density_error_start"), pk.get("density_error")),
        bed_height_dx=float(np.mean(x[bed, 1] - floor_y)) / dx if bed.any() else float("nan"),
        n_fluid=scene.n_fluid, n_wall=len(solver.walls.x), dt=solver.dt, steps=len(t), t_end=float(t[-1]),
        bottom_mean_pa=p_mean,
        bottom_err_physical=p_mean / rho_g_h - 1.0,
        bottom_err_top_centres=p_mean / (scene.rho0 * 9.81 * (H - 0.5 * dx)) - 1.0,
        depth_volume=scene.info["depth_volume"],
        bottom_err_volume_depth=p_mean / (scene.rho0 * 9.81 * scene.info["depth_volume"]) - 1.0,
        floor_wall_err=float(np.mean(p_floor)) / rho_g_h - 1.0,
        floor_wall_err_volume_depth=float(np.mean(p_floor)) / (scene.rho0 * 9.81 * H_v) - 1.0,
        rms_err=float(np.sqrt(np.mean((p - ref) ** 2)) / rho_g_h),
        max_speed_last=float(hist.array("max_speed")[last].max()),
        speed_limit=0.01 * math.sqrt(9.81 * H),
        rho_g_h_v=scene.rho0 * 9.81 * H_v,
        particles_inside_solid=max(inside),
        steps_per_s=len(t) / wall, wall_s=wall,
        mean_cg=float(hist.array("cg_iterations").mean()),
        max_cg_residual=float(hist.array("cg_residual").max()),
    )


def sphere_pressure(scene, solver, state, depth_volume):
    """The sphere's first-layer wall pressures carried to their surface points against rho g (depth
    below the settled surface), over the wet ones: median and 90th percentile of the relative error's
    magnitude, against the water's surface where it lies (``jisph.sensors.settled_surface``) and against
    floor + H_v. The two differ by the volume the water holds at the lattice's density."""
    w = solver.walls
    sel = (w.body == 1) & (w.depth <= scene.dx)
    pw = wall_surface_pressure(np.asarray(state.p_wall)[sel], w.depth[sel], w.normal[sel], scene.rho0, scene.gravity)
    surf = w.x[sel] + w.depth[sel, None] * w.normal[sel]
    ok = pw != 0.0
    out = dict(sphere_n=int(ok.sum()), sphere_dry=int((~ok).sum()))
    y_s = settled_surface(np.asarray(state.x, float), scene.dx)
    out["surface_minus_h_v_mm"] = 1e3 * (y_s - scene.info["floor_y"] - depth_volume)
    for tag, top in (("", y_s), ("_h_v", scene.info["floor_y"] + depth_volume)):
        rel = pw[ok] / (scene.rho0 * 9.81 * (top - surf[ok, 1])) - 1.0
        out["sphere_median_err" + tag] = float(np.median(rel))
        out["sphere_p90_abs_err" + tag] = float(np.percentile(np.abs(rel), 90))
    return out


def plot(case, results, out):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # top: the profile against theory; below: its error, which the profile's scale hides (0.1 % is a
    # line's width there)
    fig, axes = plt.subplots(2, len(results), figsize=(5 * len(results), 8), sharey=True, squeeze=False)
    for k, (boundary, r) in enumerate(results.items()):
        ax, ex = axes[0, k], axes[1, k]
        sc, st = r["scene"], r["state"]
        x, p = np.asarray(st.x), np.asarray(st.p)
        depth = sc.info["floor_y"] + sc.info["depth_volume"] - x[:, 1]
        ax.plot(p / 1000, depth, ".", ms=2, alpha=0.5, label="particles")
        d = np.linspace(0, sc.info["depth_volume"], 10)
        ax.plot(sc.rho0 * 9.81 * d / 1000, d, "k-", lw=1, label=r"$\rho g (H_v - y)$")
        ax.set_title(f"{case}: {boundary}\nbottom {100 * r['bottom_err_physical']:+.2f} %, RMS {100 * r['rms_err']:.2f} %")
        ax.set_xlabel("pressure (kPa)")
        ax.legend(loc="lower left")
        ref = sc.rho0 * 9.81 * sc.info["depth_volume"]
        ex.plot(100 * (p - sc.rho0 * 9.81 * depth) / ref, depth, ".", ms=2, alpha=0.5)
        ex.axvline(0.0, color="k", lw=0.8)
        ex.set_xlabel(r"$(p - \rho g (H_v - y)) / \rho g H_v$ (%)")
    for row in axes:
        row[0].set_ylabel(r"depth below the settled surface $H_v - y$ (m)")
    axes[0, 0].invert_yaxis()
    fig.tight_layout()
    fig.savefig(os.path.join(out, f"pressure_{case}.png"), dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--boundaries", nargs="*", default=list(TREATMENTS), choices=list(TREATMENTS))
    ap.add_argument("--t-end", type=float, default=None, help="simulated time (s), >= 1 s to settle; default 1.2 (2-D), 1.0 (3-D)")
    ap.add_argument("--dx", type=float, default=0.01)
    ap.add_argument("--width", type=float, default=None, help="tank length along x (m); default 0.4 (2-D), 0.2 (3-D)")
    ap.add_argument("--breadth", type=float, default=0.2, help="tank breadth along z in 3-D (m)")
    ap.add_argument("--h-max", type=float, default=None,
                    help="Config.h_over_dx_max (neighbour cutoff); default 1.6 (2-D), 1.4 (3-D)")
    ap.add_argument("--nu", type=float, default=1e-6, help="kinematic viscosity (m^2/s); water 1e-6")
    ap.add_argument("--config", nargs="*", default=[], metavar="KEY=VALUE",
                    help="jisph.Config fields and dotted options, e.g. time_step.adaptive=true (values read as TOML)")
    ap.add_argument("--verbose", action="store_true", help="print progress after every chunk")
    ap.add_argument("--out", default="results/hydrostatic")
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    rows = []
    for case in a.cases:
        results = {}
        for b in a.boundaries:
            three = CASES[case]["dim"] == 3
            kw = dict(CASES[case], width=a.width or (0.2 if three else 0.4), nu=a.nu)
            if three:
                kw["breadth"] = a.breadth
            h_max = a.h_max or (1.4 if three else 1.6)
            t_end = a.t_end or (1.0 if three else 1.5)
            r = run_case(kw, TREATMENTS[b], t_end, dx=a.dx, h_max=h_max, verbose=a.verbose,
                         config_overrides={k: tomllib.loads(f"v = {v}")["v"] for k, v in (kv.split("=", 1) for kv in a.config)})
            results[b] = r
            row = {k: v for k, v in r.items() if k not in ("scene", "state")}
            row.update(case=case, boundary=b)
            rows.append(row)
            print(f"{case:16s} {b:20s} bottom {100 * r['bottom_err_physical']:+7.3f} % (vs top centres "
                  f"{100 * r['bottom_err_top_centres']:+7.3f} %, vs the depth of this water volume "
                  f"{r['depth_volume']:.4f} m {100 * r['bottom_err_volume_depth']:+7.3f} %)  floor wall {100 * r['floor_wall_err']:+7.3f} %  "
                  f"RMS {100 * r['rms_err']:6.3f} %  bed {r['bed_height_dx']:.3f} dx  "
                  + (f"packed in {r['packing_iterations']} it ({r['packing_s']:.0f} s, gap {r['packing_gap_dx'][0]:.2f} -> "
                     f"{r['packing_gap_dx'][1]:.2f} dx)  " if r['packed'] else "")
                  + (f"sphere median {100 * r['sphere_median_err']:+.2f} % p90 {100 * r['sphere_p90_abs_err']:.2f} % "
                     f"(against floor + H_v {100 * r['sphere_median_err_h_v']:+.2f} / {100 * r['sphere_p90_abs_err_h_v']:.2f} %; "
                     f"surface {r['surface_minus_h_v_mm']:+.2f} mm from it; {r['sphere_n']} wet, {r['sphere_dry']} dry)  "
                     if "sphere_n" in r else "")
                  + f"max|u| {r['max_speed_last']:.4f} m/s (limit {r['speed_limit']:.4f})  inside {r['particles_inside_solid']}  "
                  f"{r['steps_per_s']:6.1f} steps/s  CG {r['mean_cg']:5.1f} it/step  "
                  f"N {r['n_fluid']}+{r['n_wall']}", flush=True)
        plot(case, results, a.out)
    with open(os.path.join(a.out, "summary.json"), "w") as f:
        json.dump(rows, f, indent=1)
    with open(os.path.join(a.out, "summary.md"), "w") as f:
        f.write("| case | treatment | bottom (H) | bottom (H_v) | floor wall (H_v) | RMS (H_v) | largest speed (m/s) | "
                "bed (dx) | packed | sphere median / p90 (settled surface) | inside solid | steps/s | CG it/step |\n")
        f.write("|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
        for r in rows:
            sph = (f"{100 * r['sphere_median_err']:+.2f} / {100 * r['sphere_p90_abs_err']:.2f} % (floor + H_v: "
                   f"{100 * r['sphere_median_err_h_v']:+.2f} / {100 * r['sphere_p90_abs_err_h_v']:.2f} %)" if "sphere_n" in r else "")
            f.write(f"| {r['case']} | {r['boundary']} | {100 * r['bottom_err_physical']:+.3f} % | "
                    f"{100 * r['bottom_err_volume_depth']:+.3f} % | {100 * r['floor_wall_err_volume_depth']:+.3f} % | "
                    f"{100 * r['rms_err']:.3f} % | {r['max_speed_last']:.4f} | {r['bed_height_dx']:.3f} | "
                    f"{'yes' if r['packed'] else 'no'} | {sph} | {r['particles_inside_solid']} | {r['steps_per_s']:.1f} | {r['mean_cg']:.1f} |\n")
    print(f"wrote {a.out}/summary.md")


if __name__ == "__main__":
    main()
