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

With ``--as-if-idle`` dlqg is told the load average is 0 (for a baseline
whose report took its two-process path only where a core was idle).
With ``--baseline DIR`` (a checkout of other code, e.g.
``git archive main | tar -x -C /tmp/main``) every row but the instrumented
phases is timed for that code too, alternating with this code in each
repeat (after one warm-up of each: bytecode, numba's cache), and the table
gains its medians and the paired ratio (this / baseline, median of the
per-repeat ratios).

Run:  python benchmarks/bench_pipeline.py [--repeats 3] [--sweep] [--baseline DIR]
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
if os.environ.get("DLQG_BENCH_AS_IF_IDLE"):
    os.getloadavg = lambda: (0.0, 0.0, 0.0)
def stamp(what):
    log.write(f"{what} {time.monotonic() - T0:.4f}\\n")
import dlqg_cli.report as report, dlqg_cli.report.processes as processes
import functools
def after(owner, name, what):
    function = getattr(owner, name)
    @functools.wraps(function)  # its qualified name: pickled by name to the figure process, which has it too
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


#: The repository this script belongs to (its code is "this" code).
ROOT = Path(__file__).resolve().parent.parent


def timed(args: list[str], code: Path = ROOT) -> tuple[float, str]:
    """Wall time and stdout of ``args``, importing dlqg from ``code`` (run from a neutral directory, so the
    current directory cannot shadow it)."""
    start = time.perf_counter()
    out = subprocess.run(args, check=True, capture_output=True, text=True, cwd=tempfile.gettempdir(),
                         env=os.environ | {"PYTHONPATH": str(code)})
    return time.perf_counter() - start, out.stdout


#: Set by ``--as-if-idle``: every dlqg process is told the load average is 0, so that the report takes its
#: two-process path (which it takes only where a second core is idle) on a machine that is not quiet.
AS_IF_IDLE = False
IDLE = ("import os, sys; os.getloadavg = lambda: (0.0, 0.0, 0.0); sys.argv[0] = 'dlqg'; "
        "from dlqg_cli.cli import main; main()")


def dlqg(*args: str) -> list[str]:
    if AS_IF_IDLE:
        return [sys.executable, "-c", IDLE, *args]
    return [sys.executable, "-m", "dlqg_cli", *args]


def report_phases(artifacts: list[str], tmp: Path) -> dict[str, float]:
    """One instrumented `dlqg report`: the phases of :data:`PHASES`, in seconds (a figure process or not)."""
    stamps = tmp / "stamps.txt"
    stamps.unlink(missing_ok=True)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", PHASES, "report", *artifacts, "-o", str(tmp / "report")], check=True,
                   capture_output=True, cwd=tempfile.gettempdir(),
                   env=os.environ | {"DLQG_BENCH_STAMPS": str(stamps), "PYTHONPATH": str(ROOT),
                                    "DLQG_BENCH_AS_IF_IDLE": "1" if AS_IF_IDLE else ""})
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


def one_repeat(code: Path, tmp: Path, rows: dict[str, list[float]], sweep: bool, phases: bool) -> None:
    """Time every row once with dlqg imported from ``code``, appending to ``rows``."""
    out = tmp / "run"
    total, stdout = timed(dlqg("run", str(ROOT / CONFIG), "-o", str(out), "--json"), code)
    seconds = json.loads(stdout)["seconds"]
    rows.setdefault("run (total)", []).append(total)
    rows.setdefault("  start-up and exit", []).append(total - sum(seconds[s] for s in STAGES))
    for stage in STAGES:
        rows.setdefault(f"  {stage}", []).append(seconds[stage])
    artifacts = [str(out / n) for n in ("simulation.h5", "open_loop.h5", "controller.h5", "trajectory.h5")]
    rows.setdefault("report (whole process)", []).append(
        timed(dlqg("report", *artifacts, "-o", str(tmp / "report")), code)[0])
    if phases:
        for phase, value in report_phases(artifacts, tmp).items():
            rows.setdefault(f"  {phase}", []).append(value)
    rows.setdefault("--help", []).append(timed(dlqg("--help"), code)[0])
    if sweep:
        rows.setdefault("sweep 8 T x 3 x 200, -j 2", []).append(timed(dlqg(
            "sweep", str(ROOT / CONFIG), "--sample-times", SAMPLE_TIMES, "--runs", "200", "-j", "2", "-o",
            str(tmp / "sweep.h5")), code)[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sweep", action="store_true", help="also time the sample-time sweep (30-60 s)")
    parser.add_argument("--baseline", type=Path, help="a checkout of other code to time alternately, for ratios")
    parser.add_argument("--as-if-idle", action="store_true",
                        help="tell dlqg the load is 0: the report's two-process path on a busy machine")
    opts = parser.parse_args()
    global AS_IF_IDLE
    AS_IF_IDLE = opts.as_if_idle
    floor_name = "floor: python -c 'import numpy, h5py'"
    rows: dict[str, list[float]] = {}
    base: dict[str, list[float]] = {}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        if opts.baseline is not None:  # warm-up: bytecode and numba's cache of each code, not timed
            one_repeat(ROOT, Path(tmp), {}, False, False)
            one_repeat(opts.baseline.resolve(), Path(tmp), {}, False, False)
        for _ in range(opts.repeats):
            rows.setdefault(floor_name, []).append(timed([sys.executable, "-c", "import numpy, h5py"])[0])
            one_repeat(ROOT, Path(tmp), rows, opts.sweep, True)
            if opts.baseline is not None:
                base.setdefault(floor_name, []).append(rows[floor_name][-1])
                one_repeat(opts.baseline.resolve(), Path(tmp), base, opts.sweep, False)
    floor = statistics.median(rows[floor_name])
    print(f"{os.uname().nodename}, {os.cpu_count()} cores; load (1, 5, 15 min) "
          f"{' '.join(f'{x:.2f}' for x in load_before)} before, {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
          f"after; medians of {opts.repeats}" + (f"; baseline {opts.baseline}" if base else "")
          + ("; as if idle (load average 0 for dlqg)" if AS_IF_IDLE else ""))
    extra = f" {'baseline':>9s} {'ratio':>6s}" if base else ""
    print(f"{'what':38s} {'median [s]':>10s} {'min [s]':>8s} {'/ floor':>8s}{extra}   target")
    for name, values in rows.items():
        median, target = statistics.median(values), TARGETS.get(name)
        verdict = "" if target is None else f"<= {target:g} s  {'met' if median <= target else 'NOT met'}"
        paired = ""
        if base:
            if name in base and name != floor_name:
                ratio = statistics.median(a / b for a, b in zip(values, base[name]))
                paired = f" {statistics.median(base[name]):9.2f} {ratio:6.2f}"
            else:
                paired = f" {'':9s} {'':6s}"
        print(f"{name:38s} {median:10.2f} {min(values):8.2f} {median / floor:8.1f}{paired}   {verdict}")


if __name__ == "__main__":
    main()
