"""One BLAS thread, process-wide, for the code whose rounding depends on BLAS's thread count.

*Why.* scipy's bundled OpenBLAS rounds the packed triangular product ``dtpmv``
differently when it runs threaded: the same input gives other bits at 1 and at
2 threads for every size measured (n = 4 to 200, OpenBLAS 0.3.30, scipy 1.17).
scipy's SLSQP called it in every BFGS update (``L D L' s``): its iterates moved by
~1e-16 per step and the trajectory by up to ~3e-13, and with it every artifact
downstream, with ``OPENBLAS_NUM_THREADS`` and the core count. The optimiser's
remaining scipy solvers (L-BFGS-B, bounded least squares) link the same library. numpy's
own OpenBLAS and the later stages (linearize, design, simulate) gave the same
bits at 1, 2 and 8 BLAS threads (measured on both shipped configs), so only
the optimiser is pinned; pinning costs nothing there (its matrices are small,
and the pool costs more than it saves on them).

*How.* :func:`single_thread_blas` sets every loaded BLAS (threadpoolctl) to one
thread. Two things make a plain ``threadpool_limits`` block fragile, and this
one handles both:

- it reaches only the libraries loaded when it is entered: scipy's OpenBLAS is
  a separate library from numpy's, loaded with ``scipy.linalg``, so a block
  entered before scipy's first import left it at the full thread count. It is
  loaded here first, unless the block says it uses numpy alone.
- OpenBLAS's thread count is global to the process, and each block restores on
  exit what it found on entry: when two threads optimise at once (a dask worker
  with several threads, a user's thread pool), the first to leave gives the
  other the full pool mid-solve (other bits) and the last to leave can leave
  the process at one thread. Here the first to enter sets the limit (a later
  entry pins what is loaded since, such as scipy's library) and the last to
  leave restores every count. (threadpoolctl >= 3.8 also lets only the thread
  that set OpenBLAS's count change it again, silently ignoring the others: the
  pin is set and lifted by possibly different threads, so it calls each
  library's own setter.)
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from typing import Any, Iterator

__all__ = ["single_thread_blas"]

_lock = threading.Lock()
_depth = 0  # threads (or nested calls) inside the pin
_saved: list[tuple[Any, int]] = []  # (library controller, its thread count before the pin)


def _load_blas_libraries() -> None:
    """Load scipy's OpenBLAS (numpy's came with numpy), even if ``scipy.linalg`` was imported lazily."""
    from scipy.linalg import blas  # an attribute access: a lazily imported scipy.linalg is executed here

    blas.get_blas_funcs  # noqa: B018 - and so is a lazy blas module, which loads the library


def _set_threads(lib: Any, n: int) -> None:
    """Set one library's thread count from any thread (threadpoolctl's ownership check bypassed)."""
    getattr(lib, "_real_set_num_threads", lib.set_num_threads)(n)


@contextmanager
def single_thread_blas(scipy: bool = True) -> Iterator[None]:
    """Context manager: one thread in every BLAS library inside, the previous counts restored after.

    Reentrant and thread-safe: the limit holds while any thread is inside, and
    is lifted when the last one leaves. ``scipy=False``: for a block that uses
    numpy alone, scipy's library is pinned only if it is loaded already (loading
    it imports ``scipy.linalg``, ~0.15 s); a block entered inside it with
    ``scipy=True`` loads and pins it.
    """
    global _depth
    with _lock:
        if _depth == 0 or scipy:  # a block entered inside a numpy-only one may load scipy's library
            from threadpoolctl import ThreadpoolController

            if scipy:
                _load_blas_libraries()
            held = {lib.filepath for lib, _ in _saved}
            new = [(lib, lib.get_num_threads()) for lib in ThreadpoolController().select(user_api="blas").lib_controllers
                   if lib.filepath not in held]
            done: list[tuple[Any, int]] = []
            try:
                for lib, n in new:
                    _set_threads(lib, 1)
                    done.append((lib, n))
            except BaseException:  # a library refused: put back the ones this entry pinned
                for lib, n in done:
                    if n is not None:
                        _set_threads(lib, n)
                raise
            _saved.extend(new)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                for lib, n in _saved:
                    if n is not None:
                        _set_threads(lib, n)
                _saved.clear()
