"""Where the step's time goes: a ``jax.profiler`` trace of one compiled chunk of the Lobovsky dam
break, 2-D or 3-D (scene, parameters and settings as experiments/lobovsky.py runs it), its thunk time summed by
the step's stages (``jisph.step.STAGES``, named in the compiled program by ``jax.named_scope``) and by
operation, beside the floor of experiments/benchmark.py measured on the same state.

    python experiments/profile_step.py                         # dx 5 mm, 50 steps from t* 2
    python experiments/profile_step.py --dx 0.0035 --tstar 1   # the issue's 20k particles
    python experiments/profile_step.py --fast                  # lobovsky.py --fast's settings
    python experiments/profile_step.py --dim 3 --dx 0.02 --tstar 0.2 --steps 10   # 3-D, H = 600 mm
    python experiments/profile_step.py --dim 3 --dx 0.02 --tstar 0.2 --steps 10 --no-gate

Prints the chunk's wall time per step (best of 3), the thunk time per step (the thunks of both
cores added: more than the wall time where they overlap), and per stage its thunk ms per step, its
share and its largest operations (HLO instruction kinds: a ``fusion`` is XLA's fused loop, a
``dot`` a batched pair sum, ``scatter``/``gather`` indexed moves); then the floor (one forced
neighbour rebuild plus k mat-vecs, k the chunk's CG iterations per step) and every stage in
units of one mat-vec of the floor (wall time of the mat-vec against thunk time of the stage: a
scale, not an exact ratio). The CG loop's thunks count under ``solve``; the multigrid cycle's
under ``solve`` as well, its assembly under ``multigrid_setup``. Operations outside a named stage
(the chunk's loop, copies between steps) are listed as ``(outside)``.

Writes OUT/profile.json and OUT/profile.md (default results/profile).
"""
from __future__ import annotations

import argparse
import collections
import glob
import json
import math
import os
import re
import sys
import tempfile
import time

import jax
import numpy as np

import jisph
from jisph.run import make_chunk
from jisph.step import STAGES

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from benchmark import floor_of_step  # noqa: E402  (one definition of the floor)
from lobovsky import FAST, RELAXATION_TIME, SHIFTING, SOUND_SPEED, WALL_FRICTION  # noqa: E402  (the run's settings)

_LOOPS = ("while", "cond", "call", "conditional")  # thunks that contain other thunks (not counted twice)


def stage_of(op_name: str) -> str:
    """The innermost ``stage_<name>`` of an HLO op_name path, or "(outside)"."""
    found = [p[len("stage_"):] for p in op_name.split("/") if p.startswith("stage_")]
    return found[-1] if found else "(outside)"


