"""The optimize package's shape: its modules import one another without circles.

Every relative import counts, also those inside functions and under ``TYPE_CHECKING``:
a circle there still ties the modules' designs together.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import dlqg_cli

PACKAGE = Path(dlqg_cli.__file__).resolve().parent


def _module(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, name: str) -> set[str]:
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = package.split(".")
            base = base[: len(base) - node.level + 1]
            target = ".".join(base + ([node.module] if node.module else []))
            out.add(target)
            out.update(f"{target}.{a.name}" for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("dlqg_cli"):
            out.add(node.module)
    return out


def _graph(subpackages: tuple[str, ...]) -> dict[str, set[str]]:
    files = {_module(p): p for sub in subpackages for p in (PACKAGE / sub).glob("*.py")}
    return {name: {t for t in _imports(path, name) if t in files and t != name} for name, path in files.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(u: str) -> list[str] | None:
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if v not in state and (found := visit(v)):
                return found
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(graph):
        if u not in state and (found := visit(u)):
            return found
    return None


def test_optimize_and_models_import_without_circles():
    graph = _graph(("optimize", "models"))
    # the package __init__ re-exports its modules: an edge into it is an edge into all of them
    for name in graph:
        graph[name] = {t for t in graph[name] if t not in ("dlqg_cli.optimize", "dlqg_cli.models")}
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_importing_optimize_leaves_scipy_optimize_to_the_solve():
    # import scipy.optimize takes about half a second: a process pays for it only when it solves
    import subprocess
    import sys

    code = ("import sys, dlqg_cli.optimize, dlqg_cli.equilibrium, dlqg_cli.pipeline\n"
            "from dlqg_cli.optimize import optimize\n"
            "print('scipy.optimize' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=PACKAGE.parent)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "False"


@pytest.mark.slow
def test_short_time_optimal_solve_on_fixed_grid_loads_neither_scipy_nor_numba():
    # the time-optimal search on a fixed grid without state bounds solves with numpy alone (its
    # own SQP), and 200 RK4 steps a trajectory with numpy's RK4: a whole `dlqg optimize` of the
    # IBM robot pays neither scipy's import (~0.5 s) nor numba's start-up (~0.8 s)
    import subprocess
    import sys

    code = ("import sys\n"
            "from dlqg_cli.models import TwoLink\n"
            "from dlqg_cli.optimize import OptimizeProblem, optimize\n"
            "P = OptimizeProblem(objective='time', x_initial=[0.0] * 4, x_final=[2.5, 0.0, 0.0, 0.0],\n"
            "                    u_max=[25.0, 9.0], segments=20, substeps=10)\n"
            "r = optimize(TwoLink(), P)\n"
            "print(r.converged, r.info['engine']['compiled'], *(m in sys.modules for m in ('scipy', 'numba')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=PACKAGE.parent)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "True False False False"


# The package's size: what it holds is essential (the RK4 map and its exact derivatives, the
# adjoint sweep, the KKT certificate, the switch-time refinement, the scaling, the memory estimate
# of its arrays); a module over 400 lines, or the whole growing past this, is a design to split
# or a patch to question.
_MODULE_LINES = 400
_PACKAGE_LINES = 2531


def test_optimize_is_small():
    sizes = {p.name: len(p.read_text().splitlines()) for p in (PACKAGE / "optimize").glob("*.py")}
    assert max(sizes.values()) <= _MODULE_LINES, sizes
    assert sum(sizes.values()) <= _PACKAGE_LINES, sum(sizes.values())
