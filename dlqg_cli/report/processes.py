"""The report's figure processes: one forked before the artifacts are read, and the second core.

Where the time of ``dlqg report`` goes (IBM report, 2 cores): importing
matplotlib costs 0.2-0.3 s of CPU and drawing the six figures 0.6-0.7 s,
against 0.15-0.3 s for parsing the command line and reading the artifacts.
Run one after the other that is over a second; so

- :class:`FigureWorker` forks a process at the start, which imports
  matplotlib while this process parses, reads and checks the artifacts;
  it is then handed the checked inputs (pickled) and draws the figures;
- :func:`render` splits the figures between that process and one it forks
  once warm, so both cores draw.

Failures come back to the caller as the same exception (a dlqg error keeps
its exit code; anything else is a RuntimeError naming it), raised only once
every process has ended; a figure process killed by a signal (the OOM
killer, a crash in C) is a :class:`FigureProcessDied`, never a report with
figures missing. Ctrl-C reaches every process of the terminal's
group: the figure processes ignore SIGINT and stop on SIGTERM instead, which
only their parent sends, so each is stopped once, cleans its temporary files
(PNGs are written atomically) and is reaped by its parent: no orphans, no
half-written file. A figure process whose parent has gone stops before its
next figure.

The command line forks the first figure process in ``main``, before any
thread starts (numba's, rich's spinner: a lock one of them held would stay
locked in the child; numpy's OpenBLAS pool, the one other thread then, is
shut down around a fork by OpenBLAS itself), and the second is forked by
the first. Figure processes write
nothing to the caller's stdout or stderr: their descriptors 1 and 2 are
``/dev/null``.

Only the standard library is imported here (``dlqg --help`` imports this
module's caller).
"""

from __future__ import annotations

import gc
import os
import pickle
import signal
import sys
from typing import Any, Callable, Sequence

__all__ = ["FigureWorker", "FigureProcessDied", "render", "default_processes", "can_fork", "claim_process",
           "owns_process"]

#: In a figure process: the pid of the process that forked it (None in the main process).
_parent: int | None = None

#: Set by the command line (:func:`claim_process`): matplotlib in this process serves dlqg alone.
_claimed = False


def claim_process() -> None:
    """Declare that this process is dlqg's own (the command line's), as a figure process is: see :func:`owns_process`."""
    global _claimed
    _claimed = True


def owns_process() -> bool:
    """True in a figure process and in the command line's process, where matplotlib serves only dlqg's figures
    (so :func:`dlqg_cli.report.prepare_figures` may skip work a user's own use of matplotlib would need)."""
    return _claimed or _parent is not None


def can_fork() -> bool:
    """True where figure processes are possible (POSIX ``fork``)."""
    return hasattr(os, "fork")


def default_processes() -> int:
    """2 where this process may use two CPUs or more and runs no other Python thread (a lock one holds at
    the fork would stay locked in the child), else 1.

    Whatever the load: measured on the IBM report (2 shared cores, median of
    5-7 paired runs), two processes took 0.56x the wall time of one on a
    quiet machine, 0.83x with one other busy process, 0.67x with three and
    0.64x with four. On a busy machine two processes simply get a larger
    share of the cores. (Figures drawn with matplotlib's own ticks, 2-3x the
    work per figure, took 1.24x as long in two processes at load 3-4.7: with
    work that heavy the second process would need a load test.)
    """
    import threading

    if threading.active_count() > 1:  # a program using the library with threads of its own: no fork
        return 1
    return 2 if _usable_cpus() >= 2 else 1