def op_stages(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> stage, from the op_name metadata of a compiled program's text. Some
    instructions lose their metadata in XLA's passes (batched dots, wrapped single-op fusions): they
    take the stage of the instructions of the computation they call, else that of their operands."""
    own, calls, operands = {}, {}, {}
    members = collections.defaultdict(list)  # computation -> its instructions
    comp = None
    for line in hlo_text.splitlines():
        h = re.match(r"(?:ENTRY )?%?([\w.\-]+) \(.*\{\s*$", line)
        if h:
            comp = h.group(1)
            continue
        m = re.match(r"\s*(?:ROOT )?%?([\w.\-]+) = (.*)$", line)
        if not m:
            continue
        name, rest = m.groups()
        members[comp].append(name)
        meta = re.search(r'op_name="([^"]*)"', rest)
        if meta:
            own[name] = stage_of(meta.group(1))
        c = re.search(r"calls=%?([\w.\-]+)", rest)
        if c:
            calls[name] = c.group(1)
        operands[name] = re.findall(r"%([\w.\-]+)", rest.split(", metadata=")[0])

    def resolve(name, depth=0):
        if own.get(name, "(outside)") != "(outside)" or depth > 8:
            return own.get(name, "(outside)")
        inner = collections.Counter(own[i] for i in members.get(calls.get(name), ()) if own.get(i, "(outside)") != "(outside)")
        if inner:
            return inner.most_common(1)[0][0]
        for o in operands.get(name, ()):
            if o in operands and o != name:
                s = resolve(o, depth + 1)
                if s != "(outside)":
                    return s
        return "(outside)"

    return {name: resolve(name) for name in operands}


def profile_chunk(run, state, params, n_steps, trace_dir):
    """(thunk ms per step by stage, by stage and operation kind) of one traced call of ``run``."""
    from jax.profiler import ProfileData

    stages = op_stages(run.lower(state, params).compile().as_text())
    with jax.profiler.trace(trace_dir):
        jax.block_until_ready(run(state, params))
    files = glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True)
    if not files:
        raise RuntimeError(f"jax.profiler wrote no trace under {trace_dir}")
    by_stage, by_op = collections.Counter(), collections.defaultdict(collections.Counter)
    for plane in ProfileData.from_file(max(files, key=os.path.getmtime)).planes:
        for line in plane.lines:
            if not line.name.startswith("tf_XLA"):  # the CPU client's thunk threads
                continue
            for ev in line.events:
                kind = re.sub(r"[._\-]?\d+$", "", ev.name)
                if kind in _LOOPS or ev.name.startswith(("ThunkExecutor", "ThreadpoolListener")):
                    continue
                ms = ev.duration_ns / 1e6 / n_steps
                # an asynchronous thunk's completion ("end: name") belongs to the thunk's stage
                st = stages.get(ev.name.removeprefix("end: "), "(outside)")
                by_stage[st] += ms
                by_op[st][kind] += ms
    return by_stage, by_op


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dx", type=float, default=0.005)
    ap.add_argument("--tstar", type=float, default=2.0, help="t* run before the profiled chunk (the flow developed)")
    ap.add_argument("--steps", type=int, default=50, help="steps in the profiled chunk")
    ap.add_argument("--fast", action="store_true", help="lobovsky.py --fast's settings (cfl 0.4, one solve per step)")
    ap.add_argument("--dim", type=int, default=2, choices=(2, 3), help="3: the seed paper's H = 600 mm case")
    ap.add_argument("--no-gate", action="store_true", help="the water column released at t = 0, no gate")
    ap.add_argument("--out", default="results/profile")
    a = ap.parse_args(argv)
    if a.dx <= 0 or a.steps < 1 or a.tstar < 0:
        ap.error("--dx must be positive, --steps at least 1 and --tstar not negative")
    os.makedirs(a.out, exist_ok=True)

    scene = jisph.scenes.lobovsky_dam_break(dim=a.dim, dx=a.dx, water_height=0.3 if a.dim == 2 else 0.6,
                                            gate_speed=None if a.no_gate else 4.53, shifting=SHIFTING,
                                            wall_friction=WALL_FRICTION)
    params = jisph.default_params(scene, sound_speed=SOUND_SPEED, relaxation_time=RELAXATION_TIME)
    config = jisph.Config(h_over_dx_max=1.4).updated(FAST if a.fast else {})
    solver = jisph.make_solver(scene, config, params)
    T = scene.info["time_scale"]
    n_warm = int(round(a.tstar * T / solver.dt / a.steps)) * a.steps
    print(f"dx {a.dx * 1e3:g} mm: {scene.n_fluid} fluid + {len(solver.walls.x)} wall particles, "
          f"{n_warm} steps to t* {n_warm * solver.dt / T:.2f}, then {a.steps} profiled", flush=True)
    state = solver.init(params)
    if n_warm:
        state, _ = jisph.simulate(solver, state, params, n_warm, chunk=a.steps)
    run = make_chunk(solver.step, a.steps)
    _, diag = jax.block_until_ready(run(state, params))  # compile
    wall = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        _, diag = jax.block_until_ready(run(state, params))
        wall = min(wall, (time.perf_counter() - t0) / a.steps)
    cg = float(np.mean(np.asarray(diag.cg_iterations)))
    with tempfile.TemporaryDirectory() as trace_dir:
        by_stage, by_op = profile_chunk(run, state, params, a.steps, trace_dir)
    t_nb, t_k, _, _ = floor_of_step(solver, params, state, cg)
    matvec = t_k / max(1, round(cg))
    total = sum(by_stage.values())

    order = [s for s in STAGES if s in by_stage] + sorted(s for s in by_stage if s not in STAGES)
    rows = [dict(stage=s, thunk_ms=by_stage[s], share=by_stage[s] / total, matvecs=by_stage[s] / (1e3 * matvec),
                 largest={k: v for k, v in by_op[s].most_common(4)}) for s in order]
    summary = dict(dim=a.dim, gate=not a.no_gate, dx=a.dx, fast=a.fast, n_fluid=scene.n_fluid, n_total=scene.n_fluid + len(solver.walls.x),
                   t_star=float(state.t) / T, steps=a.steps, wall_ms_per_step=1e3 * wall, thunk_ms_per_step=total,
                   cg_per_step=cg, floor_ms=1e3 * (t_nb + t_k), neighbour_rebuild_ms=1e3 * t_nb,
                   matvec_ms=1e3 * matvec, step_over_floor=wall / (t_nb + t_k), stages=rows)
    print(f"wall {1e3 * wall:.1f} ms per step (best of 3), thunks {total:.1f} ms per step, CG {cg:.1f} it per step; "
          f"floor {1e3 * (t_nb + t_k):.1f} ms (rebuild {1e3 * t_nb:.1f} + {round(cg)} mat-vecs of {1e3 * matvec:.2f}), "
          f"step / floor {wall / (t_nb + t_k):.2f}")
    lines = ["| stage | thunk ms / step | share | mat-vecs | largest operations (ms) |", "|---|---|---|---|---|"]
    for r in rows:
        ops_txt = ", ".join(f"{k} {v:.2f}" for k, v in r["largest"].items())
        print(f"  {r['stage']:16s} {r['thunk_ms']:7.2f} ms  {100 * r['share']:5.1f} %  {r['matvecs']:6.1f} mat-vecs   {ops_txt}")
        lines.append(f"| {r['stage']} | {r['thunk_ms']:.2f} | {100 * r['share']:.1f} % | {r['matvecs']:.1f} | {ops_txt} |")
    with open(os.path.join(a.out, "profile.json"), "w") as f:
        json.dump(summary, f, indent=1)
    with open(os.path.join(a.out, "profile.md"), "w") as f:
        f.write(f"{a.dim}-D Lobovsky dam break{', no gate' if a.no_gate else ''}, dx {a.dx * 1e3:g} mm"
                f"{' (--fast)' if a.fast else ''}, {summary['n_total']} "
                f"particles, {a.steps} steps from t* {summary['t_star']:.2f}: wall {1e3 * wall:.1f} ms per step, "
                f"thunks {total:.1f} ms, CG {cg:.1f}, floor {summary['floor_ms']:.1f} ms, step / floor "
                f"{summary['step_over_floor']:.2f}\n\n" + "\n".join(lines) + "\n")
    print(f"wrote {a.out}/profile.json, profile.md")


if __name__ == "__main__":
    main()
