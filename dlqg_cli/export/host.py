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

__all__ = ["STRICT_FLAGS", "compiler", "compile_object", "HostController"]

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
    """

    def __init__(self, directory: str | Path, name: str, precision: str, n: int, m: int, p: int):
        directory = Path(directory)
        self.n, self.m, self.p = n, m, p
        self.real = ctypes.c_double if precision == "double" else ctypes.c_float
        self.dtype = np.float64 if precision == "double" else np.float32
        lib = directory / f"lib{name}_{precision}.so"
        _run([compiler(), *STRICT_FLAGS, "-O2", "-shared", "-fPIC", str(directory / f"{name}.c"), "-o", str(lib)])
        self.lib = ctypes.CDLL(str(lib.resolve()))

        class State(ctypes.Structure):
            _fields_ = [("k", ctypes.c_int), ("xhat", self.real * n)]

        self.State = State
        self._init = getattr(self.lib, f"{name}_init")
        self._input = getattr(self.lib, f"{name}_input")
        self._update = getattr(self.lib, f"{name}_update")
        self._init.restype = None
        self._init.argtypes = [ctypes.POINTER(State)]
        self._input.restype = ctypes.c_int
        self._input.argtypes = [ctypes.POINTER(State), ctypes.POINTER(self.real)]
        self._update.restype = ctypes.c_int
        self._update.argtypes = [ctypes.POINTER(State), ctypes.POINTER(self.real)]

    # -- one run -------------------------------------------------------------------
    def state(self):
        """A fresh ``NAME_state`` after ``NAME_init``."""
        s = self.State()
        self._init(ctypes.byref(s))
        return s

    def input(self, s) -> tuple[int, NDArray]:
        """``(return code, u)`` of ``NAME_input``."""
        u = (self.real * self.m)()
        rc = self._input(ctypes.byref(s), u)
        return rc, np.array(u[:], dtype=self.dtype)

    def update(self, s, y: ArrayLike) -> int:
        """Return code of ``NAME_update`` with the measurement ``y`` (p,)."""
        yy = (self.real * self.p)(*np.asarray(y, dtype=float).tolist())
        return self._update(ctypes.byref(s), yy)

    # -- batches -------------------------------------------------------------------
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
        for r in range(R):
            s = self.state()
            x[r, 0] = s.xhat[:]
            for k in range(K):
                rc, u[r, k] = self.input(s)
                if rc == 0:
                    rc = self.update(s, y[r, k])
                if rc != 0:
                    raise RuntimeError(f"run {r}, sample {k}: the C controller returned {rc}")
                x[r, k + 1] = s.xhat[:]
        return u, x
