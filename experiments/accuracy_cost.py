"""What accuracy costs in time: one-at-a-time sweeps of the solver's choices, on two water cases and
three with an exact or reference solution.

    python experiments/accuracy_cost.py           # quick: coarse baselines, all five cases
    python experiments/accuracy_cost.py --full    # dx 10 mm tank, dx 5 mm dam break to t* = 7 (hours)
    python experiments/accuracy_cost.py --cases hydrostatic --out results/ac_tank
    python experiments/accuracy_cost.py --cases taylor_green poiseuille --out results/ac_exact   # 6 min, 2 cores
    python experiments/accuracy_cost.py --full --cases cavity --out results/ac_cavity           # 25 min

Cases: (a) the 2-D still tank (experiments/hydrostatic.py: error = |bottom pressure / rho g H - 1|,
mean over the last 0.2 s; the pressure RMS error over all particles is listed too); (b) the 2-D
Lobovsky H = 300 mm dam break with the gate (experiments/lobovsky.py): error = RMS distance of the
smoothed sensor-2 trace from the experiment (run 5) over t* in [2.4, end], in p*; the arrival, first
peak and impulse errors of sensors 2 and 4 are listed too; (c) the 2-D Taylor-Green vortex, Re 100
(experiments/taylor_green.py): velocity L2 error at t = 1 L/U against the exact field; (d) Poiseuille
flow, walls 0.3 dx off the grid (experiments/poiseuille.py): the profile's RMS error over U at t = 1 s
against the exact series; (e) the lid-driven cavity, Re 100 (experiments/cavity.py): the centrelines'
RMS difference from Ghia et al. (1982) over U at t = 15 L/U.

From a baseline (Wendland C2, h/dx 1.3, CG tolerance 1e-5, cap 500, MVMRG, CFL 0.2, float32) one
choice at a time is changed: dx, kernel, h/dx, CG tolerance, CG iteration cap, boundary treatment,
time-step factor, float64. The cases (c)-(e) change the resolution (n: 25, 50, 100 across; Poiseuille
10, 20, 40, and 80 with --full; the cavity 25, 50 quick, 100 too with --full) and, at the baseline n,
the kernel, h/dx, time-step factor, CG tolerance, shifting, treatment (where there are walls) and the
Poiseuille walls' offset. Each point runs in its own process, so the peak memory (max RSS of that
process) is its own; the wall time is the run's, without compilation. A run stopped by the speed
guard is kept and marked failed, its error taken over what it reached.

Writes results/accuracy_cost/{accuracy_cost.csv, accuracy_cost.md, pareto.png} and, for (c)-(e),
convergence_<case>.png: the error against dx and against wall time, log-log, with the fitted orders.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))

BASE = dict(kernel="wendland_c2", h_over_dx=1.3, cg_tol=1e-5, cg_maxiter=500, boundary="mvmrg", cfl=0.2,
            dtype="float32")


EXACT = ("taylor_green", "poiseuille", "cavity")  # cases with an exact or reference solution


def exact_sweep(case, full):
    """The resolutions (knob "n") and, at the baseline n, one choice changed at a time. Poiseuille's
    time step is its viscous limit 0.125 h^2 / nu at every CFL, and it has no shifting: its knobs are
    the wall's offset from the grid instead. The Taylor-Green box has no walls."""
    ns, n0 = {"taylor_green": ((25, 50, 100), 50), "poiseuille": ((10, 20, 40, 80) if full else (10, 20, 40), 20),
              "cavity": ((25, 50, 100), 50) if full else ((25, 50), 25)}[case]
    pts = [("baseline", "", dict(n=n0))] + [("n", n, dict(n=n)) for n in ns if n != n0]
    pts += [("kernel", "cubic_spline", dict(n=n0, kernel="cubic_spline"))]
    pts += [("h_over_dx", v, dict(n=n0, h_over_dx=v)) for v in (1.1, 1.5)]
    if case != "poiseuille":
        pts += [("cfl", v, dict(n=n0, cfl=v)) for v in (0.1, 0.4)]
        pts += [("shifting", 0.2, dict(n=n0, shifting=0.2))]
    pts += [("cg_tol", v, dict(n=n0, cg_tol=v)) for v in (1e-3, 1e-7)]
    if case != "taylor_green":
        pts += [("boundary", "pseudo_neumann", dict(n=n0, boundary="pseudo_neumann"))]
    if case == "poiseuille":
        pts += [("offset", v, dict(n=n0, offset=v)) for v in (0.0, 0.5)]
    return pts


