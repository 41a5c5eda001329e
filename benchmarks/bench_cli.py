"""CLI start-up: `dlqg --help` must feel instant (target < 0.3 s).

Run:  python benchmarks/bench_cli.py
"""

from __future__ import annotations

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
    print(f"{'command':40s} {'median [s]':>10s} {'min [s]':>8s}   (target: dlqg --help < 0.3 s)")
    for name, args in cases.items():
        t = time_command(args)
        print(f"{name:40s} {statistics.median(t):10.3f} {min(t):8.3f}")


if __name__ == "__main__":
    main()
