"""Monte-Carlo throughput of the simulate stage on the IBM 7535 example.

20 samples of 0.07 s, 10 RK4 substeps, the paper's noise, the digital design.
Targets: 1000 runs under 0.5 s; 100 000 runs under 20 s within 2 GB.

Each case runs in a fresh interpreter so its peak resident memory
(``ru_maxrss``) is its own.

Run:  python benchmarks/bench_simulate.py [--quick]
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _case(runs: int, workers: int, chunk: int | None, rounds: int) -> dict:
    sys.path.insert(0, str(HERE.parent / "tests"))
    from test_simulate import ibm_angles_plant, ibm_problem  # the tests' IBM set-up

    from dlqg_cli.simulate import simulate

    prob = ibm_problem()
    d = prob.design()
    comp, unc, plant = prob.compensator(d), prob.uncertainty(), ibm_angles_plant()
    simulate(plant, comp, unc, prob.Q0, prob.R0, prob.F0, runs=64, seed=0)  # warm-up
    times, cpu = [], []
    for _ in range(rounds):
        start, start_cpu = time.perf_counter(), time.process_time()
        res = simulate(plant, comp, unc, prob.Q0, prob.R0, prob.F0, runs=runs, seed=1,
                       workers=workers, chunk_size=chunk)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB on Linux
    return {"runs": runs, "workers": workers, "chunk": chunk, "time": min(times), "cpu": min(cpu),
            "rss_mib": rss, "mean_cost": res.mean_cost, "se": res.cost_standard_error,
            "predicted": d.expected_cost}


def _spawn(runs: int, workers: int = 1, chunk: int | None = None, rounds: int = 1) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, "--case", str(runs), str(workers), str(chunk or 0), str(rounds)],
        check=True, capture_output=True, text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(quick: bool) -> None:
    print("simulate: IBM 7535, 20 samples x 10 substeps, paper noise, digital design")
    print("(wall time; CPU time, all threads, in brackets: on a shared machine it is the steadier)")
    print(f"{'runs':>7s} {'workers':>7s} {'chunk':>6s} {'time [s]':>9s} {'(CPU)':>8s} {'runs/s':>8s} "
          f"{'peak RSS [MiB]':>14s}   target")
    cases = [(1000, 1, None, 5, "< 0.5 s"),  # one chunk: workers would not matter
             (100_000, 1, None, 1, "< 20 s, < 2 GB"), (100_000, 2, None, 1, "< 20 s, < 2 GB")]
    if quick:
        cases = cases[:1]
    for runs, workers, chunk, rounds, target in cases:
        r = _spawn(runs, workers, chunk, rounds)
        print(f"{runs:7d} {workers:7d} {str(r['chunk'] or 'auto'):>6s} {r['time']:9.3f} "
              f"({r['cpu']:6.2f}) {runs / r['time']:8.0f} {r['rss_mib']:14.0f}   {target}")
    print(f"  mean cost {r['mean_cost']:.2f} +- {r['se']:.2f}, predicted (linear) {r['predicted']:.2f}")
    if not quick:
        print("chunk-size sweep, 8192 runs, 1 worker (the default chunk is 4096):")
        for chunk in (512, 1024, 2048, 4096, 8192):
            r = _spawn(8192, 1, chunk, 2)
            print(f"  chunk {chunk:5d}: {r['time']:.3f} s (CPU {r['cpu']:.3f} s), "
                  f"{8192 / r['time']:.0f} runs/s, {r['rss_mib']:.0f} MiB")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--case":
        runs, workers, chunk, rounds = (int(a) for a in sys.argv[2:6])
        print(json.dumps(_case(runs, workers, chunk or None, rounds)))
    else:
        main("--quick" in sys.argv)