def run_exact(case, o):
    """In the worker process: one exact-solution point (experiments/{taylor_green,poiseuille,cavity}.py)."""
    config = {"kernel": o["kernel"], "ppe.tol": o["cg_tol"], "ppe.maxiter": o["cg_maxiter"], "cfl": o["cfl"],
              "dtype": o["dtype"]}
    if case == "taylor_green":
        import taylor_green

        r = taylor_green.run(o["n"], 1.0, 0.1, o.get("shifting", 0.5), config=config, h_over_dx=o["h_over_dx"])
        return dict(error=r["l2"], rate_all=r["rate_all"] / r["exact_rate"], rate_late=r["rate_late"] / r["exact_rate"],
                    ke_excess=r["ke_excess"], dx=r["dx"], wall_s=r["wall_s"], compile_s=r["compile_s"],
                    steps=r["steps"], mean_cg=r["cg"], failed=False)
    if case == "poiseuille":
        import poiseuille

        r = poiseuille.run(o["n"], o.get("offset", 0.3), o["boundary"], config=config, h_over_dx=o["h_over_dx"])
        return dict(error=r["rms"], centre=r["centre"], start_rms=r["start_rms"], bottom=r["bottom"], top=r["top"],
                    dx=r["dx"], wall_s=r["wall_s"], compile_s=r["compile_s"], steps=r["steps"], mean_cg=r["cg"],
                    failed=False)
    import cavity

    r = cavity.run(o["n"], 15.0, 0.1, config=config, h_over_dx=o["h_over_dx"], shifting=o.get("shifting", 0.5),
                   boundary=o["boundary"])
    return dict(error=r["rms"], largest=r["max"], largest_before=r["max_before"], dx=r["dx"], wall_s=r["wall_s"],
                compile_s=r["compile_s"], steps=r["steps"], mean_cg=r["cg"], failed=False)


def sweep(case, full):
    """(knob, value, overrides) points for a case, baseline first."""
    if case in EXACT:
        return exact_sweep(case, full)
    if case == "hydrostatic":
        dx0, dxs = (0.01, (0.02, 0.005)) if full else (0.02, (0.04, 0.01))
    else:
        dx0, dxs = (0.005, (0.01, 0.0035)) if full else (0.02, (0.01,))
    pts = [("baseline", "", dict(dx=dx0))]
    pts += [("dx", v, dict(dx=v)) for v in dxs]
    pts += [("kernel", "cubic_spline", dict(dx=dx0, kernel="cubic_spline"))]
    pts += [("h_over_dx", v, dict(dx=dx0, h_over_dx=v)) for v in (1.1, 1.5)]
    pts += [("cg_tol", v, dict(dx=dx0, cg_tol=v)) for v in ((1e-3, 1e-4, 1e-6) if full else (1e-3, 1e-6))]
    pts += [("cg_maxiter", v, dict(dx=dx0, cg_maxiter=v)) for v in ((5, 10) if full else (5,))]
    pts += [("boundary", "pseudo_neumann", dict(dx=dx0, boundary="pseudo_neumann"))]
    pts += [("cfl", v, dict(dx=dx0, cfl=v)) for v in (0.1, 0.4)]
    pts += [("dtype", "float64", dict(dx=dx0, dtype="float64"))]
    return pts


