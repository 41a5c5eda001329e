"""`dlqg optimize` against CasADi + IPOPT on the paper's case, whole processes.

Both solve the IBM 7535 B 04 time-optimal problem of configs/ibm7535_angles.toml
(N intervals, 10 RK4 steps each, |u| <= (25, 9) N m, rest to rest from 0 to
(2.5, 0, 0, 0)). CasADi's transcription is the usual one: multiple shooting,
one interval's 10 RK4 steps as a Function, ``map`` over the N intervals,
``expand`` to SX, IPOPT with its defaults, the input bounds and the continuity
and terminal equalities as constraints, a bang-bang initial guess of the same
duration as the slow linear estimate. Each solver runs as a fresh process
(interpreter start, imports, solve) from bytecode, as an installed package
runs (an untimed first run fills a private bytecode cache), ``repeat`` times;
the medians are compared and the ratio printed (wall and CPU time: on a shared machine the
CPU time is the steadier measure), with t_f of both (they must agree to 1e-6).

Beside them: the target in seconds (dlqg's whole process at most 0.8 x
CasADi's at N = 20 and N = 100) and the floor of any process that writes the
artifact, ``python -c "import numpy, h5py"`` (interpreter start and the two
imports; no solve), timed alike: a target below the floor is unreachable by
any solver inside such a process. The floor with ``scipy.optimize`` added
(which the fixed-sample-time, quadratic and state-bound solves load; the
time-optimal search on a fixed grid needs numpy alone) is printed too; then the
command line's own libraries (typer, the pydantic it loads to invoke a command,
rich), and those with numba's compiled RK4 loop loaded (numba initialises its
CPU target on the first compiled function, ~0.5 s). Each engine's floor (the
CLI's libraries; with numba's loop for the compiled engine) plus a warm
in-process solve with it (no import, no load) is the least a ``dlqg optimize``
process solving with that engine can take: a target below both is out of this
solver's reach, and a target below the CLI's libraries alone out of any
solver's. ``dlqg optimize`` itself integrates with numpy up to 250 RK4 steps a
trajectory (N = 20 here) and with the compiled loop above (N = 100).

casadi is imported only here (``pip install casadi``); it is no dependency of dlqg.

    python benchmarks/bench_optimize_casadi.py            # N = 20 and 100, 5 repeats
    python benchmarks/bench_optimize_casadi.py 20 --repeat 9
    python benchmarks/bench_optimize_casadi.py --before-tree /tmp/baseline   # also that tree's dlqg

With ``--before-tree`` the ``dlqg optimize`` of another checked-out tree (its
``dlqg_cli`` first on ``PYTHONPATH``) is timed in the same rounds, so a change
is timed against the baseline under the same load.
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
CONFIG = ROOT / "configs" / "ibm7535_angles.toml"

CASADI_CHILD = r"""
import json, sys, time
import casadi as ca
N = int(sys.argv[1]); S = 10
l1, lc2, m2, I1, I2 = 0.4, 0.161, 21.0, 1.6, 0.273   # configs/ibm7535_angles.toml, no gravity or friction
x = ca.SX.sym("x", 4); u = ca.SX.sym("u", 2)
c2, s2 = ca.cos(x[1]), ca.sin(x[1])
M22 = m2 * lc2**2 + I2
M12 = m2 * l1 * lc2 * c2 + M22
M11 = I1 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + I2
h = m2 * l1 * lc2 * s2
r1 = u[0] + h * x[3] * (x[3] + 2 * x[2])
r2 = u[1] - h * x[2] ** 2
det = M11 * M22 - M12**2
f = ca.Function("f", [x, u], [ca.vertcat(x[2], x[3], (M22 * r1 - M12 * r2) / det, (-M12 * r1 + M11 * r2) / det)])
T = ca.MX.sym("T"); X = ca.MX.sym("X", 4); U = ca.MX.sym("U", 2)
dt = T / S
xk = X
for _ in range(S):
    k1 = f(xk, U); k2 = f(xk + dt / 2 * k1, U); k3 = f(xk + dt / 2 * k2, U); k4 = f(xk + dt * k3, U)
    xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
