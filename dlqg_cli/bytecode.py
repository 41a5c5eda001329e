"""Byte-compile dlqg's own modules once, where the interpreter is told not to (PYTHONDONTWRITEBYTECODE).

Compiling dlqg's sources costs about 0.1 s of every process that imports them
all (measured: 0.085-0.106 s for the 34 modules); an editable install
(``pip install -e .``) leaves no bytecode, and with PYTHONDONTWRITEBYTECODE
set Python never writes any, so every ``dlqg`` process paid it. The console
script calls :func:`ensure_compiled` first: it writes the missing or stale
``__pycache__`` files of this package only (nothing of the user's, nothing
of other packages), silently, and checking that they are current costs under
5 ms. Where the package directory is read-only nothing is written and nothing
is said.
"""

from __future__ import annotations

import sys
from pathlib import Path

__all__ = ["ensure_compiled"]


def ensure_compiled(package_dir: str | Path | None = None) -> bool:
    """Write the bytecode of the package's modules that lack it (only when the interpreter will not).

    Parameters
    ----------
    package_dir : path, optional
        The package to compile (default: dlqg_cli itself).

    Returns
    -------
    bool
        True when every module has current bytecode afterwards (or the
        interpreter writes it itself); False when some could not be written.
    """
    if not sys.dont_write_bytecode and package_dir is None:
        return True  # the import system writes it on first import
    import compileall

    if _file_size_limited():
        return False
    directory = Path(package_dir) if package_dir is not None else Path(__file__).parent
    try:
        # quiet=2: not a word on stdout (which carries only paths) even when a file cannot be written
        return bool(compileall.compile_dir(str(directory), quiet=2))
    except OSError:
        return False


def _file_size_limited() -> bool:
    """Whether a file size limit (``ulimit -f``) is set: the bytecode writer does not notice a write cut
    short by it, and a truncated ``.pyc`` would break every later import ("marshal data too short")."""
    try:
        import resource
    except ImportError:  # not on POSIX
        return False
    return resource.getrlimit(resource.RLIMIT_FSIZE)[0] != resource.RLIM_INFINITY
