"""Sweep timings, whole processes (cold start, as a user or a CI job runs them).

1. The IBM sweep, 8 sample times x 3 methods x 200 runs, ``-j 2``: this tree
   against a baseline revision (``--baseline REV``, exported with ``git
   archive``), interleaved, medians. Target: no slower than the baseline,
   8 s on 2 cores.
2. A 2-key grid, 16 points x 3 methods x 1000 runs: ``--scheduler local:2``
   (a Dask LocalCluster) against the local pool ``-j 2``. Target: within 1.2x.
3. Resume: the sweep of 1. killed with SIGKILL once half of its (point,
   method) results are checkpointed, then ``--resume``: its time against a
   whole run. Target: about 0.5.
4. Ctrl-C: SIGINT to the process group of a running ``-j 2`` sweep; the time
   until it has exited. Target: < 2 s.

Every number is printed with the load average beside it (the machine is shared).

Run:  python benchmarks/bench_sweep.py [--baseline REV] [--repeats 3] [--only 1,2,3,4]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
IBM = str(ROOT / "configs" / "ibm7535_angles.toml")
SAMPLE_TIMES = "0.03,0.04,0.05,0.06,0.07,0.08,0.09,0.1"
SWEEP = ["sweep", IBM, "--sample-times", SAMPLE_TIMES, "--runs", "200"]
GRID = ["sweep", IBM, "--grid", "trajectory.sample_time=0.03,0.04,0.05,0.06,0.07,0.08,0.09,0.1",
        "--grid", "cost.R0=[0.1,0.1],[1.0,1.0]", "--runs", "1000"]


def load() -> str:
    return "load " + " ".join(f"{v:.1f}" for v in os.getloadavg())


def start(args: list[str], tree: Path | None = None) -> subprocess.Popen:
    env = dict(os.environ)
    if tree is not None:  # the baseline's package, run from its own directory so it shadows this one
        env["PYTHONPATH"] = str(tree)
    return subprocess.Popen([sys.executable, "-m", "dlqg_cli", *args], cwd=tree or ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def timed(args: list[str], tree: Path | None = None) -> float:
    t = time.perf_counter()
    proc = start(args, tree)
    _, err = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed: {err[-2000:]}")
    return time.perf_counter() - t


def records(out: Path) -> int:
    return len(list(out.with_name(out.name + ".checkpoint").glob("p*.json")))


def bench_ibm(tmp: Path, baseline: str, repeats: int) -> None:
    tree = tmp / "baseline"
    tree.mkdir()
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", baseline], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    new, old = [], []
    for r in range(repeats):
        old.append(timed([*SWEEP, "-j", "2", "-o", str(tmp / f"old{r}.h5")], tree))
        new.append(timed([*SWEEP, "-j", "2", "-o", str(tmp / f"new{r}.h5")]))
    mo, mn = statistics.median(old), statistics.median(new)
    print(f"1. IBM 8 T x 3 x 200, -j 2:  baseline {baseline} {mo:6.2f} s, this tree {mn:6.2f} s, "
          f"ratio {mn / mo:.2f} (target <= 1; 8 s on 2 cores)   [{load()}; runs {old} / {new}]")


def bench_dask(tmp: Path, repeats: int) -> None:
    pool, dask = [], []
    for r in range(repeats):
        pool.append(timed([*GRID, "-j", "2", "-o", str(tmp / f"pool{r}.h5")]))
        dask.append(timed([*GRID, "--scheduler", "local:2", "-o", str(tmp / f"dask{r}.h5")]))
    mp, md = statistics.median(pool), statistics.median(dask)
    print(f"2. 16 points x 3 x 1000: pool -j 2 {mp:6.2f} s, --scheduler local:2 {md:6.2f} s, ratio {md / mp:.2f} "
          f"(target <= 1.2)   [{load()}]")


def bench_resume(tmp: Path, repeats: int) -> None:
    full, resumed = [], []
    for r in range(repeats):
        full.append(timed([*SWEEP, "-j", "2", "-o", str(tmp / f"full{r}.h5")]))
        out = tmp / f"killed{r}.h5"
        proc = start([*SWEEP, "-j", "2", "-o", str(out)])
        while proc.poll() is None and records(out) < 12:  # half of the 24 (point, method) results
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        resumed.append(timed([*SWEEP, "-j", "2", "--resume", "-o", str(out)]))
    mf, mr = statistics.median(full), statistics.median(resumed)
    print(f"3. resume after kill -9 at 50 %: full {mf:6.2f} s, resume {mr:6.2f} s, ratio {mr / mf:.2f} "
          f"(target about 0.5)   [{load()}]")


def bench_interrupt(tmp: Path, repeats: int) -> None:
    stops = []
    for r in range(repeats):
        out = tmp / f"int{r}.h5"
        proc = start([*SWEEP, "-j", "2", "-o", str(out)])
        while proc.poll() is None and records(out) < 3:
            time.sleep(0.01)
        t = time.perf_counter()
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate()
        stops.append(time.perf_counter() - t)
        assert proc.returncode == 130 and len(err.strip().splitlines()[-1:]) == 1, err
    print(f"4. Ctrl-C of a -j 2 sweep: stopped in {statistics.median(stops):.2f} s (median; all {[round(s, 2) for s in stops]}; "
          f"target < 2 s)   [{load()}]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="main", help="git revision to compare against in 1. (default: main)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default="1,2,3,4")
    a = ap.parse_args()
    only = {int(x) for x in a.only.split(",")}
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as t:
        tmp = Path(t)
        print(f"machine: {os.cpu_count()} cores, {load()}")
        if 1 in only:
            bench_ibm(tmp, a.baseline, a.repeats)
        if 2 in only:
            bench_dask(tmp, a.repeats)
        if 3 in only:
            bench_resume(tmp, a.repeats)
        if 4 in only:
            bench_interrupt(tmp, a.repeats)


if __name__ == "__main__":
    main()
