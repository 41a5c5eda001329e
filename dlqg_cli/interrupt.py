"""Ctrl-C and SIGTERM: abort before anything is replaced, whatever code the signal lands in.

Python runs a signal handler in the main thread at the next bytecode, and a
``KeyboardInterrupt`` it raises inside a weakref callback, a ``__del__`` or a
garbage-collector callback is printed ("Exception ignored in ...") and
dropped: the stage would carry on and replace its output. So the handler
installed by :func:`handling` (the command line's) first *records* the
signal, then raises as usual; a ``KeyboardInterrupt`` dropped that way is
delivered again at once (``sys.unraisablehook``), to be raised in the code
that follows; every commit of an output
(:func:`committing`: the rename of a temporary into place) checks the record
and aborts when a signal arrived, and the command line's exit path maps a
recorded signal to its exit code (130 for SIGINT, 143 for SIGTERM) whatever
the code in between made of the exception.

The library itself installs no handler: without :func:`handling` the record
stays empty and :func:`committing` only blocks the signals around the rename.
"""

from __future__ import annotations

import _thread
import signal
import sys
import threading
from contextlib import contextmanager
from typing import Any, Iterator

__all__ = ["starting", "handling", "expect_commits", "pending", "check", "committing", "committed", "late", "forget", "forget_under", "shielded"]

#: The signals handled: Ctrl-C and a polite kill (``timeout``, systemd, a CI cancel).
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _Record:
    def __init__(self) -> None:
        self.installed = False
        self.signal: int | None = None  # the first signal that arrived while handling()
        self.late: int | None = None  # one that arrived after the final commit, deferred
        self.defer = False  # after the final commit: record a signal, do not raise
        self.committed: list[str] = []  # targets renamed into place
        self.in_hook = False  # in sys.unraisablehook, redelivering a dropped KeyboardInterrupt
        self.starting = False  # starting() installed the recording handler
        self.outputs: int | None = None  # commits the command makes, if known: its last is final
        self.raised = 0  # KeyboardInterrupts raised for the signal (a redelivery after one is stale)
        self.shielded = False  # in a clean-up (shielded()): record, do not raise


_record = _Record()


def _handler(signum: int, frame: Any) -> None:
    if _record.in_hook:  # the redelivery (_redeliver), come too soon: it is tried again on leaving the hook
        return
    if _record.defer and _record.late is None:  # every output is in place: finishing (printing the paths)
        _record.late = signum                    # beats dying half-way; a second signal still stops it
        return
    _record.signal = _record.signal or signum
    if _record.shielded:  # cleaning up after the interrupt already raised: let the clean-up finish
        return
    _record.raised += 1
    raise KeyboardInterrupt


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _recorded(signum: int, frame: Any) -> None:
    _record.signal = _record.signal or signum


def starting() -> None:
    """From the program's first import on, until :func:`handling`: a signal is recorded, not raised
    (start-up does nothing to interrupt; :func:`handling` begins by honouring it)."""
    if _main_thread():
        for s in SIGNALS:
            if signal.getsignal(s) is not signal.SIG_IGN:
                signal.signal(s, _recorded)
        _record.starting = True


@contextmanager
def handling(restore: bool = True) -> Iterator[None]:
    """Handle SIGINT and SIGTERM as described above for the duration (the command line's, main thread only).

    Nested uses are one; the previous handlers are restored at the end
    (unless not ``restore``: the program's exit, which ignores them from
    there). A signal ignored when this begins (``nohup``, a shell's ``&``)
    stays ignored.
    Elsewhere than the main thread (an embedding program) signals are left alone.
    """
    if _record.installed or not _main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    previous_hook = sys.unraisablehook
    if not _record.starting:  # (one recorded during start-up is kept: the caller honours it)
        _record.signal = None
    _record.starting = False
    _record.late = None
    _record.outputs = None
    _record.defer = False
    _record.committed = []
    for s in SIGNALS:
        if previous[s] is not signal.SIG_IGN:  # a background job of a shell (or nohup) keeps ignoring it
            signal.signal(s, _handler)
            if previous[s] is _recorded:
                previous[s] = signal.default_int_handler if s == signal.SIGINT else signal.SIG_DFL

    def unraisable(info: Any) -> None:
        # the handler's KeyboardInterrupt, dropped where it landed (a weakref callback, a __del__): instead of
        # Python's "Exception ignored" report, the signal is delivered again, to be raised in the code that follows
        if info.exc_type is not None and issubclass(info.exc_type, KeyboardInterrupt) and _record.signal is not None:
            _record.in_hook = True
            try:
                _redeliver(_record.signal)
            finally:
                _record.in_hook = False
            return
        previous_hook(info)

    sys.unraisablehook = unraisable
    _record.installed = True
    try:
        yield
    finally:
        _record.installed = False
        _record.defer = False
        sys.unraisablehook = previous_hook
        if restore:
            for s, h in previous.items():
                signal.signal(s, h if h is not None else signal.SIG_DFL)


