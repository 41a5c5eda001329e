"""The test suite's own time: the README's two test commands, wall clock and CPU, with the load.

Run:  python benchmarks/bench_tests.py [--fast] [--serial] [--cold]

``--fast`` times the quick tier (``-m "not slow"``) instead of every test; ``--serial`` runs the
tests in this one process (``-n 0``) instead of one xdist worker per usable CPU; ``--cold``
first deletes numba's cached loops under ``dlqg_cli/`` (as on a fresh clone, where the first
run compiles them). CPU is the user + system time of pytest and everything it started: on a
machine shared with other jobs it moves much less than the wall clock, so compare it first.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGETS = {"all": 360.0, "fast": 90.0}  # seconds of wall clock on the 2-core machine, unloaded


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fast", action="store_true", help='only the quick tier, -m "not slow"')
    ap.add_argument("--serial", action="store_true", help="in one process (-n 0), not in xdist workers")
    ap.add_argument("--cold", action="store_true", help="delete numba's cached loops first")
    args = ap.parse_args()
    if args.cold:
        for cached in [*ROOT.glob("dlqg_cli/**/*.nbi"), *ROOT.glob("dlqg_cli/**/*.nbc")]:
            cached.unlink()
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
               *(["-n", "0"] if args.serial else ["-n", "auto", "--dist", "loadgroup"]),
               *(["-m", "not slow"] if args.fast else [])]
    load = os.getloadavg()[0]
    start = time.perf_counter()
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    tier = "fast" if args.fast else "all"
    print(done.stdout.strip().splitlines()[-1] if done.stdout.strip() else done.stderr.strip())
    print(f"command: {' '.join(command[1:])}")
    print(f"{tier} tests, {'one process' if args.serial else 'xdist workers'}{', cold numba cache' if args.cold else ''}: "
          f"wall {wall:.0f} s (target {TARGETS[tier]:.0f} s unloaded), CPU {usage.ru_utime + usage.ru_stime:.0f} s, "
          f"load {load:.1f} -> {os.getloadavg()[0]:.1f}")
    sys.exit(done.returncode)


if __name__ == "__main__":
    main()