def run_point(case, point, full):
    """In the worker process: one run, its errors and costs."""
    import math

    sys.path.insert(0, HERE)
    o = {**BASE, **point}
    if case in EXACT:
        return run_exact(case, o)
    h_max = max(1.4 if case == "lobovsky" else 1.6, o["h_over_dx"])
    config = {"kernel": o["kernel"], "ppe.tol": o["cg_tol"], "ppe.maxiter": o["cg_maxiter"], "boundary": o["boundary"],
              "cfl": o["cfl"], "dtype": o["dtype"], "h_over_dx_max": h_max}
    params = dict(h_over_dx=o["h_over_dx"], boundary=o["boundary"])
    if case == "hydrostatic":
        import hydrostatic

        r = hydrostatic.run_case(dict(dim=2), o["boundary"], 1.2 if full else 1.0, dx=o["dx"], h_max=h_max,
                                 config_overrides=config, params_overrides={"h_over_dx": o["h_over_dx"]})
        return dict(error=abs(r["bottom_err_physical"]), bottom_err=r["bottom_err_physical"], rms_err=r["rms_err"],
                    max_speed_last=r["max_speed_last"], wall_s=r["wall_s"], steps=r["steps"], mean_cg=r["mean_cg"],
                    n_fluid=r["n_fluid"], failed=False)
    import lobovsky
    from jisph.reference import load_lobovsky

    t_end = 7.0 if full else 3.5
    config.pop("h_over_dx_max")
    out = os.path.join("/tmp", f"accuracy_cost_{os.getpid()}")
    os.makedirs(out, exist_ok=True)
    _, _, _, _, t_star, p_star, res = lobovsky.run(
        2, o["dx"], 0.3, t_end, 4.53, out, 1.87, verbose=False,
        config_overrides={**config, "h_over_dx_max": h_max}, params_overrides=params)
    names = ["sensor1", "sensor2", "sensor3", "sensor4"]
    m = lobovsky.sensor_metrics(names, t_star, p_star, load_lobovsky(None), min(t_end, res["t_end_reached"]), t_end)
    s2, s4 = m["sensor2"], m["sensor4"]
    return dict(error=s2["trace_rms"], s2_arrival_err=s2["arrival_error"], s2_peak_err=s2["first_peak_error"],
                s2_impulse_err=s2["impulse_error"], s4_arrival_err=s4["arrival_error"],
                s4_peak_err=s4["first_peak_error"], s4_impulse_err=s4["impulse_error"],
                s2_band_fraction=s2["band_fraction_2.4_7"], t_star_reached=res["t_end_reached"],
                wall_s=res["run_s"], compile_s=res["compile_s"], steps=res["steps"], mean_cg=res["mean_cg"], n_fluid=res["n_fluid"],
                failed=bool(res["failed"]) or not math.isfinite(s2["trace_rms"]))


def spawn(case, knob, value, point, full):
    """Runs one point in a child process; returns its result with the child's peak RSS."""
    env = dict(os.environ)
    if point.get("dtype") == "float64":
        env["JAX_ENABLE_X64"] = "1"
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as fo, tempfile.TemporaryFile("w+") as fe:  # no pipe to fill
        proc = subprocess.Popen([sys.executable, os.path.abspath(__file__), "--worker", case, json.dumps(point)]
                                + (["--full"] if full else []), stdout=fo, stderr=fe, text=True, env=env)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = status
        fo.seek(0)
        fe.seek(0)
        out, err = fo.read(), fe.read()
    row = dict(case=case, knob=knob, value=value, **{k: point[k] for k in ("dx", "n") if k in point})
    lines = [ln for ln in out.splitlines() if ln.startswith("RESULT ")]
    if status != 0 or not lines:
        row.update(failed=True, error=float("nan"), note=(err.strip().splitlines() or ["no output"])[-1][:200])
    else:
        row.update(json.loads(lines[-1][7:]))
    row["peak_rss_mb"] = usage.ru_maxrss / 1024.0
    row["process_s"] = time.perf_counter() - t0
    return row


ERROR_LABEL = {"hydrostatic": "|bottom p / rho g H - 1|", "lobovsky": "sensor 2 trace RMS vs experiment (p*)",
               "taylor_green": "velocity L2 error at t = 1 L/U", "poiseuille": "profile RMS error / U at t = 1 s",
               "cavity": "centreline RMS difference from Ghia / U"}