F = ca.Function("F", [X, U, T], [xk]).expand()
Fm = F.map(N)
opti = ca.Opti()
Xs = opti.variable(4, N + 1); Us = opti.variable(2, N); tf = opti.variable()
opti.minimize(tf)
opti.subject_to(Xs[:, 1:] == Fm(Xs[:, :-1], Us, ca.repmat(tf / N, 1, N)))
opti.subject_to(Xs[:, 0] == ca.DM([0, 0, 0, 0])); opti.subject_to(Xs[:, -1] == ca.DM([2.5, 0, 0, 0]))
opti.subject_to(opti.bounded(-25, Us[0, :], 25)); opti.subject_to(opti.bounded(-9, Us[1, :], 9))
opti.subject_to(tf >= 0.1)
t0 = 2.0   # about the slow linear estimate dlqg starts from (2.06 s)
import numpy as np
sign = np.where(np.arange(N) + 0.5 < N / 2, 1.0, -1.0)
opti.set_initial(Us, np.vstack([25 * sign, 9 * sign])); opti.set_initial(tf, t0)
opti.set_initial(Xs, np.outer([1.25, 0, 0, 0], np.ones(N + 1)))
opti.solver("ipopt", {"print_time": False}, {"print_level": 0, "sb": "yes"})
sol = opti.solve()
print(json.dumps({"t_f": float(sol.value(tf)), "iterations": int(sol.stats()["iter_count"])}))
"""


CPU: dict[str, list[float]] = {}


def run(cmd: list[str], who: str, tree: Path | None = None) -> tuple[float, str]:
    """Wall time of one process (with ``tree``'s package first on the path); its CPU time
    (user + system) is appended to CPU[who]."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(tree)] + [p for p in [env.get("PYTHONPATH")] if p])
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    CPU.setdefault(who, []).append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(cmd[:3])} failed:\n{out.stderr[-2000:]}")
    return wall, out.stdout


def dlqg_once(N: int, tmp: Path, tree: Path | None = None, who: str = "dlqg") -> tuple[float, float]:
    exe = str(Path(sys.executable).with_name("dlqg"))
    wall, out = run([exe, "optimize", str(CONFIG), "--set", f"trajectory.segments={N}", "-o",
                     str(tmp / f"{who}{N}.h5"), "--json"], f"{who}{N}", tree)
    return wall, float(json.loads(out)["final_time"])


# numba's first compiled function in a process initialises its CPU target (typing registries,
# scipy.linalg for BLAS) before it loads anything from the cache: the compiled RK4 loop's cost
# what the command line loads beside numpy and h5py: typer (with the pydantic it imports to
# invoke a command) and rich, fixed by the product's dependencies
CLI_FLOOR = "import numpy, h5py, typer, pydantic, rich.console\n"
NUMBA_FLOOR = (CLI_FLOOR +
               "from dlqg_cli.models import TwoLink\n"
               "from dlqg_cli.models.compiled import kernels_of\n"
               "kernels_of(TwoLink())\n"
               "import dlqg_cli.optimize.rk4map\n")

# The in-process solve, warm (a second solve in one process: no import, no load), with each
# engine whatever the trajectory's length (the optimiser picks numpy for at most
# engine._COMPILE_ABOVE_STEPS RK4 steps; the command line solves with the engine it picks)
WARM_SOLVE = r"""
import json, sys, time
import dlqg_cli.optimize.engine as engine
from dlqg_cli.models import TwoLink
from dlqg_cli.optimize import OptimizeProblem, optimize
N = int(sys.argv[1])
p = OptimizeProblem(objective="time", x_initial=[0, 0, 0, 0], x_final=[2.5, 0, 0, 0], u_max=[25, 9], segments=N)
out = {}
for name, above in (("compiled", 0), ("numpy", 10**12)):
    engine._COMPILE_ABOVE_STEPS = above
    optimize(TwoLink(), p)
    t = time.perf_counter()
    r = optimize(TwoLink(), p)
    out[name] = time.perf_counter() - t
    assert r.info["engine"]["compiled"] == (name == "compiled")
print(json.dumps(out))
"""


def floor_once() -> tuple[float, float, float, float]:
    """Wall times of the bare floor, of the floor with the optimiser's scipy.optimize (~0.7 s of
    CPU), of the command line's libraries, and of those with numba's compiled RK4 loop loaded."""
    wall, _ = run([sys.executable, "-c", "import numpy, h5py"], "floor")
    with_scipy, _ = run([sys.executable, "-c", "import numpy, h5py, scipy.optimize"], "floor+scipy")
    cli, _ = run([sys.executable, "-c", CLI_FLOOR], "floor+cli")
    with_numba, _ = run([sys.executable, "-c", NUMBA_FLOOR], "floor+numba", ROOT)
    return wall, with_scipy, cli, with_numba


def warm_solve(N: int) -> dict[str, float]:
    """Seconds of one warm in-process solve on N intervals, by engine (median of three children)."""
    runs = [json.loads(run([sys.executable, "-c", WARM_SOLVE, str(N)], "warm", ROOT)[1]) for _ in range(3)]
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


TARGET = {20: 0.8, 100: 0.8}  # dlqg's whole process <= this x CasADi+IPOPT's


