"""Whole-product timings, cold start (a new process each time, as a user runs it).

Targets: `dlqg run configs/ibm7535_angles.toml --runs 200` under 10 s;
`dlqg sweep` of 8 sample times x 3 methods x 200 runs under 60 s on 2 cores.

Run:  python benchmarks/bench_pipeline.py
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

SAMPLE_TIMES = "0.03,0.04,0.05,0.06,0.07,0.08,0.09,0.1"


def timed(args: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "dlqg_cli", *args], check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        t_run = timed(["run", "configs/ibm7535_angles.toml", "--runs", "200", "-o", str(out / "run")])
        print(f"dlqg run ibm7535_angles --runs 200:            {t_run:6.2f} s   (target < 10 s)")
        for jobs in (1, 2):
            t_sweep = timed(["sweep", "configs/ibm7535_angles.toml", "--sample-times", SAMPLE_TIMES,
                             "--runs", "200", "-j", str(jobs), "-o", str(out / f"sweep{jobs}.h5")])
            print(f"dlqg sweep 8 T x 3 methods x 200 runs, -j {jobs}:   {t_sweep:6.2f} s   (target < 60 s, -j 2)")
        print((out / "sweep2.md").read_text())


if __name__ == "__main__":
    main()
