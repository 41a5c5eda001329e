"""Where numba caches the compiled loops, for installs that cannot write next to the package.

numba's ``cache=True`` looks for a writable directory in this order:
``NUMBA_CACHE_DIR``, the ``__pycache__`` beside the source file, the user's
cache directory (under ``HOME``). A read-only install run by a user without a
writable home (a container's ``nobody``) has none of them, and numba then
refuses to compile the function at all ("cannot cache function ...: no
locator available"). :func:`cache_option` finds out before the first
decoration: if numba has no place, the cache moves to a private directory
under the system's temporary directory (one warning), and if even that cannot
be made, the loops are compiled in memory only (uncached, every process
compiles them again).
"""

from __future__ import annotations

import os
import stat
import tempfile
import warnings

__all__ = ["cache_option", "temporary_cache_dir"]


def cache_option(py_func) -> bool:
    """The ``cache=`` argument for numba functions defined in the file of *py_func*.

    ``True`` if numba can cache there (possibly after pointing
    ``numba.config.CACHE_DIR`` at a private temporary directory, with one
    :class:`RuntimeWarning`); ``False`` if no directory can be written.
    """
    filename = py_func.__code__.co_filename
    if filename not in _decided:
        _decided[filename] = _decide(py_func)
    return _decided[filename]


_decided: dict[str, bool] = {}


def _decide(py_func) -> bool:
    if _numba_can_cache(py_func):
        return True
    from numba.core import config

    place = temporary_cache_dir()
    if place is not None:
        config.CACHE_DIR = place
        if _numba_can_cache(py_func):
            _warn_once(f"cannot write numba's cache beside the package or under HOME: caching the compiled "
                       f"loops in {place} (set NUMBA_CACHE_DIR to choose the place)")
            return True
    _warn_once("no writable directory for numba's cache: the compiled loops are compiled in memory for this "
               "process only (set NUMBA_CACHE_DIR to a writable directory to keep them)")
    return False


def _numba_can_cache(py_func) -> bool:
    """Whether numba finds a writable cache directory for *py_func* (its own locator search)."""
    from numba.core.caching import FunctionCache

    try:
        FunctionCache(py_func)
    except RuntimeError:  # "cannot cache function ...: no locator available"
        return False
    return True


def temporary_cache_dir() -> str | None:
    """Where the cache goes when numba has no place: ``$TMPDIR/dlqg-numba-cache-UID``, made if missing.

    ``None`` if it cannot be trusted or made.

    Trusted means a real directory owned by this user and writable by nobody
    else: numba loads the cached machine code it finds there.
    """
    uid = os.getuid() if hasattr(os, "getuid") else 0
    path = os.path.join(tempfile.gettempdir(), f"dlqg-numba-cache-{uid}")
    try:
        os.makedirs(path, mode=0o700, exist_ok=True)
        st = os.lstat(path)
    except OSError:
        return None
    if not stat.S_ISDIR(st.st_mode) or (hasattr(os, "getuid") and st.st_uid != uid) \
            or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return None
    return path


_warned: list[str] = []


def _warn_once(message: str) -> None:
    if not _warned:
        _warned.append(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)
