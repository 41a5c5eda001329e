"""Where the tasks run: in this process, in a local process pool, or on Dask.

Every engine offers ``submit(fn, *args) -> future`` with futures that have
``done()`` and ``result()`` (concurrent.futures and dask.distributed futures
both do), and ``close(cancel)``. The sweep polls the futures, so one loop
drives every engine and Ctrl-C is seen within a poll interval.

Workers ignore SIGINT: Ctrl-C reaches the whole process group, and only the
parent decides what happens (it keeps what is finished, stops the workers
and exits 130); a worker never prints a KeyboardInterrupt traceback.
``dask.distributed`` is imported only when ``--scheduler`` asks for it.
"""

from __future__ import annotations

import re
import signal
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator

from ..errors import ConfigError

__all__ = ["Engine", "open_engine", "parse_scheduler", "worker_cap", "usable_cpus", "CONNECT_TIMEOUT"]

#: How long to wait for a remote scheduler before saying it cannot be reached.
CONNECT_TIMEOUT = "10s"


def usable_cpus() -> int:
    """CPUs this process may run on (a container's or ``taskset``'s limit, not the machine's count)."""
    import os

    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not every platform has it
        return os.cpu_count() or 1


def worker_cap(workers: int, tasks: int) -> tuple[int, str]:
    """The local worker processes worth starting for ``workers`` asked and ``tasks`` that can run at once.

    More processes than usable CPUs only share them (each costs its start-up and its memory), and
    more than the tasks sit idle: the cap is ``min(workers, tasks, usable CPUs)``, at least 1.

    Returns
    -------
    (int, str)
        The number of workers, and why it is below ``workers`` ("" when it is not).
    """
    cpus = usable_cpus()
    n = max(1, min(workers, tasks, cpus))
    if n == workers:
        return n, ""
    if n == max(1, tasks) and tasks <= cpus:
        return n, f"the sweep has {tasks} (point, method) result{'s' * (tasks != 1)} to compute"
    return n, f"{cpus} CPU{'s' * (cpus != 1)} {'are' if cpus != 1 else 'is'} usable"


#: How often a pool worker checks that its parent is alive, s (where the kernel cannot tell it).
_PARENT_POLL = 1.0


def _worker_init(parent: int) -> None:
    """Set up a pool worker: SIGINT ignored, and exit when the sweep process ``parent`` dies.

    A worker blocks on its task queue, which it holds both ends of, so a parent killed by
    SIGKILL (the OOM killer, a crash, ``kill -9``) would leave it waiting forever, re-parented
    to init with its memory. On Linux the kernel sends it SIGKILL when the parent dies
    (``PR_SET_PDEATHSIG``); everywhere, a daemon thread checks ``os.getppid()`` every
    :data:`_PARENT_POLL` seconds and ends the process. A worker holds nothing to save: it
    writes no files (results come back in memory) and the parent keeps the checkpoint.
    """
    import os
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _exit_with_parent()
    if os.getppid() != parent:  # the parent died before the kernel was told to watch it
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(_PARENT_POLL)
        os._exit(1)

    threading.Thread(target=watch, name="dlqg-parent-watch", daemon=True).start()


def _exit_with_parent() -> None:
    """Ask Linux to SIGKILL this process when its parent dies (nothing elsewhere)."""
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):  # no prctl (an unusual libc): the watchdog thread alone
        pass


