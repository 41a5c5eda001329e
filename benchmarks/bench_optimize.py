"""Benchmark of the optimize stage on the paper's case (IBM 7535 B 04, docs/mathematics.md section 3).

Time-optimal rest-to-rest motion from [0 0 0 0] to [2.5 0 0 0], |u1| <= 25 N m,
|u2| <= 9 N m, 10 RK4 steps per interval, default robust search (3 starts).

    python benchmarks/bench_optimize.py            # N = 20 and N = 100, repeated
    python benchmarks/bench_optimize.py --scaling  # also how the cost grows with N

Targets (2-core machine): N = 20 under 0.5 s wall, N = 100 under 3 s. Wall
time is shown with CPU time beside it: on a shared machine the wall time
includes waiting for the CPU, the CPU time does not.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dlqg_cli.integrate import integrate_zoh
from dlqg_cli.models import TwoLink
from dlqg_cli.optimize import OptimizeProblem, optimize


def run(N: int, starts: int = 3, repeat: int = 1) -> dict:
    model = TwoLink()
    P = OptimizeProblem(objective="time", x_initial=[0, 0, 0, 0], x_final=[2.5, 0, 0, 0],
                        u_max=[25.0, 9.0], segments=N, starts=starts)
    walls, cpus = [], []
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        r = optimize(model, P)
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    x = integrate_zoh(model.f, P.x_initial, r.u, r.t_samples, r.substeps)
    return {
        "N": N, "t_f": r.final_time, "T": r.sample_time, "iterations": r.iterations,
        "wall": min(walls), "cpu": min(cpus), "converged": r.converged,
        "terminal_error": float(np.max(np.abs(x[-1] - np.array(P.x_final)))),
        "kkt": r.info["kkt_residual"], "engine": r.info["engine"], "starts": r.starts,
        "bang_bang": r.bound_fraction,
    }


def show(res: dict, detail: bool) -> None:
    print(f"N = {res['N']:4d}  t_f = {res['t_f']:.7f} s  T = {res['T'] * 1e3:.4f} ms  "
          f"iterations = {res['iterations']:4d}  wall = {res['wall']:.3f} s  cpu = {res['cpu']:.3f} s  "
          f"converged = {res['converged']}  |x(t_f) - x_f| = {res['terminal_error']:.1e}  "
          f"KKT = {res['kkt']:.1e}  bang-bang intervals = {res['bang_bang']:.0%}")
    if detail:
        e = res["engine"]
        print(f"         model evaluations: {e['evaluations']} trajectories "
              f"({'compiled' if e['compiled'] else 'numpy'} RK4 map), {e['jacobians']} Jacobians")
        for s in res["starts"]:
            print(f"         start {s.kind:32s} N = {s.segments:4d}  t_f = {s.t_f:.9f}  "
                  f"iterations = {s.iterations:4d}  converged = {s.converged}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scaling", action="store_true", help="also N = 10, 40, 200")
    ap.add_argument("--repeat", type=int, default=3, help="repetitions (the best is shown)")
    ap.add_argument("--starts", type=int, default=3)
    args = ap.parse_args()
    print("IBM 7535 B 04 time-optimal, N intervals x 10 RK4 steps, "
          f"{args.starts} starts (best of {args.repeat})")
    for N in (20, 100):
        show(run(N, args.starts, args.repeat), detail=True)
    if args.scaling:
        print("\ncost growth with N:")
        rows = [run(N, args.starts, 1) for N in (10, 20, 40, 100, 200)]
        for res in rows:
            show(res, detail=False)
        print("\n   N    cpu/s   cpu per iteration/ms")
        for res in rows:
            print(f"{res['N']:4d}  {res['cpu']:7.3f}  {1e3 * res['cpu'] / max(res['iterations'], 1):10.2f}")


if __name__ == "__main__":
    main()
