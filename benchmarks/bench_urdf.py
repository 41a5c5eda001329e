"""Speed of robots read from a URDF, against the built-in IBM 7535 two-link arm, paired in one call.

Measures and prints beside its target:

1. Monte-Carlo runs per CPU second of the PUMA 560 example (``configs/puma560.toml``: the
   6-joint robot, three joints actuated, the others locked) against the IBM arm's
   (``configs/ibm7535_angles.toml``), both 20 samples x 10 RK4 substeps, their own designs,
   the compiled engine, one worker. Both cases run in one fresh interpreter, alternating,
   after a warm-up each (numba's cache loaded); the ratio is the median of the per-round
   ratios. Target: PUMA >= 1/15 of IBM.
2. ``dlqg run configs/puma560.toml`` (1000 runs, optimize to report), whole process, cold
   start. Target: <= 60 s wall.
3. ``dlqg run`` of ``configs/ibm7535_urdf.toml`` against ``configs/ibm7535_angles.toml``
   (the same problem through the URDF path and the built-in model), alternating. Target:
   <= 1.5x.

Wall and CPU time are both printed: the machine is shared (2 cores), and under load the CPU
time is the steadier number. ``uptime`` is printed before and after.

Run:  python benchmarks/bench_urdf.py [--rounds 3] [--runs 20000]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IBM, IBM_URDF, PUMA = (ROOT / "configs" / f"{c}.toml" for c in ("ibm7535_angles", "ibm7535_urdf", "puma560"))


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _dlqg_run(config: Path, out: Path) -> dict:
    """``dlqg run`` in a new process: wall, CPU (user + system) and the stage seconds from --json."""
    cpu0, t0 = _children_cpu(), time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "dlqg_cli", "run", str(config), "-o", str(out), "--json"],
                       cwd=ROOT, capture_output=True, text=True)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    if p.returncode != 0:
        raise SystemExit(f"dlqg run {config.name} failed ({p.returncode}): {p.stderr.strip()[-500:]}")
    return {"wall": wall, "cpu": cpu, "stages": json.loads(p.stdout)["seconds"]}


MONTE_CARLO = """
import json, statistics, sys, time
from dlqg_cli.config import load_config
from dlqg_cli.pipeline import simulation_problem
from dlqg_cli.simulate import simulate
cases = json.loads(sys.argv[1]); runs = int(sys.argv[2]); rounds = int(sys.argv[3])
probs = {}
for name, (config, controller) in cases.items():
    cfg = load_config(config)
    p = simulation_problem(cfg, controller, runs=runs)
    probs[name] = p
    simulate(*p.args, runs=256, seed=0, **p.options)  # warm-up: numba's cache, the plan
out = {name: [] for name in probs}
for _ in range(rounds):
    for name, p in probs.items():
        t, c = time.perf_counter(), time.process_time()
        res = simulate(*p.args, runs=runs, seed=1, **p.options)
        out[name].append({"wall": time.perf_counter() - t, "cpu": time.process_time() - c, "engine": res.engine,
                          "samples": len(res.t_samples) - 1, "substeps": int(p.args[1].substeps)})
print(json.dumps(out))
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--runs", type=int, default=20_000, help="Monte-Carlo runs per timed case")
    args = ap.parse_args()
    print(f"load: {os.getloadavg()[0]:.2f} (1-min average, {os.cpu_count()} CPUs)")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # warm-up runs (bytecode, numba's cache) that also make the controllers measured below
        for cfg in (IBM, PUMA, IBM_URDF):
            _dlqg_run(cfg, tmp / cfg.stem)
        runs = {cfg.stem: [] for cfg in (IBM, IBM_URDF, PUMA)}
        for r in range(args.rounds):
            for cfg in (IBM, IBM_URDF, PUMA):
                runs[cfg.stem].append(_dlqg_run(cfg, tmp / f"{cfg.stem}_{r}"))

        cases = {"ibm7535_angles": [str(IBM), str(tmp / "ibm7535_angles" / "controller.h5")],
                 "puma560": [str(PUMA), str(tmp / "puma560" / "controller.h5")]}
        p = subprocess.run([sys.executable, "-c", MONTE_CARLO, json.dumps(cases), str(args.runs), str(args.rounds)],
                           cwd=ROOT, capture_output=True, text=True, check=True)
        mc = json.loads(p.stdout.strip().splitlines()[-1])

    print(f"\n1. Monte-Carlo, compiled engine, 1 worker, {args.runs} runs per case, {args.rounds} rounds")
    print(f"{'case':>16s} {'samples x substeps':>19s} {'wall [s]':>9s} {'CPU [s]':>8s} {'runs/CPU-s':>11s}")
    for name, rows in mc.items():
        cpu, wall = statistics.median(r["cpu"] for r in rows), statistics.median(r["wall"] for r in rows)
        print(f"{name:>16s} {rows[0]['samples']:>9d} x {rows[0]['substeps']:<7d} {wall:9.3f} {cpu:8.3f} "
              f"{args.runs / cpu:11.0f}   ({rows[0]['engine']})")
    ratios = [a["cpu"] / b["cpu"] for a, b in zip(mc["ibm7535_angles"], mc["puma560"])]
    ratio = statistics.median(ratios)
    print(f"   PUMA / IBM runs per CPU second: median {ratio:.4f} = 1/{1 / ratio:.1f} "
          f"(rounds: {', '.join(f'1/{1 / x:.1f}' for x in ratios)})   target >= 1/15: "
          f"{'met' if ratio >= 1 / 15 else 'NOT met'}")

    def show(name: str) -> tuple[float, float]:
        wall = statistics.median(r["wall"] for r in runs[name])
        cpu = statistics.median(r["cpu"] for r in runs[name])
        stages = {k: statistics.median(r["stages"][k] for r in runs[name]) for k in runs[name][0]["stages"]}
        print(f"{name:>16s} {wall:9.2f} {cpu:8.2f}   " + ", ".join(f"{k} {v:.2f}" for k, v in stages.items()))
        return wall, cpu

    print(f"\n2./3. dlqg run (1000 runs, optimize to report), whole process, median of {args.rounds}")
    print(f"{'config':>16s} {'wall [s]':>9s} {'CPU [s]':>8s}   stage wall seconds")
    w_ibm, c_ibm = show("ibm7535_angles")
    w_urdf, c_urdf = show("ibm7535_urdf")
    w_puma, c_puma = show("puma560")
    print(f"   PUMA 560 run: {w_puma:.1f} s wall ({c_puma:.1f} s CPU)   target <= 60 s wall: "
          f"{'met' if w_puma <= 60 else 'NOT met'}")
    pair = statistics.median(a["wall"] / b["wall"] for a, b in zip(runs["ibm7535_urdf"], runs["ibm7535_angles"]))
    pair_cpu = statistics.median(a["cpu"] / b["cpu"] for a, b in zip(runs["ibm7535_urdf"], runs["ibm7535_angles"]))
    print(f"   IBM through the URDF / built-in two_link: {pair:.2f}x wall, {pair_cpu:.2f}x CPU (paired medians)"
          f"   target <= 1.5x: {'met' if pair <= 1.5 else 'NOT met'}")
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