def _usable_cpus() -> int:
    """CPUs this process may run on (a container's or ``taskset``'s limit, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not every platform has it
        return os.cpu_count() or 1


def _stop_on_sigterm(signum: int, frame: Any) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: the clean-up this starts is not interrupted again
    raise KeyboardInterrupt


def _fork() -> int:
    """``os.fork``; in the child, the signal handling and silence of a figure process (see the module doc)."""
    global _parent
    import warnings

    parent = os.getpid()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # Python 3.12+ warns on fork of a threaded process
        pid = os.fork()
    if pid == 0:
        _parent = parent
        # no cyclic garbage collection in a process that lives a second: measured (gc.callbacks), it took
        # 0.1-0.17 s of the 1.1-1.5 s that importing matplotlib and drawing the figures cost; the garbage
        # it would find (figures, tens of MB) goes with the process
        gc.disable()
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent hears Ctrl-C and stops us with SIGTERM
        signal.signal(signal.SIGTERM, _stop_on_sigterm)
        # never print: stdout carries paths only, and stderr's lock may belong to another thread of the parent.
        # File descriptors 1 and 2 too (C code writes there): the caller's pipes (`paths=$(dlqg report ...)`)
        # then see their end as soon as the command ends, even if a figure process were to outlive it
        warnings.simplefilter("ignore")
        sys.stdout = sys.stderr = open(os.devnull, "w")  # noqa: SIM115 - the process ends with os._exit
        os.dup2(sys.stdout.fileno(), 1)
        os.dup2(sys.stdout.fileno(), 2)
    return pid


def check_parent() -> None:
    """In a figure process: raise KeyboardInterrupt if the process that forked it has ended."""
    if _parent is not None and os.getppid() != _parent:
        raise KeyboardInterrupt


def _child_exit(body: Callable[[], None], result_fd: int) -> None:
    """Run ``body`` in a forked child, send its failure (if any) down ``result_fd`` and end the process."""
    code, payload = 0, b""
    try:
        body()
    except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent
        code, payload = 1, pickle.dumps(_portable(exc))
    try:
        with os.fdopen(result_fd, "wb") as fh:
            fh.write(payload)
    except OSError:  # the parent has gone
        code = 1
    os._exit(code)


def _read_all(fd: int) -> bytes:
    with os.fdopen(fd, "rb") as fh:
        return fh.read()


class FigureProcessDied(RuntimeError):
    """A figure process ended by a signal (the OOM killer, a crash in C) without a word: figures are missing."""


def _wait(pid: int) -> str:
    """Reap ``pid``; what went wrong if it did not end normally ("" if it did)."""
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        number = os.WTERMSIG(status)
        try:
            name = signal.Signals(number).name
        except ValueError:
            name = str(number)
        return f"a figure process was killed by signal {number} ({name}) before it had drawn its figures"
    return ""


def _reraise(payload: bytes, died: str = "") -> None:
    """Raise the exception a figure process sent, or a RuntimeError if it died without sending one."""
    if payload:
        kind, args, kwargs = pickle.loads(payload)
        raise kind(*args, **kwargs)
    if died:  # killed (the OOM killer, a crash in C): its figures were not all written, whatever else it said
        raise FigureProcessDied(died)


def _stop(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGTERM)
    except ProcessLookupError:
        pass


def render(jobs: Sequence[Callable[[], object]], processes: int | None = None) -> None:
    """Run the figure jobs, in ``processes`` (1 or 2; default :func:`default_processes`) where the platform can fork.

    With 2, a child is forked (warm: after matplotlib is imported and the
    inputs are in memory) and takes every second job. An error on either
    side stops the other; it is raised once both have ended.
    """
    if processes is None:
        processes = default_processes()
    if processes < 2 or len(jobs) < 2 or not can_fork():
        for job in jobs:
            check_parent()
            job()
        return
    mine, theirs = list(jobs[0::2]), list(jobs[1::2])
    read_end, write_end = os.pipe()
    pid = _fork()
    if pid == 0:
        os.close(read_end)

        def draw_theirs() -> None:
            for job in theirs:
                check_parent()
                job()

        _child_exit(draw_theirs, write_end)
    os.close(write_end)
    try:
        for job in mine:
            check_parent()
            job()
    except BaseException:
        _stop(pid)
        raise
    finally:
        payload = _read_all(read_end)
        died = _wait(pid)
    _reraise(payload, died)


class FigureWorker:
    """A process forked early that gets ready (imports) while this one reads, then runs one call for it.

    Use::

        worker = FigureWorker.start(prepare)   # None where the platform cannot fork
        ...                                    # read and check the inputs meanwhile
        worker.submit(function, *args)         # pickled; function at module level
        worker.result()                        # waits; raises the call's exception
        worker.close()                         # always (in a finally): stops and reaps the process

    ``close`` before ``submit`` kills the process (it has written nothing);
    after it, an unfinished call is stopped with SIGTERM (its temporary files
    are removed) and waited for.
    """

    def __init__(self, pid: int, job_fd: int, result_fd: int):
        self.pid = pid
        self._job_fd: int | None = job_fd  # None once handed to a file object (which closes it)
        self._result_fd: int | None = result_fd
        self._submitted = False  # the call was handed over (the worker may be drawing)
        self._finished = False  # its result was read: the worker has ended
        self._reaped = False

    @classmethod
    def start(cls, prepare: Callable[[], None]) -> FigureWorker | None:
        """Fork the worker, which runs ``prepare()`` at once, then waits for :meth:`submit`."""
        if not can_fork():
            return None
        job_r, job_w = os.pipe()
        result_r, result_w = os.pipe()
        pid = _fork()
        if pid == 0:
            os.close(job_w)
            os.close(result_r)

            def serve() -> None:
                prepare()
                payload = _read_all(job_r)
                if not payload:  # closed without a call: nothing to do
                    return
                function, args = pickle.loads(payload)
                check_parent()
                function(*args)

            _child_exit(serve, result_w)
        os.close(job_r)
        os.close(result_w)
        return cls(pid, job_w, result_r)

    def submit(self, function: Callable[..., object], *args: object) -> None:
        """Hand the worker ``function(*args)`` (blocks until it has read them: after its ``prepare``)."""
        assert self._job_fd is not None and not self._submitted
        payload = pickle.dumps((function, args), protocol=pickle.HIGHEST_PROTOCOL)
        fd, self._job_fd = self._job_fd, None
        self._submitted = True
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(payload)
        except BrokenPipeError:  # the worker failed while preparing: result() raises its error
            pass

    def result(self) -> None:
        """Wait for the call to end; raise its exception if it failed."""
        assert self._result_fd is not None
        fd, self._result_fd = self._result_fd, None
        payload = _read_all(fd)  # Ctrl-C here: close() stops the worker
        self._finished = True
        _reraise(payload, self._reap())

    def close(self) -> None:
        """Stop the worker unless it has finished, and reap it (idempotent)."""
        if self._reaped:
            return
        if not self._submitted:
            os.kill(self.pid, signal.SIGKILL)  # still preparing: nothing of it to clean up
        elif not self._finished:
            _stop(self.pid)  # it removes its temporary files and ends
        for fd in (self._job_fd, self._result_fd):
            if fd is not None:
                os.close(fd)
        self._job_fd = self._result_fd = None
        self._reap()

    def _reap(self) -> str:
        """Wait for the worker (once); :func:`_wait`'s account of how it ended."""
        if self._reaped:
            return ""
        self._reaped = True
        return _wait(self.pid)


def _portable(exc: BaseException) -> tuple[type, tuple, dict]:
    """(class, args, kwargs) that rebuild ``exc`` in another process (dlqg errors take keyword arguments)."""
    from ..errors import ArtifactError, ConfigError, NumericalError

    if isinstance(exc, NumericalError):
        return NumericalError, exc.args, {}
    if isinstance(exc, ArtifactError):
        return ArtifactError, (exc.path, exc.message), {}
    if isinstance(exc, ConfigError):
        return ConfigError, (exc.message,), {"key": exc.key, "source": exc.source}
    if isinstance(exc, KeyboardInterrupt):
        return KeyboardInterrupt, (), {}
    if isinstance(exc, FigureProcessDied):  # the second figure process died: said once, not wrapped
        return FigureProcessDied, exc.args, {}
    return RuntimeError, (f"in a figure process: {type(exc).__name__}: {exc}",), {}
