"""`dlqg export` of the IBM controller (target: < 0.5 s) and its on-line cost per sample.

Makes the IBM 7535 controller (optimize, linearize, design) in a temporary
directory, then times, as medians of several repeats:

* reading the design artifact alone (the baseline, measured in the same call),
* the library export in each format (``export_controller``),
* the whole command ``dlqg export`` as a fresh process (Python start-up included),

and prints the on-line multiply-adds per sample (expected n(n+p) + mn = 32)
and the bytes of the C tables. Run:  python benchmarks/bench_export.py
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dlqg_cli.artifacts import read_artifact
from dlqg_cli.config import load_config
from dlqg_cli.export import export_controller
from dlqg_cli.export.tables import REQUIRED, read_controller
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "ibm7535_angles.toml"


def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    print(f"load: {os.getloadavg()[0]:.2f} (1-minute average, 2 cores)")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        cfg = load_config(CONFIG)
        traj, _ = optimize_file(cfg, d / "trajectory.h5")
        lin = linearize_file(cfg, traj, d / "linear.h5")
        ctrl, _ = design_file(cfg, lin, d / "controller.h5")
        t = read_controller(ctrl)
        n, m, p = t.n, t.m, t.p
        print(f"IBM 7535: N = {t.N}, n = {n}, m = {m}, p = {p}")
        print(f"on-line multiply-adds per sample: {t.multiply_adds} (n(n+p) + mn = {n * (n + p) + m * n})")
        print(f"C tables: {t.table_bytes('double')} bytes double, {t.table_bytes('float')} bytes float")

        base = median_time(lambda: read_artifact(ctrl, "design", REQUIRED), 15)
        print(f"\n{'what':<34s} {'median [ms]':>12s} {'/ read':>8s}  target")
        print(f"{'read the design artifact':<34s} {base * 1e3:12.2f} {1.0:8.2f}")
        for fmt, precision in (("c", "double"), ("c", "float"), ("mat", "double"), ("json", "double")):
            out = d / f"out_{fmt}_{precision}"
            dt = median_time(lambda: export_controller(ctrl, fmt, out, precision=precision), 9)
            what = f"export {fmt} {precision} (library)"
            print(f"{what:<34s} {dt * 1e3:12.2f} {dt / base:8.2f}  < 500 ms")
        cmd = [sys.executable, "-m", "dlqg_cli", "export", str(ctrl), "--format", "c", "-o", str(d / "cli")]
        dt = median_time(lambda: subprocess.run(cmd, check=True, capture_output=True), 5)
        print(f"{'dlqg export --format c (process)':<34s} {dt * 1e3:12.2f} {dt / base:8.2f}  < 500 ms")
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