def casadi_once(N: int) -> tuple[float, float]:
    wall, out = run([sys.executable, "-c", CASADI_CHILD, str(N)], f"casadi{N}")
    return wall, json.loads(out.strip().splitlines()[-1])["t_f"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("N", nargs="*", type=int, default=[20, 100])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--before-tree", type=Path, help="a checked-out tree whose dlqg optimize is timed too")
    args = ap.parse_args()
    from importlib.metadata import PackageNotFoundError, version

    try:  # the reference's time depends on its release (docs/performance.md)
        casadi = f"casadi {version('casadi')}"
    except PackageNotFoundError:
        casadi = "casadi not installed"
    print(f"IBM 7535 time-optimal, whole process, median of {args.repeat} (alternating; "
          f"load {os.getloadavg()[0]:.1f}, {os.cpu_count()} cores; {casadi})")
    with tempfile.TemporaryDirectory() as d, tempfile.TemporaryDirectory() as bytecode:
        # Every child runs as an installed package does, from bytecode: pip compiles a package's
        # modules when it installs them (casadi's, numpy's, typer's), but a tree run from source (an
        # editable install, --before-tree) compiles its own on import, and with
        # PYTHONDONTWRITEBYTECODE set in every process again (about 0.1 s for dlqg's modules: a cost
        # of the checkout, not of the command). The children keep their bytecode in a private
        # cache, never in a tree, which an untimed first run of each command fills.
        os.environ.pop("PYTHONDONTWRITEBYTECODE", None)
        os.environ["PYTHONPYCACHEPREFIX"] = bytecode
        for N in args.N:
            ours, theirs, tf_ours, tf_theirs, floor = [], [], [], [], []
            floor_scipy, floor_cli, floor_numba, before = [], [], [], []
            # untimed: fills the bytecode cache (and the file cache) for every command timed below
            floor_once(), dlqg_once(N, Path(d), ROOT), casadi_once(N)
            if args.before_tree is not None:
                dlqg_once(N, Path(d), args.before_tree, "before")
            CPU.clear()
            for _ in range(args.repeat):  # alternate, so that load changes hit both alike
                w, w_scipy, w_cli, w_numba = floor_once()
                floor.append(w)
                floor_scipy.append(w_scipy)
                floor_cli.append(w_cli)
                floor_numba.append(w_numba)
                w, t = dlqg_once(N, Path(d), ROOT)
                ours.append(w)
                tf_ours.append(t)
                if args.before_tree is not None:
                    before.append(dlqg_once(N, Path(d), args.before_tree, "before")[0])
                w, t = casadi_once(N)
                theirs.append(w)
                tf_theirs.append(t)
            a, b = statistics.median(ours), statistics.median(theirs)
            ca, cb = statistics.median(CPU[f"dlqg{N}"]), statistics.median(CPU[f"casadi{N}"])
            print(f"N = {N:3d}: wall dlqg {a:5.2f} s, CasADi+IPOPT {b:5.2f} s, ratio {a / b:4.2f};  "
                  f"CPU {ca:5.2f} s vs {cb:5.2f} s, ratio {ca / cb:4.2f};  "
                  f"t_f {tf_ours[0]:.9f} vs {tf_theirs[0]:.9f} (|diff| {abs(tf_ours[0] - tf_theirs[0]):.1e})")
            if before:
                w0, c0 = statistics.median(before), statistics.median(CPU[f"before{N}"])
                print(f"         the tree before: wall {w0:5.2f} s (ratio {w0 / b:4.2f}), CPU {c0:5.2f} s; "
                      f"this tree / before: wall {a / w0:4.2f}, CPU {ca / c0:4.2f}")
            f, cf = statistics.median(floor), statistics.median(CPU["floor"])
            fs, cfs = statistics.median(floor_scipy), statistics.median(CPU["floor+scipy"])
            fc, fn = statistics.median(floor_cli), statistics.median(floor_numba)
            floors = (f"floor (python -c 'import numpy, h5py') wall {f:5.2f} s, CPU {cf:5.2f} s; "
                      f"with scipy.optimize wall {fs:5.2f} s, CPU {cfs:5.2f} s; "
                      f"with the CLI's typer, pydantic, rich wall {fc:5.2f} s; "
                      f"and numba's compiled RK4 loop loaded wall {fn:5.2f} s")
            warm = warm_solve(N)
            # the least a command-line process can take that solves with an engine: its floor
            # (the CLI's libraries, and numba's loop for the compiled engine) plus a warm solve
            least = {"compiled": fn + warm["compiled"], "numpy": fc + warm["numpy"]}
            if N in TARGET:
                k = TARGET[N]
                reachable = min(least.values()) <= k * b
                verdict = ("met" if a <= k * b else
                           "NOT met, and below the floor of the command line's libraries: unreachable by any "
                           "solver" if fc > k * b else
                           "NOT met" + ("" if reachable else ", and below floor + warm solve of either "
                                                             "engine: unreachable by this solver"))
                print(f"         target {k:.2f} x CasADi = wall {k * b:5.2f} s (CPU {k * cb:5.2f} s): {verdict}")
            print(f"         {floors}")
            print(f"         warm in-process solve: compiled engine {warm['compiled']:5.3f} s, numpy engine "
                  f"{warm['numpy']:5.3f} s; floor + warm solve: compiled {least['compiled']:5.2f} s, "
                  f"numpy {least['numpy']:5.2f} s")


if __name__ == "__main__":
    main()
