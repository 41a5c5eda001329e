"""Whole-product timings, cold start (a new process each time, as a user runs it), targets printed beside them.

Measures, as medians of ``--repeats`` runs:

- ``dlqg run configs/ibm7535_angles.toml`` (1000 runs): total wall time and
  the wall time of each stage (from ``--json``; "start-up" is the rest: the
  interpreter, imports before the first stage, the summary at the end);
- ``dlqg report`` of that run's artifacts, whole process, and once more
  instrumented (see :data:`PHASES`): when the figure process was forked,
  how long this process took to parse and read, the figure process to
  import matplotlib, the figures, and the end (summary files, table, exit);
- ``dlqg --help``;
- with ``--sweep``: the 8 sample times x 3 methods x 200 runs sweep on 2 workers;

and, in the same call, ``python -c "import numpy, h5py"`` as the floor every
process pays, so numbers from a loaded machine can be read as ratios.
Prints ``uptime`` too: the machine is shared.

Run:  python benchmarks/bench_pipeline.py [--repeats 3] [--sweep]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIG = "configs/ibm7535_angles.toml"
SAMPLE_TIMES = "0.03,0.04,0.05,0.06,0.07,0.08,0.09,0.1"
TARGETS = {"run (total)": 4.0, "report (whole process)": 1.0, "--help": 0.3, "sweep 8 T x 3 x 200, -j 2": 8.0}
STAGES = ("optimize", "linearize", "design", "simulate", "simulate (open loop)", "report")

#: Runs `dlqg report` (argv[1:]) with time stamps (seconds since the interpreter started, one line per event)
#: appended to the file in $DLQG_BENCH_STAMPS: the fork of the figure process, the end of reading the
#: artifacts in this process, the end of the imports in whichever process draws, the end of the figures.
PHASES = """
import os, sys, time
T0 = time.monotonic() - time.process_time()  # ~ the interpreter's start (it has used only CPU so far)
log = open(os.environ["DLQG_BENCH_STAMPS"], "a", buffering=1)
def stamp(what):
    log.write(f"{what} {time.monotonic() - T0:.4f}\\n")
import dlqg_cli.report as report, dlqg_cli.report.processes as processes
def after(owner, name, what):
    function = getattr(owner, name)
    def wrapped(*args, **kwargs):
        try:
            return function(*args, **kwargs)
        finally:
            stamp(what)
    setattr(owner, name, wrapped)
start = processes.FigureWorker.start.__func__
processes.FigureWorker.start = classmethod(lambda cls, prepare: (stamp("fork"), start(cls, prepare))[1])
after(report, "collect_inputs", "read")
after(report, "prepare_figures", "imported")
after(report, "draw_figures", "figures")
import atexit
atexit.register(stamp, "exit")
from dlqg_cli.cli import main
sys.argv[0] = "dlqg"
main()
"""


def timed(args: list[str]) -> tuple[float, str]:
    start = time.perf_counter()
    out = subprocess.run(args, check=True, capture_output=True, text=True)
    return time.perf_counter() - start, out.stdout


def dlqg(*args: str) -> list[str]:
    return [sys.executable, "-m", "dlqg_cli", *args]


def report_phases(artifacts: list[str], tmp: Path) -> dict[str, float]:
    """One instrumented `dlqg report`: the phases of :data:`PHASES`, in seconds (a figure process or not)."""
    stamps = tmp / "stamps.txt"
    stamps.unlink(missing_ok=True)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", PHASES, "report", *artifacts, "-o", str(tmp / "report")], check=True,
                   capture_output=True, env=os.environ | {"DLQG_BENCH_STAMPS": str(stamps)})
    total = time.perf_counter() - start
    at = {}
    for line in stamps.read_text().splitlines():
        what, seconds = line.split()
        at.setdefault(what, float(seconds))  # the first of each: "imported" again inside draw_figures
    end = at["figures"]
    if "fork" in at:
        return {"start-up, to the fork": at["fork"], "parse and read (this process)": at["read"] - at["fork"],
                "import matplotlib (figure process)": at["imported"] - at["fork"],
                "figures (2 processes)": end - max(at["imported"], at["read"]), "summary, table and exit": total - end}
    return {"start-up, parse and read": at["read"], "import matplotlib": at["imported"] - at["read"],
            "figures (1 process)": end - at["imported"], "summary, table and exit": total - end}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sweep", action="store_true", help="also time the sample-time sweep (30-60 s)")
    opts = parser.parse_args()
    rows: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        for _ in range(opts.repeats):
            rows.setdefault("floor: python -c 'import numpy, h5py'", []).append(
                timed([sys.executable, "-c", "import numpy, h5py"])[0])
            total, stdout = timed(dlqg("run", CONFIG, "-o", str(out), "--json"))
            seconds = json.loads(stdout)["seconds"]
            rows.setdefault("run (total)", []).append(total)
            rows.setdefault("  start-up and exit", []).append(total - sum(seconds[s] for s in STAGES))
            for stage in STAGES:
                rows.setdefault(f"  {stage}", []).append(seconds[stage])
            artifacts = [str(out / n) for n in ("simulation.h5", "open_loop.h5", "controller.h5", "trajectory.h5")]
            rows.setdefault("report (whole process)", []).append(timed(dlqg("report", *artifacts, "-o",
                                                                             str(Path(tmp) / "report")))[0])
            for phase, seconds in report_phases(artifacts, Path(tmp)).items():
                rows.setdefault(f"  {phase}", []).append(seconds)
            rows.setdefault("--help", []).append(timed(dlqg("--help"))[0])
            if opts.sweep:
                rows.setdefault("sweep 8 T x 3 x 200, -j 2", []).append(timed(dlqg(
                    "sweep", CONFIG, "--sample-times", SAMPLE_TIMES, "--runs", "200", "-j", "2", "-o",
                    str(Path(tmp) / "sweep.h5")))[0])
    floor = statistics.median(rows["floor: python -c 'import numpy, h5py'"])
    print(f"{os.uname().nodename}, {os.cpu_count()} cores; load {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"(1, 5, 15 min); medians of {opts.repeats}")
    print(f"{'what':38s} {'median [s]':>10s} {'min [s]':>8s} {'/ floor':>8s}   target")
    for name, values in rows.items():
        median, target = statistics.median(values), TARGETS.get(name)
        verdict = "" if target is None else f"<= {target:g} s  {'met' if median <= target else 'NOT met'}"
        print(f"{name:38s} {median:10.2f} {min(values):8.2f} {median / floor:8.1f}   {verdict}")


if __name__ == "__main__":
    main()
