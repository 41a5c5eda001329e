"""linearize + design timings (targets: IBM N=20 under 20 ms in-process; N=2000 under 1 s).

Each row at the trajectory's grid (js = 10, the trajectory's own substeps) and at the
default Jacobian grid (js = linearize.substeps, 80: 4th-order error ~4000x
smaller, at the price of ~8x the integration work on time-varying intervals).

Run:  python benchmarks/bench_design.py
"""

from __future__ import annotations

import time
import tracemalloc

import numpy as np

from dlqg_cli.config import KEYS, load_config
from dlqg_cli.design import design
from dlqg_cli.integrate import integrate_zoh
from dlqg_cli.linearize import linearize

CFG = load_config("configs/ibm7535_angles.toml")
MODEL = CFG.design_model()


def nominal(N: int, t_f: float = 1.4, s: int = 10):
    """A bang-bang-like nominal with N intervals (the real one comes from optimize)."""
    t = np.linspace(0.0, t_f, N + 1)
    k = np.arange(N)
    u = np.column_stack([np.where(k < N // 2, 25.0, -25.0), np.where((k * 7 // N) % 2 == 0, 9.0, -9.0)])
    return t, u, integrate_zoh(MODEL.f, np.zeros(4), u, t, s), s


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    noise, cost = CFG.noise, CFG.cost
    print(f"{'N':>6s} {'js':>3s} {'method':>9s} {'linearize [ms]':>15s} {'design [ms]':>12s} {'total [ms]':>11s} "
          f"{'peak MiB':>9s}  target")
    for N, js in ((20, 10), (20, KEYS["linearize"]["substeps"].default), (200, 10), (2000, 10),
                  (2000, KEYS["linearize"]["substeps"].default)):
        t, u, xn, s = nominal(N)
        lin = linearize(MODEL, t, u, xn, s, js)
        dx0 = noise.x0_mean - xn[0]
        for method in ("digital", "discrete", "emulated"):
            run = lambda: design(t, lin.t_grid, lin.A, lin.B, lin.C, cost.Q0, cost.R0, cost.F0, noise.Xi,  # noqa: E731
                                 noise.Sigma0, noise.Theta, dx0, js, method)
            reps = 20 if N <= 200 else 3
            t_lin = best_of(lambda: linearize(MODEL, t, u, xn, s, js), reps)
            t_des = best_of(run, reps)
            tracemalloc.start()
            run()
            peak = tracemalloc.get_traced_memory()[1] / 2**20
            tracemalloc.stop()
            target = {20: "< 20 ms", 2000: "< 1 s"}.get(N, "") if method == "digital" else ""
            print(f"{N:6d} {js:3d} {method:>9s} {t_lin * 1e3:15.2f} {t_des * 1e3:12.2f} {(t_lin + t_des) * 1e3:11.2f} "
                  f"{peak:9.1f}  {target}")


if __name__ == "__main__":
    main()
