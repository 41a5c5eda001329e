"""Same config and seed, the same bits: whatever the process split, the BLAS thread count, the import order.

The one thread-sensitive computation found is the optimiser's: scipy's bundled
OpenBLAS rounds ``dtpmv`` (used by scipy's solvers) differently when it runs
threaded, so the optimiser runs under :func:`dlqg_cli.blas.single_thread_blas`
(linearize, design and simulate gave the same bits at 1, 2 and 8 BLAS threads).
These tests run in subprocesses: thread counts and which libraries are loaded
are process state.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
IBM = str(ROOT / "configs" / "ibm7535_angles.toml")
LTI = str(ROOT / "configs" / "lti_double_integrator.toml")
RUNS = "32"  # one block of 64 runs is drawn whatever the count: 32 exercises every stage
ARTIFACTS = ("trajectory.h5", "linear.h5", "controller.h5", "simulation.h5")


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    return {**env, **extra}


def _cli(args: list[str], *, prelude: str = "", env: dict[str, str] | None = None) -> None:
    """Run the console script's main() in a fresh interpreter, after *prelude* (Python code)."""
    code = f"{prelude}\nimport sys\nfrom dlqg_cli.cli import main\nsys.argv = ['dlqg'] + {args!r}\nmain()"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env or _env(), cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]


def _datasets(path: Path) -> dict[str, np.ndarray]:
    found: dict[str, np.ndarray] = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda name, obj: found.__setitem__(name, obj[()]) if isinstance(obj, h5py.Dataset) else None)
    return found


def _assert_same_bits(a: Path, b: Path, what: str) -> None:
    for name in ARTIFACTS:
        da, db = _datasets(a / name), _datasets(b / name)
        assert sorted(da) == sorted(db), f"{what}: {name} has other datasets"
        differ = {}
        for key, x in da.items():
            y = db[key]
            if not np.array_equal(x, y, equal_nan=np.asarray(x).dtype.kind in "fc"):
                differ[key] = (float(np.nanmax(np.abs(x - y))) if np.asarray(x).dtype.kind in "fc"
                               and np.shape(x) == np.shape(y) else "different")
        assert not differ, f"{what}: {name} differs (max |diff|): {differ}"


