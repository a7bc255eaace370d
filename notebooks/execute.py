"""Execute notebooks top to bottom without Jupyter (what the tests do), failing on the first failing cell.

    python notebooks/execute.py                      # every notebook here, at their default size
    python notebooks/execute.py --small 01_*.ipynb   # JISPH_NOTEBOOK_SMALL=1: the quick size the tests use

Each notebook's code cells run in order in one fresh namespace (matplotlib on its non-interactive
backend, figures closed after each cell); a failing cell is reported with its number and source line
and the exit status is 1. In Jupyter the notebooks run as they are (``pip install jupyterlab``).
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import sys
import time
import traceback


def code_cells(path):
    with open(path, encoding="utf-8") as f:
        nb = json.load(f)
    if nb.get("nbformat") != 4:
        raise ValueError(f"{path}: not an nbformat 4 notebook")
    for i, cell in enumerate(nb["cells"], 1):
        if cell["cell_type"] == "code":
            src = "".join(cell["source"])
            if any(line.lstrip().startswith(("%", "!")) for line in src.splitlines()):
                raise ValueError(f"{path}: cell {i} uses IPython magics or shell escapes; notebooks here are plain Python")
            yield i, src


def execute(path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = {"__name__": "__main__", "__file__": os.path.abspath(path)}
    t0 = time.perf_counter()
    for i, src in code_cells(path):
        t_cell = time.perf_counter()
        try:
            exec(compile(src, f"{os.path.basename(path)} cell {i}", "exec"), ns)
        except Exception:
            traceback.print_exc()
            print(f"FAILED: {path}, cell {i}", file=sys.stderr, flush=True)
            return False
        finally:
            plt.close("all")
        print(f"  cell {i}: {time.perf_counter() - t_cell:.1f} s", flush=True)
    print(f"ok: {path} in {time.perf_counter() - t0:.0f} s", flush=True)
    return True


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("notebooks", nargs="*", help="default: every *.ipynb beside this script")
    ap.add_argument("--small", action="store_true", help="set JISPH_NOTEBOOK_SMALL=1 (the size the tests run)")
    a = ap.parse_args(argv)
    if a.small:
        os.environ["JISPH_NOTEBOOK_SMALL"] = "1"
    paths = a.notebooks or sorted(glob.glob(os.path.join(os.path.dirname(os.path.abspath(__file__)), "*.ipynb")))
    if not paths:
        raise SystemExit("no notebooks given or found")
    ok = all([execute(p) for p in paths])
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
