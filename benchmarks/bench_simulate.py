"""Monte-Carlo throughput of the simulate stage on the IBM 7535 example.

20 samples of 0.07 s, 10 RK4 substeps, the paper's noise, the digital design
(``configs/ibm7535_angles.toml``'s problem, with the tests' stand-in nominal).
Targets: >= 20 000 runs/s per core; two workers >= 1.7x one; memory
flat in runs.

Printed per case: wall time, CPU time of the process (all threads), runs per
wall second and runs per CPU second ("per core": on a shared machine the
steadier number), peak resident memory. The compiled and numpy engines run in
the same call, so their ratio is paired; the 2-worker speed-up is the median
over rounds of wall(1 worker) / wall(2 workers), each pair run back to back.
Note ``uptime`` beside any number you quote: the machine is shared.

Each case runs in a fresh interpreter so its peak resident memory
(``ru_maxrss``) is its own; numba's start-up (import, cached loop) is
measured separately and not in the per-run numbers.

Run:  python benchmarks/bench_simulate.py [--quick]
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _case(runs: int, workers: int, engine: str, rounds: int) -> dict:
    sys.path.insert(0, str(HERE.parent / "tests"))
    t0 = time.perf_counter()
    from test_simulate import ibm_angles_plant, ibm_problem  # the tests' IBM set-up

    from dlqg_cli.simulate import simulate

    prob = ibm_problem()
    d = prob.design()
    comp, unc, plant = prob.compensator(d), prob.uncertainty(), ibm_angles_plant()
    t1 = time.perf_counter()
    simulate(plant, comp, unc, prob.Q0, prob.R0, prob.F0, runs=64, seed=0, engine=engine)  # warm-up
    start_up = time.perf_counter() - t1  # numba import + cached loop load for "compiled"
    walls, cpus, res = [], [], None
    for _ in range(rounds):
        start, start_cpu = time.perf_counter(), time.process_time()
        res = simulate(plant, comp, unc, prob.Q0, prob.R0, prob.F0, runs=runs, seed=1,
                       workers=workers, engine=engine)
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - start_cpu)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB on Linux
    return {"runs": runs, "workers": workers, "engine": res.engine, "wall": statistics.median(walls),
            "cpu": statistics.median(cpus), "rss_mib": rss, "mean_cost": res.mean_cost,
            "se": res.cost_standard_error, "predicted": d.expected_cost, "start_up": start_up,
            "setup": t1 - t0}


def _pair(runs: int, engine: str, rounds: int) -> list[float]:
    """Wall-time ratios 1 worker / 2 workers, each pair back to back in one interpreter."""
    code = (
        "import sys, time; sys.path.insert(0, %r); from test_simulate import ibm_problem; "
        "from dlqg_cli.simulate import simulate; p = ibm_problem(); d = p.design(); "
        "c, u = p.compensator(d), p.uncertainty(); "
        "run = lambda w: simulate(p.model, c, u, p.Q0, p.R0, p.F0, runs=%d, seed=1, workers=w, engine=%r); "
        "run(1); r = []\n"
        "for _ in range(%d):\n"
        "    t = time.perf_counter(); run(1); a = time.perf_counter() - t\n"
        "    t = time.perf_counter(); run(2); b = time.perf_counter() - t\n"
        "    r.append(a / b)\n"
        "print(r)"
    ) % (str(HERE.parent / "tests"), runs, engine, rounds)
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _spawn(runs: int, workers: int, engine: str, rounds: int = 1) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, "--case", str(runs), str(workers), engine, str(rounds)],
        check=True, capture_output=True, text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(quick: bool) -> None:
    print("simulate: IBM 7535, 20 samples x 10 substeps, paper noise, digital design")
    print(f"load: {os.getloadavg()[0]:.2f} (1-min average, {os.cpu_count()} CPUs)")
    print(f"{'engine':>8s} {'runs':>7s} {'workers':>7s} {'wall [s]':>9s} {'CPU [s]':>8s} {'runs/s':>8s} "
          f"{'runs/CPU-s':>10s} {'peak RSS [MiB]':>14s}")
    cases = [("compiled", 1000, 1, 5), ("numpy", 1000, 1, 5), ("compiled", 20_000, 1, 3),
             ("numpy", 20_000, 1, 1), ("compiled", 100_000, 1, 1), ("compiled", 100_000, 2, 1)]
    if quick:
        cases = cases[:4]
    per_cpu = {}
    for engine, runs, workers, rounds in cases:
        r = _spawn(runs, workers, engine, rounds)
        per_cpu[(engine, runs, workers)] = runs / r["cpu"]
        print(f"{r['engine']:>8s} {runs:7d} {workers:7d} {r['wall']:9.3f} {r['cpu']:8.3f} {runs / r['wall']:8.0f} "
              f"{runs / r['cpu']:10.0f} {r['rss_mib']:14.0f}")
        if engine == "compiled" and runs == 1000:
            print(f"{'':8s} (start-up of the compiled engine in a fresh process: {r['start_up']:.2f} s)")
    print(f"  mean cost {r['mean_cost']:.2f} +- {r['se']:.2f}, predicted (linear) {r['predicted']:.2f}")
    ratio = per_cpu[("compiled", 20_000, 1)] / per_cpu[("numpy", 20_000, 1)]
    print(f"compiled / numpy, runs per CPU second at 20 000 runs: {ratio:.2f}x   (target >= 20 000 runs/CPU-s)")
    for engine in ("compiled",) if quick else ("compiled", "numpy"):
        ratios = _pair(8192 if engine == "compiled" else 4096 * 2, engine, 3 if quick else 5)
        print(f"2 workers / 1 worker ({engine}, 8192 runs, wall): median {statistics.median(ratios):.2f}x "
              f"of {', '.join(f'{x:.2f}' for x in ratios)}   (target >= 1.7x)")
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--case":
        runs, workers, engine, rounds = int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], int(sys.argv[5])
        print(json.dumps(_case(runs, workers, engine, rounds)))
    else:
        main("--quick" in sys.argv)
