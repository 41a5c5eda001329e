"""The exported C compiled for this machine and called through ctypes: the export checked on the host.

:class:`HostController` compiles ``NAME.c`` with the strict flags the
export promises to pass (:data:`STRICT_FLAGS`) into a shared library and
drives it with batches of runs, one ``NAME_state`` per run. The tests use
it to show that the C computes what ``dlqg simulate`` applies; a user can
use it to check an export before flashing it.
"""

from __future__ import annotations

import ctypes
import shutil
import subprocess
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["STRICT_FLAGS", "compiler", "compile_object", "HostController", "CSampleController",
           "CTimedSampleController"]

_BATCH = """\
/* host-side batch wrapper of {name} (written by dlqg_cli.export.host for tests; not part of the export) */
#include "{name}.h"

int {name}_host_batch_init({name}_state *s, int runs);
int {name}_host_batch_input({name}_state *s, int runs, {name}_real *u);
int {name}_host_batch_update({name}_state *s, int runs, const {name}_real *y);
int {name}_host_batch_xhat({name}_state *s, int runs, {name}_real *x);

int {name}_host_batch_init({name}_state *s, int runs)
{{
    int r;
    for (r = 0; r < runs; ++r) {name}_init(&s[r]);
    return 0;
}}

int {name}_host_batch_input({name}_state *s, int runs, {name}_real *u)
{{
    int r, rc;
    for (r = 0; r < runs; ++r) {{
        rc = {name}_input(&s[r], u + (long)r * {P}_N_INPUTS);
        if (rc != 0) return rc;
    }}
    return 0;
}}

int {name}_host_batch_update({name}_state *s, int runs, const {name}_real *y)
{{
    int r, rc;
    for (r = 0; r < runs; ++r) {{
        rc = {name}_update(&s[r], y + (long)r * {P}_N_OUTPUTS);
        if (rc != 0) return rc;
    }}
    return 0;
}}

int {name}_host_batch_xhat({name}_state *s, int runs, {name}_real *x)
{{
    int r, i;
    for (r = 0; r < runs; ++r)
        for (i = 0; i < {P}_N_STATES; ++i) x[(long)r * {P}_N_STATES + i] = s[r].xhat[i];
    return 0;
}}
"""

_BATCH_TIMED = """\
/* host-side batch wrapper of {name}, a timed law (written by dlqg_cli.export.host for tests) */
#include "{name}.h"

int {name}_host_batch_init({name}_state *s, int runs);
int {name}_host_batch_input({name}_state *s, int runs, const {name}_real *y, {name}_real *u);
int {name}_host_batch_update({name}_state *s, int runs);
int {name}_host_batch_xhat({name}_state *s, int runs, {name}_real *x);

int {name}_host_batch_init({name}_state *s, int runs)
{{
    int r;
    for (r = 0; r < runs; ++r) {name}_init(&s[r]);
    return 0;
}}

int {name}_host_batch_input({name}_state *s, int runs, const {name}_real *y, {name}_real *u)
{{
    int r, rc;
    for (r = 0; r < runs; ++r) {{
        rc = {name}_input(&s[r], y + (long)r * {P}_N_OUTPUTS, u + (long)r * {P}_N_INPUTS);
        if (rc != 0) return rc;
    }}
    return 0;
}}

int {name}_host_batch_update({name}_state *s, int runs)
{{
    int r, rc;
    for (r = 0; r < runs; ++r) {{
        rc = {name}_update(&s[r]);
        if (rc != 0) return rc;
    }}
    return 0;
}}

int {name}_host_batch_xhat({name}_state *s, int runs, {name}_real *x)
{{
    int r, i;
    for (r = 0; r < runs; ++r)
        for (i = 0; i < {P}_N_STATES; ++i) x[(long)r * {P}_N_STATES + i] = s[r].xu[i];
    return 0;
}}
"""

#: What the generated C must compile under without a warning.
STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")


def compiler() -> str:
    """The system C compiler (``$CC`` is not consulted: the tests pin ``cc``)."""
    cc = shutil.which("cc")
    if cc is None:
        raise FileNotFoundError("no C compiler: `cc` is not on PATH (the export tests need one)")
    return cc


def _run(cmd: list[str]) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr}")


def compile_object(source: str | Path, output: str | Path, *extra: str) -> Path:
    """Compile one C file to an object file with :data:`STRICT_FLAGS` (and ``extra``)."""
    _run([compiler(), *STRICT_FLAGS, *extra, "-c", str(source), "-o", str(output)])
    return Path(output)


