"""Ctrl-C and SIGTERM: abort before anything is replaced, whatever code the signal lands in.

Python runs a signal handler in the main thread at the next bytecode, and a
``KeyboardInterrupt`` it raises inside a weakref callback, a ``__del__`` or a
garbage-collector callback is printed ("Exception ignored in ...") and
dropped: the stage would carry on and replace its output. So the handler
installed by :func:`handling` (the command line's) first *records* the
signal, then raises as usual; every commit of an output
(:func:`committing`: the rename of a temporary into place) checks the record
and aborts when a signal arrived, and the command line's exit path maps a
recorded signal to its exit code (130 for SIGINT, 143 for SIGTERM) whatever
the code in between made of the exception.

The library itself installs no handler: without :func:`handling` the record
stays empty and :func:`committing` only blocks the signals around the rename.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Any, Iterator

__all__ = ["handling", "pending", "check", "committing", "committed", "late", "forget", "forget_under", "deferred_after_commit"]

#: The signals handled: Ctrl-C and a polite kill (``timeout``, systemd, a CI cancel).
SIGNALS = (signal.SIGINT, signal.SIGTERM)


class _Record:
    def __init__(self) -> None:
        self.installed = False
        self.signal: int | None = None  # the first signal that arrived while handling()
        self.late: int | None = None  # one that arrived after the final commit, deferred
        self.defer = False  # after the final commit: record a signal, do not raise
        self.committed: list[str] = []  # targets renamed into place


_record = _Record()


def _handler(signum: int, frame: Any) -> None:
    if _record.defer:  # every output is in place: finishing (printing the paths) beats dying half-way
        _record.late = _record.late or signum
        return
    _record.signal = _record.signal or signum
    raise KeyboardInterrupt


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextmanager
def handling() -> Iterator[None]:
    """Handle SIGINT and SIGTERM as described above for the duration (the command line's, main thread only).

    Nested uses are one; the previous handlers are restored at the end. A
    signal ignored when this begins (``nohup``, a shell's ``&``) stays ignored.
    Elsewhere than the main thread (an embedding program) signals are left alone.
    """
    if _record.installed or not _main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    _record.signal = _record.late = None
    _record.defer = False
    _record.committed = []
    for s in SIGNALS:
        if previous[s] is not signal.SIG_IGN:  # a background job of a shell (or nohup) keeps ignoring it
            signal.signal(s, _handler)
    _record.installed = True
    try:
        yield
    finally:
        _record.installed = False
        _record.defer = False
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)


def pending() -> int | None:
    """The signal number recorded since :func:`handling` began (None if none arrived)."""
    return _record.signal


def late() -> int | None:
    """A signal that arrived after the final commit (see :func:`deferred_after_commit`)."""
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
        raise KeyboardInterrupt


@contextmanager
def committing(*targets: Any, final: bool = False) -> Iterator[None]:
    """The block that renames temporaries into ``targets``: all of it runs, or none of it.

    SIGINT and SIGTERM are blocked in it (main thread), so a signal cannot
    fall between two renames; one that arrived before, even swallowed, aborts
    it before the first (``KeyboardInterrupt``). A signal arriving during it is
    delivered after it: with ``final`` (these are the command's last outputs)
    it is deferred, recorded for the exit path (:func:`late`), since
    everything is in place; otherwise it raises as usual after the renames.
    """
    block = _main_thread() and hasattr(signal, "pthread_sigmask")
    if block:
        # a signal received just before the mask runs its handler here (pthread_sigmask checks), before any rename
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, set(SIGNALS))
    try:
        check()
        yield
        _record.committed.extend(str(t) for t in targets)
        if final and _record.installed:
            _record.defer = True
    finally:
        if block:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)


@contextmanager
def deferred_after_commit() -> Iterator[None]:
    """For code after a command's final commit: a signal in it is recorded (:func:`late`), not raised."""
    was = _record.defer
    _record.defer = _record.installed
    try:
        yield
    finally:
        _record.defer = was
