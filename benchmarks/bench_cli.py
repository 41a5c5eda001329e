"""CLI start-up: `dlqg --help` must feel instant (target < 0.3 s).

Run:  python benchmarks/bench_cli.py
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

ROUNDS = 7


def time_command(args: list[str]) -> list[float]:
    times = []
    for _ in range(ROUNDS):
        start = time.perf_counter()
        subprocess.run(args, check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return times


def main() -> None:
    cases = {
        "python -c pass (interpreter floor)": [sys.executable, "-c", "pass"],
        "dlqg --help": [sys.executable, "-m", "dlqg_cli", "--help"],
        "dlqg --version": [sys.executable, "-m", "dlqg_cli", "--version"],
        "dlqg optimize --help": [sys.executable, "-m", "dlqg_cli", "optimize", "--help"],
    }
    print(f"load {' '.join(f'{x:.2f}' for x in os.getloadavg())} (1, 5, 15 min); medians of {ROUNDS}")
    print(f"{'command':40s} {'median [s]':>10s} {'min [s]':>8s}   target")
    for name, args in cases.items():
        times = time_command(args)
        median = statistics.median(times)
        verdict = f"<= 0.3 s  {'met' if median <= 0.3 else 'NOT met'}" if name == "dlqg --help" else ""
        print(f"{name:40s} {median:10.3f} {min(times):8.3f}   {verdict}")


if __name__ == "__main__":
    main()
