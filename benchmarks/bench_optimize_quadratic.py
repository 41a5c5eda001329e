"""Memory and time of the quadratic objective against N (O(N) memory; targets N = 2000 < 1 GB, < 60 s).

A 4-state LTI plant (two masses coupled by springs, a force on each), no
terminal constraint, unbounded inputs, 4 RK4 steps per interval. Each N runs
in a fresh process so that its peak resident memory is its own.

    python benchmarks/bench_optimize_quadratic.py             # N = 100, 400, 1600
    python benchmarks/bench_optimize_quadratic.py 100 2000    # any N
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import numpy as np
from dlqg_cli.models import LTI
from dlqg_cli.optimize import OptimizeProblem, optimize
N = int(sys.argv[1])
A = np.array([[0, 1, 0, 0], [-2, -0.1, 1, 0], [0, 0, 0, 1], [1, 0, -2, -0.1]], float)
B = np.array([[0, 0], [1, 0], [0, 0], [0, 1]], float)
P = OptimizeProblem(objective="quadratic", x_initial=[1, 0, -0.5, 0], u_max=[np.inf, np.inf], final_time=10.0,
                    segments=N, substeps=4, Qx=[1, 0.1, 1, 0.1], Ru=[0.1, 0.1], Fx=[10, 1, 10, 1])
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
r = optimize(LTI(A, B), P)
print(json.dumps({"N": N, "seconds": time.perf_counter() - t, "converged": r.converged, "cost": r.objective,
                  "iterations": r.iterations, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "before_mb": base / 1024}))
"""


def main() -> None:
    Ns = [int(a) for a in sys.argv[1:]] or [100, 400, 1600]
    print(f"quadratic objective, 4-state LTI, 4 RK4 steps per interval (load {os.getloadavg()[0]:.1f})")
    print("     N   solve/s   peak RSS/MB   of which before the solve/MB   iterations   cost")
    for N in Ns:
        out = subprocess.run([sys.executable, "-c", CHILD, str(N)], capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(f"{r['N']:6d}  {r['seconds']:8.2f}  {r['peak_mb']:12.0f}  {r['before_mb']:29.0f}  {r['iterations']:11d}"
              f"   {r['cost']:.15g}{'' if r['converged'] else '  NOT converged'}")


if __name__ == "__main__":
    main()