@pytest.mark.slow
def test_run_and_stages_at_other_blas_threads_and_import_order_give_the_same_bits(tmp_path):
    # `dlqg run` in one process, BLAS at the machine's default thread count ...
    one = tmp_path / "run"
    _cli(["run", IBM, "--runs", RUNS, "-o", str(one)])
    # ... against the stages in separate processes: optimize and linearize with one BLAS and
    # OpenMP thread and scipy.optimize imported first, design and simulate with 4 BLAS threads
    # (a bigger machine; OpenBLAS caps its environment variable at the cores, threadpoolctl does not)
    split = tmp_path / "stages"
    split.mkdir()
    one_thread, early = _env(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1"), "import scipy.optimize"
    four = "import scipy.linalg, threadpoolctl\nthreadpoolctl.threadpool_limits(4, user_api='blas')"
    _cli(["optimize", IBM, "-o", str(split / "trajectory.h5")], prelude=early, env=one_thread)
    _cli(["linearize", IBM, str(split / "trajectory.h5"), "-o", str(split / "linear.h5")], env=one_thread)
    _cli(["design", IBM, str(split / "linear.h5"), "-o", str(split / "controller.h5")], prelude=four)
    _cli(["simulate", IBM, str(split / "controller.h5"), "--runs", RUNS, "-o", str(split / "simulation.h5")],
         prelude=four)
    _assert_same_bits(one, split, "dlqg run vs the stages as separate processes at 1 and 4 BLAS threads")


_OVERLAP = """
import json, sys, threading, numpy as np, threadpoolctl
import scipy.linalg  # scipy's OpenBLAS too (the optimiser loads it only when it solves): the limit reaches both
from dlqg_cli.config import load_config
from dlqg_cli.pipeline import optimize_problem
from dlqg_cli.optimize import optimize

# two BLAS threads whatever the core count (OpenBLAS caps its environment variable at the cores)
threadpoolctl.ThreadpoolController().select(user_api="blas").limit(limits=2)
counts = lambda: [lib["num_threads"] for lib in threadpoolctl.threadpool_info() if lib["user_api"] == "blas"]
before = counts()
cfg = load_config(sys.argv[1])
model, problem = cfg.design_model(), optimize_problem(cfg)
serial = optimize(model, problem).u
# a fixed interleaving, no timing: A is inside optimize when B enters; A finishes while B waits
a_in, b_in, a_done, out = threading.Event(), threading.Event(), threading.Event(), {}
def wait_for(mine, other):
    def progress(_):
        if not mine.is_set():
            mine.set()
            other.wait()
    return progress
def run_a():
    out["a"] = optimize(model, problem, progress=wait_for(a_in, b_in)).u
    a_done.set()
def run_b():
    out["b"] = optimize(model, problem, progress=wait_for(b_in, a_done)).u
ta = threading.Thread(target=run_a)
ta.start()
a_in.wait()
tb = threading.Thread(target=run_b)
tb.start()
ta.join()
tb.join()
print(json.dumps([before, counts(), [float(np.max(np.abs(out[k] - serial))) for k in "ab"],
                  [bool(np.array_equal(out[k], serial)) for k in "ab"]]))
"""


@pytest.mark.slow
def test_concurrent_optimizations_give_the_serial_bits_and_restore_blas():
    # A dask worker with several threads, or a user's thread pool, runs optimize() concurrently.
    # The BLAS thread count is process-wide: the pin must hold until the last optimisation leaves
    # (else B finishes with two threads: other bits) and then restore the count (else: one thread left).
    out = subprocess.run([sys.executable, "-c", _OVERLAP, LTI], capture_output=True, text=True, env=_env(),
                         cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    before, after, diffs, same = json.loads(out.stdout.strip().splitlines()[-1])
    assert same == [True, True], f"concurrent optimize() differs from the serial one by {diffs}"
    assert after == before == [2] * len(before)


_LATE = """
import json, sys, threadpoolctl
import numpy  # numpy's OpenBLAS only
assert "scipy.linalg" not in sys.modules
threadpoolctl.ThreadpoolController().select(user_api="blas").limit(limits=2)
from dlqg_cli.blas import single_thread_blas
counts = lambda: {lib["filepath"]: lib["num_threads"] for lib in threadpoolctl.threadpool_info()
                  if lib["user_api"] == "blas"}
with single_thread_blas():
    import scipy.optimize  # what the optimiser imports, here inside the pin
    inside = counts()
print(json.dumps([len(inside), sorted(set(inside.values())), sorted(set(counts().values()))]))
"""


@pytest.mark.slow
def test_pin_reaches_scipys_blas_even_when_scipy_loads_inside_it():
    # scipy's OpenBLAS is a library of its own, loaded with scipy.linalg: a limit applied before
    # it is loaded does not reach it (what a lazy `import scipy.optimize` in the optimiser did)
    out = subprocess.run([sys.executable, "-c", _LATE], capture_output=True, text=True, env=_env(), cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    libraries, inside, after = json.loads(out.stdout.strip().splitlines()[-1])
    assert libraries >= 2 and inside == [1] and after == [2]


_NUMPY_ONLY = """
import json, sys, threadpoolctl
import numpy
threadpoolctl.ThreadpoolController().select(user_api="blas").limit(limits=2)
from dlqg_cli.blas import single_thread_blas
counts = lambda: sorted({lib["num_threads"] for lib in threadpoolctl.threadpool_info() if lib["user_api"] == "blas"})
with single_thread_blas(scipy=False):
    inside = counts()
print(json.dumps([inside, counts(), "scipy.linalg" in sys.modules]))
"""


@pytest.mark.slow
def test_a_numpy_only_pin_pins_numpys_blas_and_leaves_scipy_unloaded():
    # the time-optimal search on a fixed grid uses numpy alone: it need not pay scipy.linalg's import
    out = subprocess.run([sys.executable, "-c", _NUMPY_ONLY], capture_output=True, text=True, env=_env(), cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    inside, after, scipy_loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert inside == [1] and after == [2] and not scipy_loaded


class _FakeLib:
    """A BLAS library as threadpoolctl's controller shows it, at two threads; ``fail``: it refuses one."""

    def __init__(self, name: str, fail: bool = False):
        self.n, self.filepath, self.fail = 2, name, fail

    def get_num_threads(self):
        return self.n

    def set_num_threads(self, n):
        if self.fail and n == 1:
            raise RuntimeError("refused")
        self.n = n


def _fake_blas(monkeypatch, loaded: list, scipys: tuple = ()):
    """dlqg_cli.blas, seeing the libraries ``loaded``; loading scipy's adds ``scipys`` to them."""
    import threadpoolctl

    import dlqg_cli.blas as blas

    class Controller:
        def select(self, **kw):
            return type("Selection", (), {"lib_controllers": list(loaded)})()

    monkeypatch.setattr(threadpoolctl, "ThreadpoolController", Controller)
    monkeypatch.setattr(blas, "_load_blas_libraries", lambda: loaded.extend(x for x in scipys if x not in loaded))
    return blas


def test_a_pin_entered_inside_a_numpy_only_one_pins_scipys_blas_too(monkeypatch):
    """A numpy-only solve is running when another thread starts one that loads scipy's library:
    the inner entry pins it, and the last to leave restores every count."""
    numpy_lib, scipy_lib = _FakeLib("numpy"), _FakeLib("scipy")
    loaded = [numpy_lib]
    blas = _fake_blas(monkeypatch, loaded, (scipy_lib,))
    with blas.single_thread_blas(scipy=False):
        assert (numpy_lib.n, scipy_lib.n) == (1, 2) and len(loaded) == 1
        with blas.single_thread_blas():
            assert (numpy_lib.n, scipy_lib.n) == (1, 1)
        assert (numpy_lib.n, scipy_lib.n) == (1, 1)  # the outer solve is still inside
    assert (numpy_lib.n, scipy_lib.n) == (2, 2)


def test_a_library_refusing_an_inner_pin_leaves_the_outer_one_in_place(monkeypatch):
    """scipy's library refuses the pin of a block entered inside a numpy-only one: that block
    fails, the outer one keeps numpy's library pinned, and its exit restores it."""
    numpy_lib, scipy_lib = _FakeLib("numpy"), _FakeLib("scipy", fail=True)
    blas = _fake_blas(monkeypatch, [numpy_lib], (scipy_lib,))
    with blas.single_thread_blas(scipy=False):
        with pytest.raises(RuntimeError, match="refused"):
            with blas.single_thread_blas():
                pass
        assert (numpy_lib.n, scipy_lib.n) == (1, 2)
    assert (numpy_lib.n, scipy_lib.n) == (2, 2)
    assert blas._depth == 0 and not blas._saved


def test_a_library_refusing_the_pin_leaves_every_count_as_it_was(monkeypatch):
    """If setting one library's count fails, those already pinned are put back and nothing stays pinned."""
    libs = [_FakeLib("a"), _FakeLib("b", fail=True)]
    blas = _fake_blas(monkeypatch, libs)
    with pytest.raises(RuntimeError, match="refused"):
        with blas.single_thread_blas():
            pass
    assert [lib.n for lib in libs] == [2, 2]
    libs[1].fail = False  # the failed entry left no pin behind: the next one pins and unpins
    with blas.single_thread_blas():
        assert [lib.n for lib in libs] == [1, 1]
    assert [lib.n for lib in libs] == [2, 2]