class HostController:
    """``NAME.c`` in ``directory`` compiled to a shared library and loaded.

    Parameters
    ----------
    directory : path
        Holds ``NAME.h`` and ``NAME.c`` (from ``dlqg export --format c``); the
        library is built there.
    name : str
    precision : {"double", "float"}
    n, m, p : int
        The controller's dimensions (checked against nothing: take them from the tables).
    timed : bool
        The export is of a delayed or current-estimator design (``ControllerTables.timed``):
        ``NAME_input(s, y, u)`` at ``t_k``, then ``NAME_update(s)``; the estimate read back
        is the one the input used.
    """

    def __init__(self, directory: str | Path, name: str, precision: str, n: int, m: int, p: int,
                 timed: bool = False):
        directory = Path(directory)
        self.name, self.n, self.m, self.p, self.timed = name, n, m, p, timed
        self.real = ctypes.c_double if precision == "double" else ctypes.c_float
        self.dtype = np.float64 if precision == "double" else np.float32
        # a batch wrapper beside the export: one call per sample for all runs, not one per run
        batch = directory / f"{name}_host_batch.c"
        batch.write_text((_BATCH_TIMED if timed else _BATCH).format(name=name, P=name.upper()))
        lib = directory / f"lib{name}_{precision}.so"
        _run([compiler(), *STRICT_FLAGS, "-O2", "-shared", "-fPIC", str(directory / f"{name}.c"), str(batch),
              "-o", str(lib)])
        self.lib = ctypes.CDLL(str(lib.resolve()))

        class State(ctypes.Structure):
            _fields_ = [("k", ctypes.c_int), ("xhat", self.real * n)] + (
                [("xu", self.real * n), ("dy", self.real * p), ("du", self.real * m), ("du_prev", self.real * m),
                 ("phase", ctypes.c_int)] if timed else [])

        self.State = State
        self._init = getattr(self.lib, f"{name}_init")
        self._input = getattr(self.lib, f"{name}_input")
        self._update = getattr(self.lib, f"{name}_update")
        self._init.restype = None
        self._init.argtypes = [ctypes.POINTER(State)]
        self._input.restype = ctypes.c_int
        ptr = ctypes.POINTER(self.real)
        self._input.argtypes = [ctypes.POINTER(State)] + ([ptr, ptr] if timed else [ptr])
        self._update.restype = ctypes.c_int
        self._update.argtypes = [ctypes.POINTER(State)] + ([] if timed else [ptr])
        self._batch = {}
        extra = {"init": [], "input": [ctypes.c_void_p] * (2 if timed else 1),
                 "update": [] if timed else [ctypes.c_void_p], "xhat": [ctypes.c_void_p]}
        for fn in ("init", "input", "update", "xhat"):
            f = getattr(self.lib, f"{name}_host_batch_{fn}")
            f.restype = ctypes.c_int
            f.argtypes = [ctypes.POINTER(State), ctypes.c_int] + extra[fn]
            self._batch[fn] = f

    # -- one run -------------------------------------------------------------------
    def state(self):
        """A fresh ``NAME_state`` after ``NAME_init``."""
        s = self.State()
        self._init(ctypes.byref(s))
        return s

    def input(self, s, y: ArrayLike | None = None) -> tuple[int, NDArray]:
        """``(return code, u)`` of ``NAME_input`` (a timed law's with the measurement ``y`` (p,))."""
        u = (self.real * self.m)()
        if self.timed:
            yy = (self.real * self.p)(*np.asarray(y, dtype=float).tolist())
            rc = self._input(ctypes.byref(s), yy, u)
        else:
            rc = self._input(ctypes.byref(s), u)
        return rc, np.array(u[:], dtype=self.dtype)

    def update(self, s, y: ArrayLike | None = None) -> int:
        """Return code of ``NAME_update`` with the measurement ``y`` (p,) (a timed law's takes none)."""
        if self.timed:
            return self._update(ctypes.byref(s))
        yy = (self.real * self.p)(*np.asarray(y, dtype=float).tolist())
        return self._update(ctypes.byref(s), yy)

    # -- batches -------------------------------------------------------------------
    def batch(self, runs: int):
        """``runs`` fresh states, as a ctypes array."""
        states = (self.State * runs)()
        self._batch["init"](states, runs)
        return states

    def batch_input(self, states, y: ArrayLike | None = None) -> NDArray:
        """``u`` (runs, m) of every state (a timed law's from ``y`` (runs, p)); RuntimeError on a non-zero code."""
        u = np.empty((len(states), self.m), dtype=self.dtype)
        if self.timed:
            yy = np.ascontiguousarray(y, dtype=self.dtype)
            rc = self._batch["input"](states, len(states), yy.ctypes.data, u.ctypes.data)
        else:
            rc = self._batch["input"](states, len(states), u.ctypes.data)
        self._check(rc, "input")
        return u.astype(float)

    def batch_update(self, states, y: ArrayLike | None = None) -> None:
        """Update every state with its row of ``y`` (runs, p) (a timed law's takes none)."""
        if self.timed:
            self._check(self._batch["update"](states, len(states)), "update")
            return
        yy = np.ascontiguousarray(y, dtype=self.dtype)
        self._check(self._batch["update"](states, len(states), yy.ctypes.data), "update")

    def batch_xhat(self, states) -> NDArray:
        """``xhat`` (runs, n) of every state."""
        x = np.empty((len(states), self.n), dtype=self.dtype)
        self._batch["xhat"](states, len(states), x.ctypes.data)
        return x.astype(float)

    @staticmethod
    def _check(rc: int, what: str) -> None:
        if rc != 0:
            raise RuntimeError(f"the C controller's {what} returned {rc}")

    def sample_controller(self, x_samples: ArrayLike) -> "CSampleController":
        """This controller as the per-sample controller object ``dlqg simulate`` can run.

        ``x_samples`` (K+1, n) is the nominal state at the samples, for the
        estimates ``x0(t_k) + xhat_k`` the simulation stores.
        """
        cls = CTimedSampleController if self.timed else CSampleController
        return cls(self, np.asarray(x_samples, dtype=float))

    def replay(self, y: ArrayLike) -> tuple[NDArray, NDArray]:
        """Feed measurement records ``y`` (R, K, p); the inputs (R, K, m) and states (R, K+1, n).

        Raises
        ------
        RuntimeError
            If a call returns a non-zero code (the message says which).
        """
        y = np.asarray(y, dtype=float)
        R, K, _ = y.shape
        u = np.empty((R, K, self.m))
        x = np.empty((R, K + 1, self.n))
        states = self.batch(R)
        x[:, 0] = self.batch_xhat(states)
        for k in range(K):
            if self.timed:
                u[:, k] = self.batch_input(states, y[:, k])
                self.batch_update(states)
            else:
                u[:, k] = self.batch_input(states)
                self.batch_update(states, y[:, k])
            x[:, k + 1] = self.batch_xhat(states)
        return u, x