def _redeliver(signum: int) -> None:
    """Deliver ``signum`` to the main thread again once it has left the hook (from the hook it would be
    handled inside the callback that dropped it): a thread trips it then; if it lands in a callback again,
    the next drop comes back here."""
    import time

    raised = _record.raised

    def later() -> None:
        while _record.in_hook:
            time.sleep(0.0005)
        if _record.raised == raised and not _record.shielded:  # not if it has been raised since (by check())
            _thread.interrupt_main(signum)

    try:
        threading.Thread(target=later, daemon=True).start()
    except RuntimeError:  # no thread at the interpreter's shutdown: the commit and the exit path still see it
        pass


@contextmanager
def shielded() -> Iterator[None]:
    """A clean-up after the interrupt (removing temporaries) that another signal must not cut short:
    one arriving in it is recorded, not raised."""
    was = _record.shielded
    _record.shielded = True
    try:
        yield
    finally:
        _record.shielded = was


def expect_commits(n: int | None) -> None:
    """The command makes ``n`` commits (None: not known): the ``n``-th is final, as if ``final=True``."""
    _record.outputs = n


def pending() -> int | None:
    """The signal number recorded since :func:`handling` began (None if none arrived)."""
    return _record.signal


def late() -> int | None:
    """A signal that arrived after the final commit (see :func:`committing`), deferred."""
    return _record.late


def committed() -> list[str]:
    """The paths committed (renamed into place) since :func:`handling` began."""
    return list(_record.committed)


def forget_under(directory: Any) -> None:
    """Drop the commits into ``directory`` from :func:`committed` (a staged directory that was removed)."""
    prefix = str(directory).rstrip("/") + "/"
    _record.committed = [c for c in _record.committed if not c.startswith(prefix)]


def forget(*paths: Any) -> None:
    """Drop ``paths`` from :func:`committed` (temporaries that a later commit renamed or removed)."""
    gone = {str(p) for p in paths}
    _record.committed = [c for c in _record.committed if c not in gone]


def check() -> None:
    """Raise ``KeyboardInterrupt`` if a signal arrived, even one whose exception was swallowed."""
    if _record.signal is not None:
        _record.raised += 1
        raise KeyboardInterrupt


@contextmanager
def committing(*targets: Any, final: bool = False) -> Iterator[None]:
    """The block that renames temporaries into ``targets``: all of it runs, or none of it.

    SIGINT and SIGTERM are blocked in it (main thread), so a signal cannot
    fall between two renames; one that arrived before, even swallowed, aborts
    it before the first (``KeyboardInterrupt``). A signal arriving during it is
    delivered after it: with ``final`` (these are the command's last outputs)
    it is deferred, recorded for the exit path (:func:`late`), since
    everything is in place (a second one raises: what follows may hang on a
    blocked pipe); otherwise it raises as usual after the renames.
    """
    block = _main_thread() and hasattr(signal, "pthread_sigmask")
    if block:
        # a signal received just before the mask runs its handler here (pthread_sigmask checks), before any rename
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, set(SIGNALS))
    try:
        check()
        yield
        _record.committed.extend(str(t) for t in targets)
        if _record.outputs is not None:
            _record.outputs -= 1
            final = final or _record.outputs <= 0
        if final and _record.installed:
            _record.defer = True
    finally:
        if block:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