def _warm() -> int:
    """Import what the tasks need, so workers are warm before the first point arrives."""
    import os

    from .. import pipeline, simulate  # noqa: F401

    try:  # the optimiser is the heaviest import; it may be a module or a package
        from .. import optimize  # noqa: F401
    except ImportError:  # pragma: no cover
        pass
    return os.getpid()


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Block SIGINT while worker processes start: they inherit the blocked mask (so
    Ctrl-C never reaches them), and a Ctrl-C meanwhile is delivered here on exit."""
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


class _Lazy:
    """A future computed when first asked about: the in-process engine runs tasks in the order polled."""

    def __init__(self, fn: Callable[..., Any], args: tuple):
        self._call: tuple | None = (fn, args)
        self._value: Any = None
        self._error: BaseException | None = None

    def done(self) -> bool:
        if self._call is not None:
            fn, args = self._call
            self._call = None
            try:
                self._value = fn(*args)
            except Exception as exc:  # noqa: BLE001 - delivered by result(), as a pool would
                self._error = exc
        return True

    def result(self) -> Any:
        self.done()
        if self._error is not None:
            raise self._error
        return self._value


class Engine:
    """In this process, one task at a time."""

    name = "this process"
    workers = 1
    #: Tasks each (point, method)'s Monte-Carlo is split into (by 64-run blocks): a process pool
    #: already has a task per (point, method) for each worker; a cluster may have more workers than that
    block_tasks = 1

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return _Lazy(fn, args)

    def close(self, cancel: bool = False) -> None:
        pass


class _PoolEngine(Engine):
    """A local process pool (spawn: the solvers may start threads, and fork after threads is unsafe)."""

    name = "process pool"

    def __init__(self, workers: int):
        import multiprocessing
        import os
        from concurrent.futures import ProcessPoolExecutor

        self.workers = workers
        self.pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                        initializer=_worker_init, initargs=(os.getpid(),))
        try:
            with _sigint_deferred():  # start every worker now, SIGINT-proof from its first instruction
                warming = [self.pool.submit(_warm) for _ in range(workers)]
            for fut in warming:  # the imports take seconds: Ctrl-C must work meanwhile
                fut.result()
        except BaseException:
            self.close(cancel=True)
            raise

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self.pool.submit(fn, *args)

    def close(self, cancel: bool = False) -> None:
        if not cancel:
            self.pool.shutdown(wait=True)
            return
        # Ctrl-C: a running point may take minutes; its result is not needed (it is
        # not checkpointed), so the workers are stopped rather than waited for
        processes = list(getattr(self.pool, "_processes", {}).values())
        self.pool.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            p.terminate()
        for p in processes:
            p.join(timeout=1.0)


#: Worker settings for a LocalCluster (measured on the 16 x 3 x 1000 IBM grid, 2 workers):
#: - the statistical profiler (every 10 ms) and the monitors cost a worker ~30 % of its CPU on
#:   these GIL-bound tasks, and the 20 ms event-loop tick and work stealing (every 100 ms) wake
#:   the GIL-sharing event loops for nothing: a sweep's tasks are seconds long and independent;
#: - dask's MALLOC_TRIM_THRESHOLD_ makes glibc return every freed block above 64 KiB to the
#:   system (and stop adapting its mmap threshold), so each numpy temporary is a fresh mmap and
#:   its pages are faulted in and zeroed again: 2.7 s of system time per worker against 0.4 s.
_QUIET_WORKERS = {"distributed.worker.profile.enabled": False, "distributed.admin.system-monitor.interval": "5s",
                  "distributed.worker.memory.monitor-interval": "5s", "distributed.admin.tick.interval": "1s",
                  "distributed.scheduler.work-stealing": False,
                  "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}


class _DaskEngine(Engine):
    """A dask.distributed client: on a LocalCluster it starts, or on a running scheduler."""

    def __init__(self, scheduler: str):
        try:
            import logging

            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigError("needs dask.distributed: pip install 'dlqg-cli[distributed]'",
                              source="--scheduler") from None
        self.cluster = None
        kind, _, arg = scheduler.partition(":")
        try:
            with _sigint_deferred():  # the worker processes must leave Ctrl-C to this process
                if kind == "local":
                    import dask

                    with dask.config.set(_QUIET_WORKERS):
                        # no dashboard; the scheduler's HTTP server (health, metrics) on a free port
                        # rather than 8787, which another cluster may hold (a warning in every log)
                        self.cluster = LocalCluster(n_workers=int(arg), threads_per_worker=1, processes=True,
                                                    dashboard_address=None, silence_logs=logging.ERROR,
                                                    scheduler_kwargs={"dashboard": False, "dashboard_address": ":0"})
                    self.client = Client(self.cluster)
                    self.name = f"dask LocalCluster ({arg} workers)"
                else:
                    self.client = Client(scheduler, timeout=CONNECT_TIMEOUT)
                    self.name = f"dask scheduler {scheduler}"
        except (OSError, ValueError, TypeError) as exc:  # unreachable, or an address dask cannot parse
            self._shutdown()
            raise ConfigError(f"cannot reach the scheduler {scheduler!r}: {exc}", source="--scheduler") from None
        self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        self.block_tasks = self.workers

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self.client.submit(fn, *args, pure=False)

    def _shutdown(self) -> None:
        for thing in (getattr(self, "client", None), self.cluster):
            if thing is not None:
                try:
                    thing.close(timeout=1) if thing is self.cluster else thing.close(timeout=1)
                except Exception:  # noqa: BLE001 - closing after Ctrl-C or a lost scheduler
                    pass

    def close(self, cancel: bool = False) -> None:
        if cancel and self.cluster is not None:
            # Ctrl-C: stop the local worker processes at once instead of a graceful retirement
            for nanny in list(getattr(self.cluster, "workers", {}).values()):
                proc = getattr(getattr(nanny, "process", None), "process", None)
                pid = getattr(proc, "pid", None)
                if pid:
                    try:
                        import os

                        os.kill(pid, signal.SIGKILL)
                    except OSError:
                        pass
        self._shutdown()


def parse_scheduler(text: str | None) -> str | None:
    """Check ``--scheduler`` (``local:W`` or an address) before any work."""
    if text is None:
        return None
    kind, sep, arg = text.partition(":")
    if kind == "local":
        if not (sep and arg.isdigit() and int(arg) >= 1):
            raise ConfigError(f"expected local:W with W >= 1 worker processes, got {text!r}", source="--scheduler")
    elif not _ADDRESS.fullmatch(text):
        raise ConfigError(f"expected a scheduler address PROTOCOL://HOST:PORT (e.g. tcp://10.0.0.5:8786) or "
                          f"local:W, got {text!r}", source="--scheduler")
    return text


#: A dask.distributed scheduler address: an optional protocol, a host (a name, IPv4 or [IPv6]), a port.
_ADDRESS = re.compile(r"(?:[a-z][a-z0-9+.-]*://)?(?:\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):\d{1,5}")


@contextmanager
def open_engine(jobs: int, scheduler: str | None) -> Iterator[Engine]:
    """The engine for ``--jobs``/``--scheduler``; closed (gracefully, or at once after Ctrl-C) on exit."""
    if scheduler is not None:
        engine: Engine = _DaskEngine(scheduler)
    elif jobs > 1:
        engine = _PoolEngine(jobs)
    else:
        engine = Engine()
    try:
        yield engine
    except BaseException:
        engine.close(cancel=True)
        raise
    engine.close()