class CSampleController:
    """The compiled C controller behind the per-sample controller protocol of ``dlqg simulate``.

    ``start(runs)`` makes one ``NAME_state`` per run; ``input(k, states)``
    and ``update(k, states, y, u)`` call the C for every run (the applied
    ``u`` is not passed on: the C clips its own input exactly as the
    simulation does); ``estimate(k, states)`` is ``x0(t_k) + xhat_k``.
    """

    def __init__(self, host: HostController, x_samples: NDArray):
        self.host = host
        self.x_samples = x_samples

    def start(self, runs: int):
        return self.host.batch(runs)

    def input(self, k: int, state) -> NDArray:
        self._at(k, state)
        return self.host.batch_input(state)

    def estimate(self, k: int, state) -> NDArray:
        return self.x_samples[k] + self.host.batch_xhat(state)

    def update(self, k: int, state, y: NDArray, u: NDArray):
        self._at(k, state)
        self.host.batch_update(state, y)
        return state

    @staticmethod
    def _at(k: int, state) -> None:
        if len(state) and state[0].k != k:
            raise RuntimeError(f"the C controller is at sample {state[0].k}, asked for sample {k}")


class CTimedSampleController(CSampleController):
    """:class:`CSampleController` of a timed law: ``measure`` hands ``y_k`` to ``NAME_input``."""

    def measure(self, k: int, state, y: NDArray):
        self._y = np.array(y, dtype=float)
        return state

    def input(self, k: int, state) -> NDArray:
        self._at(k, state)
        return self.host.batch_input(state, self._y)

    def update(self, k: int, state, y: NDArray, u: NDArray):
        self._at(k, state)
        self.host.batch_update(state)
        return state
