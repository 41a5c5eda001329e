"""Memory and time of the time objective against N (O(N) per iteration, O(N (n + m)) memory).

The plants, rest to rest, |u| <= u_max, ``OptimizeProblem(objective="time", segments=N)``
with the default 10 RK4 steps per interval:

``double-integrator``
    x'' = u, x 0 -> 1, |u| <= 1 (t_f = 2 exactly for even N: the bang-bang
    input switching at t_f / 2 is representable).
``ibm``
    the IBM 7535 robot of configs/ibm7535_angles.toml (no gravity), (0, 0) -> (2.5, 0) rad,
    |u| <= (25, 9) N m.
``velocity-bound`` (only with ``--plant``)
    the double integrator with v <= 0.7 at every integration node: a coast arc on the
    bound, t_f = 1/0.7 + 0.7 in continuous time; the QPs then carry a row per node.

Each (plant, N) runs in a fresh process, so that its peak resident memory is
its own; the resident memory before the solve (interpreter and imports) is
printed beside it. Times are CPU seconds of the solve (``time.process_time``;
on a shared machine the steadier measure) and per iteration; the last lines
print the growth from the smallest to the largest N against N's own growth
(linear: the ratios are about equal; the iteration count may grow too).

``--baseline REF`` also runs every (plant, N) with the package as committed
at the git revision REF (exported to a temporary directory, first on
PYTHONPATH), the same interpreter and libraries, one after the other, and
prints its CPU time and memory and the ratio beside; a baseline run that
exceeds ``--baseline-timeout`` wall seconds is shown as such (the largest N
take minutes on main: ~N^3.5).

N = 800 is in the default list for the IBM robot's sake: two of its switch times land
within 0.05 intervals of a node there (as at N = 90 and 130), which once left Newton's
step from the switch times with the wrong active set and ``converged = false`` after
18 s (tests/test_optimize_switch_near_node.py tests the cheap cases).

    python benchmarks/bench_optimize_time.py                       # N = 100, 400, 800, 1600, 2000, both plants
    python benchmarks/bench_optimize_time.py --plant ibm 100 400
    python benchmarks/bench_optimize_time.py --baseline main 100 400 1000
    python benchmarks/bench_optimize_time.py --plant velocity-bound --baseline main 50 100 200
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CHILD = r"""
import json, resource, sys, time
import numpy as np
import scipy.optimize  # outside the timed part, whichever revision imports it where
from dlqg_cli.models import LTI, TwoLink
from dlqg_cli.optimize import OptimizeProblem, optimize
plant, N = sys.argv[1], int(sys.argv[2])
if plant == "ibm":
    model = TwoLink()
    P = OptimizeProblem(objective="time", x_initial=[0, 0, 0, 0], x_final=[2.5, 0, 0, 0], u_max=[25.0, 9.0],
                        segments=N)
else:
    model = LTI(A=np.array([[0.0, 1.0], [0.0, 0.0]]), B=np.array([[0.0], [1.0]]))
    bound = {"x_max": [2.0, 0.7]} if plant == "velocity-bound" else {}
    P = OptimizeProblem(objective="time", x_initial=[0, 0], x_final=[1, 0], u_max=[1.0], segments=N, **bound)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.process_time()
r = optimize(model, P)
cpu = time.process_time() - t
print(json.dumps({"package": __import__("dlqg_cli").__file__, "N": N, "cpu": cpu, "converged": r.converged, "t_f": r.final_time, "iterations": r.iterations,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "before_mb": before / 1024,
                  "kind": r.starts[-1].kind if r.starts else ""}))
"""


def run(plant: str, N: int, tree: Path | None = None, timeout: float | None = None) -> dict | None:
    """One solve in a fresh process (``tree``: the package's source root, first on PYTHONPATH and the
    working directory, which ``python -c`` puts before PYTHONPATH); None if it exceeded ``timeout`` wall seconds."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(tree)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    try:
        out = subprocess.run([sys.executable, "-c", CHILD, plant, str(N)], capture_output=True, text=True,
                             env=env, timeout=timeout, cwd=tree or ROOT)
    except subprocess.TimeoutExpired:
        return None
    if out.returncode != 0:
        raise SystemExit(f"{plant} N={N} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def export(ref: str, where: Path) -> Path:
    """The repository's tree at ``ref`` as plain files under ``where``."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(where)], input=archive, check=True)
    return where


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("N", nargs="*", type=int, default=[100, 400, 800, 1600, 2000])
    ap.add_argument("--plant", choices=["double-integrator", "ibm", "velocity-bound", "both"], default="both")
    ap.add_argument("--baseline", metavar="REF", help="also run the package at this git revision (e.g. main)")
    ap.add_argument("--baseline-timeout", type=float, default=300.0, metavar="S",
                    help="wall seconds allowed to one baseline run (default 300)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        base = export(a.baseline, Path(tmp)) if a.baseline else None
        report(a, base)


def report(a: argparse.Namespace, base: Path | None) -> None:
    plants = ["double-integrator", "ibm"] if a.plant == "both" else [a.plant]
    print(f"time objective, 10 RK4 steps per interval (load {os.getloadavg()[0]:.1f}, "
          f"{os.cpu_count()} cores); targets at N = 2000: < 60 s, < 1 GB")
    for plant in plants:
        extra = f"   {a.baseline}: CPU/s  peak RSS/MB  CPU ratio  |t_f difference|" if base else ""
        print(f"\n{plant}\n     N   CPU/s   per iteration/ms   peak RSS/MB   before the solve/MB   iterations   "
              f"t_f{' ' * 13}{extra}")
        rows = []
        for N in a.N:
            r = run(plant, N)
            rows.append(r)
            per = 1e3 * r["cpu"] / max(r["iterations"], 1)
            line = (f"{N:6d}  {r['cpu']:6.2f}  {per:17.1f}  {r['peak_mb']:12.0f}  {r['before_mb']:20.0f}  "
                    f"{r['iterations']:11d}   {r['t_f']:.12f}{'' if r['converged'] else '  NOT converged'}")
            if base is not None:
                b = run(plant, N, base, a.baseline_timeout)
                if b is not None and not b["package"].startswith(str(base)):
                    raise SystemExit(f"the baseline run imported {b['package']}, not the tree of {a.baseline}")
                if b is None:
                    line += f"   > {a.baseline_timeout:.0f} s wall (stopped)"
                else:
                    line += (f"   {b['cpu']:9.2f}  {b['peak_mb']:11.0f}  {b['cpu'] / r['cpu']:9.1f}x  "
                             f"{abs(b['t_f'] - r['t_f']):.1e}{'' if b['converged'] else '  NOT converged'}")
            print(line, flush=True)
        if len(rows) >= 2:
            lo, hi = rows[0], rows[-1]
            grow = hi["N"] / lo["N"]
            mem = (hi["peak_mb"] - hi["before_mb"]) / max(lo["peak_mb"] - lo["before_mb"], 1.0)
            per = (hi["cpu"] / hi["iterations"]) / (lo["cpu"] / lo["iterations"])
            print(f"N x{grow:.0f}: CPU x{hi['cpu'] / lo['cpu']:.1f}, per iteration x{per:.1f}, "
                  f"memory above the imports x{mem:.1f}")
            if hi["N"] >= 2000:
                ok = hi["cpu"] < 60 and hi["peak_mb"] < 1024
                print(f"N = {hi['N']}: {hi['cpu']:.1f} s CPU, {hi['peak_mb']:.0f} MB peak: "
                      f"{'target met' if ok else 'target NOT met'} (< 60 s, < 1 GB)")


if __name__ == "__main__":
    main()
