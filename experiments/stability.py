"""Hard cases that must stay numerically stable, one line of checks per case.

    python experiments/stability.py                 # coarse versions (~15 min on 2 cores)
    python experiments/stability.py --full          # finer and longer (10 s tanks, dx 10 mm flows; hours)
    python experiments/stability.py --cases tank2d splash

Every case is checked at each output (a snapshot every chunk): no NaN/Inf; no fluid particle inside a
solid (exact signed distance to every body at its position at that time; a tank's walls end at its
top, spray over them is counted apart as over_walls); none escaped (outside the domain by more than dx,
sideways or below; above the open top is not escape: spray falls back in);
the largest speed against 3 sqrt(2 g H); the 99th percentile of the fluid pressure against
P_LIMIT rho g H (H the water depth or column height); the run not stopped by a guard. Extra,
per case: the still tanks' drift (largest speed over the last 20 %) and bottom-pressure error; the
isolated particle's free fall against y0 - g t^2 / 2; float32 against float64 (largest pressure
difference / rho g H). Expected failures are part of the table: a time step above the limit and an h/dx
above the supported range must be rejected (they are "detected": the case passes when make_solver
refuses them).

Writes results/stability/{stability.md, stability.json}; docs/results.md holds the last table.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import time

import jax
import numpy as np

import jisph
from jisph.geometry import body_clearance, inside_count, over_the_walls

G = 9.81
P_LIMIT = 5.0  # p99 / (rho g H) allowed away from the instants of impact


def _height(scene):
    return float(scene.info.get("water_height", scene.info.get("depth")))


def inside_solids(scene, x, t):
    """(fluid particles inside any body at time t, deepest in m): bodies moved by their motion."""
    return inside_count(body_clearance(scene.bodies, x, t))


def run_case(name, scene, config, t_end, params=None, chunk=25):
    params = params or jisph.default_params(scene, boundary=config.boundary)
    solver = jisph.make_solver(scene, config, params)
    n = int(math.ceil(t_end / solver.dt / chunk)) * chunk
    t0 = time.perf_counter()
    failed = None
    try:
        state, hist = jisph.simulate(solver, solver.init(params), params, n, chunk=chunk, snapshot_every=1)
    except jisph.RunFailed as e:
        failed, state, hist = str(e), e.state, e.history
    wall = time.perf_counter() - t0
    H = _height(scene)
    lo, hi = (np.asarray(a, float) for a in scene.domain)
    worst_in, deepest, escaped, over, p99 = 0, 0.0, 0, 0, 0.0
    for sn in hist.snapshots:
        k, d = inside_solids(scene, sn["x"], sn["t"])
        worst_in, deepest = max(worst_in, k), max(deepest, d)
        out = (sn["x"] < lo - scene.dx) | (sn["x"] > hi + scene.dx)
        out[:, 1] = sn["x"][:, 1] < lo[1] - scene.dx  # the top is open: spray above it falls back in
        escaped = max(escaped, int(np.sum(np.any(out, axis=1))))
        over = max(over, over_the_walls(scene.bodies, sn["x"]))  # reported, not a failure
        p99 = max(p99, float(np.percentile(sn["p"], 99)) / (scene.rho0 * G * H))
    speeds = hist.array("max_speed")
    u_bound = 3 * math.sqrt(2 * G * H)
    row = dict(case=name, n_fluid=scene.n_fluid, dx=scene.dx, steps=int(len(speeds)), t_reached=float(state.t),
               wall_s=wall, finite=bool(np.all(hist.array("finite"))) if len(speeds) else True,
               inside_solid=worst_in, deepest_mm=1e3 * deepest, escaped=escaped, over_walls=over,
               max_speed=float(speeds.max()) if len(speeds) else 0.0, speed_bound=u_bound, p99_over_rho_g_H=p99,
               stopped=failed)
    if len(speeds):  # when the largest speed came (a step), and where the fastest particle of a snapshot was
        row["max_speed_t"] = float(hist.array("t")[int(np.argmax(speeds))])
        fast = [(float(np.linalg.norm(sn["u"], axis=1).max()), sn) for sn in hist.snapshots]
        if fast:
            v, sn = max(fast, key=lambda f: f[0])
            i = int(np.argmax(np.linalg.norm(sn["u"], axis=1)))
            row["fastest_snapshot"] = dict(t=float(sn["t"]), speed=v, x=[round(float(c), 4) for c in sn["x"][i]])
    row["passed"] = bool(row["finite"] and worst_in == 0 and escaped == 0 and row["max_speed"] <= u_bound
                         and p99 <= P_LIMIT and failed is None)
    return row, solver, state, hist


def tank_extras(row, scene, hist):
    t = hist.array("t")
    last = t >= 0.8 * t[-1]
    H = _height(scene)
    row["drift_speed_last20pct"] = float(hist.array("max_speed")[last].max())
    row["bottom_err"] = float(hist.array("sensors")[last, 0].mean() / (scene.rho0 * G * H) - 1)
    row["passed"] = row["passed"] and row["drift_speed_last20pct"] < 0.05 * math.sqrt(G * H)


def case_tank(dim, full, config=None, params_kw=None, name=None, t_end=None):
    if dim == 2:
        sc = jisph.scenes.hydrostatic_tank(dim=2, dx=0.01 if full else 0.02)
    else:
        sc = jisph.scenes.hydrostatic_tank(dim=3, dx=0.02 if full else 0.04, width=0.2, breadth=0.2)
    config = config or jisph.Config(h_over_dx_max=1.6 if dim == 2 else 1.4)
    params = jisph.default_params(sc, **(params_kw or {}))
    row, _, _, hist = run_case(name or f"tank{dim}d", sc, config, t_end or (10.0 if full else (2.0 if dim == 2 else 1.0)),
                               params)
    tank_extras(row, sc, hist)
    return row


def case_dam_h600(full):
    # closed at the top: the run-up climbs 0.6 m and an open tank spilled it (5 escaped at 10 mm)
    sc = jisph.scenes.lobovsky_dam_break(dim=2, dx=0.01 if full else 0.02, water_height=0.6, lid=True)
    T = sc.info["time_scale"]
    row, *_ = run_case("dam_break_H600_gate", sc, jisph.Config(h_over_dx_max=1.4), 6.0 * T, chunk=50)
    row["t_star_reached"] = row["t_reached"] / T
    return row


def case_obstacle(kind, full):
    coarse = 0.01 if kind == "plate" else 0.02  # the 30 mm plate needs dx <= 11 mm (make_solver rejects thinner)
    sc = jisph.scenes.obstacle_dam_break(dx=0.5 * coarse if full else coarse, obstacle=kind)
    row, *_ = run_case(f"obstacle_{kind}", sc, jisph.Config(), 2.0, chunk=50)
    return row


def case_splash(full):
    """A still tank with one particle 0.08 m above the surface and a cluster of four 0.06 m above
    another spot: the isolated particle must fall freely (y0 - g t^2 / 2) until it nears the water,
    and the splash must stay bounded."""
    base = jisph.scenes.hydrostatic_tank(dim=2, dx=0.01 if full else 0.02)
    dx, top = base.dx, float(base.fluid_x[:, 1].max())
    drop = np.array([[0.1, top + 0.08]])
    cluster = np.array([[0.3, top + 0.06], [0.3 + dx, top + 0.06], [0.3, top + 0.06 + dx], [0.3 + dx, top + 0.06 + dx]])
    x = np.concatenate([base.fluid_x, drop, cluster])
    sc = dataclasses.replace(base, fluid_x=x, fluid_u=np.zeros_like(x),
                             fluid_p=np.concatenate([base.fluid_p, np.zeros(5)]))
    k = base.n_fluid
    row, solver, state, hist = run_case("splash_isolated_particles", sc, jisph.Config(), 0.5, chunk=5)
    # free fall until 2 dx above the water
    t_hit = math.sqrt(2 * (0.08 - 2 * dx) / G)
    errs = [abs(s["x"][k, 1] - (top + 0.08 - 0.5 * G * s["t"] ** 2)) for s in hist.snapshots if s["t"] < t_hit]
    row["free_fall_err_mm"] = 1e3 * max(errs) if errs else float("nan")
    row["passed"] = row["passed"] and row["free_fall_err_mm"] < 0.1 * dx * 1e3
    return row


def case_dt_above_limit(full):
    sc = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02)
    dt_lim = jisph.make_solver(sc, jisph.Config(cfl=0.5)).dt
    try:
        jisph.make_solver(sc, jisph.Config(dt=2 * dt_lim))
        msg = None
    except ValueError as e:
        msg = str(e)
    return dict(case="dt_2x_the_limit (must be rejected)", n_fluid=sc.n_fluid, dx=sc.dx, steps=0, wall_s=0.0,
                stopped=msg, passed=msg is not None and "stability limit" in msg)


def case_h_above_range(full):
    """h/dx 2.0 drifted 0.08 m/s in the 10 mm still tank (limit 0.07): the supported range stops at 1.6."""
    sc = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02)
    try:
        jisph.make_solver(sc, jisph.Config(), jisph.default_params(sc, h_over_dx=2.0))
        msg = None
    except ValueError as e:
        msg = str(e)
    return dict(case="h/dx_2.0 (above the supported range: must be rejected)", n_fluid=sc.n_fluid, dx=sc.dx, steps=0,
                wall_s=0.0, stopped=msg, passed=msg is not None and "supported range" in msg)


def case_float64(full):
    was = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    try:
        sc = jisph.scenes.hydrostatic_tank(dim=2, dx=0.02)
        out = {}
        for dt in ("float32", "float64"):
            _, _, st, _ = run_case(dt, sc, jisph.Config(dtype=dt), 1.0)
            out[dt] = np.asarray(st.p, float)
        diff = float(np.max(np.abs(out["float32"] - out["float64"]))) / (sc.rho0 * G * _height(sc))
    finally:
        jax.config.update("jax_enable_x64", was)
    return dict(case="float32_vs_float64 (tank 2-D, 1 s)", n_fluid=sc.n_fluid, dx=sc.dx, steps=0, wall_s=0.0,
                max_dp_over_rho_g_H=diff, passed=diff < 0.01)


CASES = {
    "tank2d": lambda full: case_tank(2, full),
    "tank3d": lambda full: case_tank(3, full),
    "dam_h600": case_dam_h600,
    "step": lambda full: case_obstacle("step", full),
    "wedge": lambda full: case_obstacle("wedge", full),
    "plate": lambda full: case_obstacle("plate", full),
    "cylinder": lambda full: case_obstacle("cylinder", full),
    "splash": case_splash,
    "cfl_at_limit": lambda full: case_tank(2, full, jisph.Config(cfl=0.5), name="tank2d_cfl_0.5 (the limit)", t_end=2.0),
    "dt_above_limit": case_dt_above_limit,
    "h_min": lambda full: case_tank(2, full, jisph.Config(), {"h_over_dx": 1.0}, name="tank2d_h/dx_1.0", t_end=2.0),
    "h_max": lambda full: case_tank(2, full, jisph.Config(), {"h_over_dx": 1.6}, name="tank2d_h/dx_1.6 (the largest)", t_end=2.0),
    "h_above_range": case_h_above_range,
    "float64": case_float64,
}

COLUMNS = ["case", "passed", "n_fluid", "dx", "steps", "wall_s", "t_reached", "finite", "inside_solid", "deepest_mm",
           "escaped", "over_walls", "max_speed", "max_speed_t", "speed_bound", "p99_over_rho_g_H", "drift_speed_last20pct", "bottom_err",
           "free_fall_err_mm", "max_dp_over_rho_g_H", "t_star_reached", "stopped"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--out", default="results/stability")
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    rows = []
    for name in a.cases:
        row = CASES[name](a.full)
        row["passed"] = bool(row["passed"])
        rows.append(row)
        print(" ".join(f"{k}={_fmt(row[k])}" for k in COLUMNS if k in row), flush=True)
        with open(os.path.join(a.out, "stability.json"), "w") as f:  # after each case: partial results kept
            json.dump(rows, f, indent=1, default=lambda o: o.item() if hasattr(o, "item") else str(o))
    with open(os.path.join(a.out, "stability.md"), "w") as f:
        f.write("| " + " | ".join(COLUMNS) + " |\n|" + "---|" * len(COLUMNS) + "\n")
        for r in rows:
            f.write("| " + " | ".join(_fmt(r.get(k, "")) for k in COLUMNS) + " |\n")
    print(f"{sum(r['passed'] for r in rows)} of {len(rows)} cases passed; wrote {a.out}/stability.md, stability.json")


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, str):
        return v[:120].replace("|", "/")
    return str(v)


if __name__ == "__main__":
    main()