def resolution_rows(rows, case):
    """The baseline and its resolutions, coarse to fine."""
    rs = [r for r in rows if r["case"] == case and r["knob"] in ("baseline", "n") and not r.get("failed")]
    return sorted(rs, key=lambda r: -r["dx"])


def fitted_order(rows, x="dx"):
    """Slope of log(error) against log(x) by least squares over the rows (None below two)."""
    import numpy as np

    if len(rows) < 2:
        return None
    return float(np.polyfit(np.log([r[x] for r in rows]), np.log([r["error"] for r in rows]), 1)[0])


def plot_convergence(rows, case, path):
    """Error against dx and against wall time, log-log, the fitted orders on the figure; the knobs'
    points (changed at the baseline n) on the wall-time panel."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = resolution_rows(rows, case)
    knob_rows = [r for r in rows if r["case"] == case and r["knob"] not in ("baseline", "n") and not r.get("failed")]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    k_dx, k_wall = fitted_order(res), fitted_order(res, "wall_s")
    ax[0].loglog([r["dx"] for r in res], [r["error"] for r in res], "o-", label="baseline, by n")
    for r in res:
        ax[0].annotate(f"n {r['n']}", (r["dx"], r["error"]), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax[0].set_xlabel("dx / H (the channel's width)" if case == "poiseuille" else "dx / L")
    ax[0].set_title(f"{case}: fitted order {k_dx:.2f}" if k_dx is not None else case)
    ax[0].set_ylabel(ERROR_LABEL[case])
    ax[1].loglog([r["wall_s"] for r in res], [r["error"] for r in res], "o-", label="baseline, by n")
    knobs = list(dict.fromkeys(r["knob"] for r in knob_rows))
    for r in knob_rows:
        c = f"C{1 + knobs.index(r['knob'])}"
        ax[1].plot(r["wall_s"], r["error"], "s", color=c, ms=6)
        ax[1].annotate(f"{r['knob']}={r['value']}", (r["wall_s"], r["error"]), fontsize=6, xytext=(3, 3),
                       textcoords="offset points")
    ax[1].set_xlabel("wall time of the run (s, this machine, without compilation)")
    ax[1].set_title(f"by n: error ~ wall^{k_wall:.2f}; squares: one knob changed at n {base_n(rows, case)}"
                    if k_wall is not None else "", fontsize=9)
    for a in ax:
        a.grid(True, which="both", lw=0.3)
    ax[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return k_dx, k_wall


def base_n(rows, case):
    return next(r["n"] for r in rows if r["case"] == case and r["knob"] == "baseline")


def pareto_front(rows):
    ok = sorted((r for r in rows if not r.get("failed") and r["error"] == r["error"]), key=lambda r: r["wall_s"])
    front, best = [], float("inf")
    for r in ok:
        if r["error"] < best:
            front.append(r)
            best = r["error"]
    return front


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys(r["case"] for r in rows))
    fig, axes = plt.subplots(1, len(cases), figsize=(6.5 * len(cases), 4.5), squeeze=False)
    knobs = list(dict.fromkeys(r["knob"] for r in rows))
    markers = dict(zip(knobs, "o^sDvP*Xh<>"))
    for ax, case in zip(axes[0], cases):
        rs = [r for r in rows if r["case"] == case and r.get("wall_s") is not None and r["error"] == r["error"]]
        for r in rs:
            ax.plot(r["wall_s"], r["error"], markers[r["knob"]], color=f"C{knobs.index(r['knob'])}",
                    mfc="none" if r.get("failed") else None, ms=7)
            ax.annotate(f"{r['knob']}={r['value']}" if r["value"] != "" else "baseline", (r["wall_s"], r["error"]),
                        fontsize=6, xytext=(3, 3), textcoords="offset points")
        front = pareto_front(rs)
        ax.plot([r["wall_s"] for r in front], [r["error"] for r in front], "k-", lw=0.6, label="Pareto front")
        for k in knobs:
            ax.plot([], [], markers[k], color=f"C{knobs.index(k)}", label=k)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("wall time of the run (s, without compilation)")
        ax.set_ylabel(ERROR_LABEL[case])
        ax.set_title(case + " (hollow: run stopped by the speed guard)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--cases", nargs="*", default=["hydrostatic", "lobovsky", *EXACT], choices=["hydrostatic", "lobovsky", *EXACT])
    ap.add_argument("--out", default="results/accuracy_cost")
    ap.add_argument("--replot", action="store_true", help="redraw the figures from OUT/accuracy_cost.csv, run nothing")
    ap.add_argument("--worker", nargs=2, metavar=("CASE", "POINT_JSON"), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        res = run_point(a.worker[0], json.loads(a.worker[1]), a.full)
        print("RESULT " + json.dumps(res), flush=True)
        return
    os.makedirs(a.out, exist_ok=True)
    if a.replot:
        rows = read_rows(os.path.join(a.out, "accuracy_cost.csv"))
        a.cases = list(dict.fromkeys(r["case"] for r in rows))
    else:
        rows = run_sweep(a)
    plot(rows, os.path.join(a.out, "pareto.png"))
    report(rows, a)


def run_sweep(a):
    rows = []
    for case in a.cases:
        for knob, value, point in sweep(case, a.full):
            r = spawn(case, knob, value, point, a.full)
            rows.append(r)
            print(f"{case:12s} {knob:10s} {str(value):15s} error {r['error']:.4g}  wall {r.get('wall_s', float('nan')):7.1f} s  "
                  f"steps {r.get('steps', 0):5d}  CG {r.get('mean_cg', float('nan')):5.1f}  peak {r['peak_rss_mb']:6.0f} MB"
                  + ("  FAILED" + (f" ({r['note']})" if r.get("note") else f" at t* {r.get('t_star_reached', 0):.2f}")
                     if r.get("failed") else ""), flush=True)
            write(rows, a.out)  # after every point: an interrupted sweep keeps what it measured
    return rows


def read_rows(path):
    """The rows of a written sweep, numbers as numbers."""
    def num(v):
        if v in ("True", "False"):
            return v == "True"
        try:
            return int(v)
        except ValueError:
            try:
                return float(v)
            except ValueError:
                return v
    with open(path, newline="") as f:
        return [{k: num(v) for k, v in r.items() if v != ""} | {"value": r["value"]} for r in csv.DictReader(f)]


def report(rows, a):
    for case in a.cases:
        front = pareto_front([r for r in rows if r["case"] == case])
        print(f"{case} Pareto front: " + ", ".join(f"{r['knob']}={r['value']} ({r['wall_s']:.1f} s, {r['error']:.3g})" for r in front))
        if case in EXACT:
            k_dx, k_wall = plot_convergence(rows, case, os.path.join(a.out, f"convergence_{case}.png"))
            print(f"{case}: fitted order {k_dx:.2f} in dx, {k_wall:.2f} in wall time (convergence_{case}.png)"
                  if k_dx is not None else f"{case}: one resolution, no order")
    print(f"wrote {a.out}/accuracy_cost.csv, accuracy_cost.md, pareto.png"
          + "".join(f", convergence_{c}.png" for c in a.cases if c in EXACT))


def write(rows, out):
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(os.path.join(out, "accuracy_cost.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    with open(os.path.join(out, "accuracy_cost.md"), "w") as f:
        for case in dict.fromkeys(r["case"] for r in rows):  # one table per case, its own columns
            rs = [r for r in rows if r["case"] == case]
            ks = list(dict.fromkeys(k for r in rs for k in r))
            f.write(f"\n{case}: error = {ERROR_LABEL[case]}\n\n| " + " | ".join(ks) + " |\n|" + "---|" * len(ks) + "\n")
            for r in rs:
                f.write("| " + " | ".join(f"{r[k]:.3g}" if isinstance(r.get(k), float) else str(r.get(k, "")) for k in ks)
                        + " |\n")


if __name__ == "__main__":
    main()
