"""The optimize stage before and after a change, in one process: IBM 7535 t_f and solve times.

The package of the baseline, either ``dlqg_cli/`` of a checked-out tree
(``--before-tree``, e.g. a ``git worktree add --detach`` of main) or the git
revision ``--before`` (default ``main``, extracted with ``git archive``), is
copied into a temporary directory under another name (``dlqg_before``; every
import inside the package is relative, so it runs unchanged) and imported
beside the working tree's ``dlqg_cli``. The problem is the one of
configs/ibm7535_angles.toml (its initial and final state, input bounds and
substeps; the model's default parameters are the IBM 7535's). Each N is
solved by both, alternating, ``--repeat`` times; the best wall time of each
is shown with t_f of both and their difference (a change that keeps the
solver's iterates keeps t_f to the last bit).

    PYTHONPATH=$PWD python benchmarks/bench_optimize_before_after.py
    PYTHONPATH=$PWD python benchmarks/bench_optimize_before_after.py 20 100 1000 --repeat 3 --before e6619c9
    PYTHONPATH=$PWD python benchmarks/bench_optimize_before_after.py --before-tree /tmp/baseline
"""

from __future__ import annotations

import argparse
import importlib
import os
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
_TRAJ = tomllib.loads((ROOT / "configs" / "ibm7535_angles.toml").read_text())["trajectory"]
X0, XF, UMAX, SUBSTEPS = _TRAJ["x_initial"], _TRAJ["x_final"], _TRAJ["u_max"], _TRAJ["substeps"]


def extract(revision: str, into: Path) -> str:
    """``dlqg_cli/`` at ``revision`` as the package ``dlqg_before`` under ``into``; its name."""
    archive = subprocess.run(["git", "archive", "--format=tar", revision, "dlqg_cli"], cwd=ROOT,
                             capture_output=True, check=True).stdout
    tar = into / "before.tar"
    tar.write_bytes(archive)
    with tarfile.open(tar) as t:
        t.extractall(into, filter="data")
    (into / "dlqg_cli").rename(into / "dlqg_before")
    sys.path.insert(0, str(into))
    return "dlqg_before"


def copy_tree(tree: Path, into: Path) -> str:
    """``dlqg_cli/`` of the checked-out ``tree`` as the package ``dlqg_before`` under ``into``."""
    shutil.copytree(tree / "dlqg_cli", into / "dlqg_before", ignore=shutil.ignore_patterns("__pycache__"))
    sys.path.insert(0, str(into))
    return "dlqg_before"


def solver(package: str):
    models = importlib.import_module(f"{package}.models")
    opt = importlib.import_module(f"{package}.optimize")
    model = models.TwoLink()

    def solve(N: int):
        P = opt.OptimizeProblem(objective="time", x_initial=X0, x_final=XF, u_max=UMAX, segments=N,
                                substeps=SUBSTEPS)
        t = time.perf_counter()
        r = opt.optimize(model, P)
        return time.perf_counter() - t, r

    return solve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("N", nargs="*", type=int, default=[10, 15, 20, 40, 100, 1000])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--before", default="main", help="git revision to compare this tree with")
    ap.add_argument("--before-tree", type=Path, help="a checked-out tree to compare with (wins over --before)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        if args.before_tree is not None:
            before, label = solver(copy_tree(args.before_tree, Path(d))), str(args.before_tree)
        else:
            before, label = solver(extract(args.before, Path(d))), args.before
        after = solver("dlqg_cli")
        print(f"IBM 7535 time-optimal, in process, best of {args.repeat} (alternating; "
              f"load {os.getloadavg()[0]:.1f}, {os.cpu_count()} cores); before = {label}")
        print("    N   t_f before            t_f after             |diff|    before/s  after/s  ratio  converged")
        for N in args.N:
            walls = {"before": [], "after": []}
            res = {}
            for _ in range(args.repeat):
                for name, solve in (("before", before), ("after", after)):
                    w, r = solve(N)
                    walls[name].append(w)
                    res[name] = r
            b, a = res["before"], res["after"]
            wb, wa = min(walls["before"]), min(walls["after"])
            print(f"{N:5d}   {b.final_time!r:20s}  {a.final_time!r:20s}  {abs(a.final_time - b.final_time):.1e}  "
                  f"{wb:8.3f}  {wa:7.3f}  {wa / wb:5.2f}  {b.converged}/{a.converged}", flush=True)


if __name__ == "__main__":
    main()
