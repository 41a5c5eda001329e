"""What every subcommand shares: option types, the error mapping, the output of paths and JSON.

What a command shows while it works, and its tables, are :mod:`.console`'s.

This is the one place where library exceptions become exit codes:
``NumericalError`` 1, ``ConfigError`` 2, ``ArtifactError`` 3 (see
:mod:`dlqg_cli.errors`). Nothing heavy is imported at module level, so
``dlqg --help`` stays instant.
"""

from __future__ import annotations

import errno
import functools
import json
import os
import shlex
import sys
import warnings
from pathlib import Path
from typing import Annotated, Any, Callable, Optional

import typer

from ..errors import DlqgError

__all__ = [
    "ConfigArg",
    "SetOpt",
    "JsonOpt",
    "OutputOpt",
    "RunsOpt",
    "SeedOpt",
    "format_progress",
    "state",
    "command",
    "emit",
    "command_line",
    "warn",
    "counted",
]

ConfigArg = Annotated[
    Path,
    typer.Argument(metavar="CONFIG", help="TOML config file (see README: config reference).", show_default=False),
]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option(
        "--set",
        metavar="SECTION.KEY=VALUE",
        help="Override a config key; VALUE in TOML syntax (e.g. 'noise.Xi=[1,1,1,1]'), "
        "a bare word is a string, 'none' removes the key. Repeatable.",
        show_default=False,
    ),
]
# str, not Path: Path("d/") drops the slash that says "a directory", which -o must refuse
OutputOpt = Annotated[
    str, typer.Option("-o", "--output", metavar="FILE",
                      help="Artifact to write (atomically: a crash leaves no partial file). Refused before any "
                           "work: an input of the command, a directory or DIR/, a device or FIFO, an "
                           "unwritable place.")
]
RunsOpt = Annotated[
    Optional[int],
    typer.Option("--runs", help="Monte-Carlo runs (default: [simulation] runs).", show_default=False),
]
SeedOpt = Annotated[
    Optional[int],
    typer.Option("--seed", help="Random seed (default: [simulation] seed).", show_default=False),
]
JsonOpt = Annotated[
    bool, typer.Option("--json", help="Print what was written as one JSON object instead of paths.")
]


class _State:
    debug: bool = False
    argv: list[str] | None = None  # set by main(); None under a test runner


state = _State()


def _fail(message: str, code: int) -> None:
    # One line on stderr: a message with newlines (e.g. from a TOML parser) is folded.
    typer.echo("error: " + " ".join(str(message).split()), err=True)
    raise typer.Exit(code)


def _one_line_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                      file: Any = None, line: str | None = None) -> None:
    """A warning (numpy overflow, ComplexWarning, a library's) as one line on stderr.

    Python's own format is two lines (the source line follows); a message
    with newlines is folded too.
    """
    text = " ".join(str(message).split())
    typer.echo(f"warning: {category.__name__}: {text} ({os.path.basename(filename)}:{lineno})", err=True)


def _numerical(exc: BaseException) -> bool:
    """A floating-point or linear-algebra failure (numpy/scipy LinAlgError, overflow), not a bug."""
    return isinstance(exc, (FloatingPointError, OverflowError)) or type(exc).__name__ == "LinAlgError"


def raise_internal(exc: BaseException) -> None:
    """Report ``exc`` as a bug in one line (or re-raise it under ``--debug``)."""
    if state.debug:
        raise exc
    _fail(f"internal error: {type(exc).__name__}: {exc} (rerun as `dlqg --debug ...` for the traceback)", 1)


def _interrupted() -> None:
    """A signal arrived: one line, exit 128 + its number (130 Ctrl-C, 143 SIGTERM), as a shell reports it."""
    from ..interrupt import committed, pending

    done = committed()
    after = f" after writing {', '.join(done)}" if done else ""
    _fail(f"interrupted{after}", 128 + int(pending() or 2))


#: What a failed write to a standard stream raises. The library maps its own files' errors (ConfigError,
#: ArtifactError), so one of these reaching the command line is stdout's or stderr's.
_STREAM_ERRNOS = {errno.EPIPE, errno.ENOSPC, errno.EIO, errno.EBADF, errno.EFBIG, errno.EDQUOT}


def is_stream_error(exc: BaseException) -> bool:
    """Whether ``exc`` is a standard stream that could not be written (see :data:`_STREAM_ERRNOS`)."""
    return isinstance(exc, OSError) and exc.errno in _STREAM_ERRNOS


#: Exit code when stdout is a pipe its reader closed (``dlqg ... | head -c 10``): 128 + SIGPIPE, what a
#: shell reports for a program the pipe stopped. Nothing is said.
BROKEN_PIPE = 141


def stream_failure(exc: OSError, known: str | None = None) -> int:
    """The exit code for a standard stream that failed: :data:`BROKEN_PIPE`, quietly, for a closed pipe;
    else 2 and one line on stderr (if stderr is not the stream that failed). ``known`` names the
    stream that failed when its error was handled already (by typer).

    What the failed streams still buffer is sent to /dev/null, so the interpreter's
    last flush does not fail again.
    """
    from ..interrupt import committed

    def silence_failing() -> list[str]:
        failed = []
        for name in ("stdout", "stderr"):
            stream = getattr(sys, name)
            try:
                stream.flush()
                continue
            except (OSError, ValueError):
                failed.append(name)
            try:
                null = os.open(os.devnull, os.O_WRONLY)
                os.dup2(null, stream.fileno())
                os.close(null)
            except (OSError, ValueError):
                pass
        return failed

    # a failed write drops what it could not write, so the stream that failed may flush now: then it was
    # stdout, which the command writes last (a library's own files map their errors themselves)
    failed = silence_failing() or [known or "stdout"]
    if exc.errno == errno.EPIPE:
        return BROKEN_PIPE
    done = committed()
    where = " and ".join(failed)
    try:
        typer.echo(f"error: cannot write to {where}: {exc.strerror or exc}"
                   + (f" ({', '.join(done)} written)" if done else ""), err=True)
        sys.stderr.flush()
    except OSError:
        silence_failing()
    return 2


def _mapped(fn: Callable, args: Any, kw: Any) -> Any:
    """Call ``fn`` and map what it raises to one line and an exit code (a ``typer.Exit``)."""
    from ..interrupt import pending

    try:
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warning
            return fn(*args, **kw)
    except (typer.Exit, typer.Abort, typer.BadParameter):
        raise  # typer reports these itself (usage errors exit 2)
    except KeyboardInterrupt:
        _interrupted()
    except BaseException as exc:
        if pending() is not None:  # whatever the interrupted code made of its KeyboardInterrupt
            _interrupted()
        if is_stream_error(exc):  # stdout or stderr failed
            raise typer.Exit(stream_failure(exc)) from None
        if not isinstance(exc, Exception):  # SystemExit, GeneratorExit: not ours to map
            raise
        _map_exception(exc)


def _map_exception(exc: Exception) -> None:
    try:
        raise exc
    except DlqgError as exc:
        if state.debug:
            raise
        _fail(str(exc), exc.exit_code)
    except MemoryError:
        if state.debug:
            raise
        _fail("out of memory (the [budget] check estimates a lower bound only: reduce the sizes)", 1)
    except (ArithmeticError, ValueError) as exc:
        # a LAPACK failure (LinAlgError is a ValueError) or an overflow fed by extreme numbers is a
        # numerical failure of the computation, not a bug; other ValueErrors remain internal
        if state.debug or not _numerical(exc):
            raise_internal(exc)
        _fail(f"numerical failure: {type(exc).__name__}: {exc} (extreme or ill-conditioned values?)", 1)
    except Exception as exc:  # a bug: say so in one line, keep the traceback for --debug
        if state.debug:
            raise
        _fail(f"internal error: {type(exc).__name__}: {exc} (rerun as `dlqg --debug ...` for the traceback)", 1)


#: The commands whose outputs are one commit (one artifact): a signal after it lets them finish (exit 0).
#: ``run``, ``sweep`` and ``sweep-merge`` mark their one commit final themselves.
ONE_OUTPUT = {"optimize": 1, "linearize": 1, "design": 1, "simulate": 1}


def command(app: typer.Typer, name: str, **kwargs: Any) -> Callable[[Callable], Callable]:
    """Register ``fn`` as subcommand ``name`` with the project's error mapping.

    SIGINT and SIGTERM are handled for the command (:func:`dlqg_cli.interrupt.handling`):
    a signal that arrived is exit 130 (143) even when the code it landed in
    swallowed its ``KeyboardInterrupt``; outputs not yet committed stay as they were.
    """

    def decorator(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kw: Any) -> Any:
            from ..interrupt import expect_commits, handling, late, pending

            with handling():
                expect_commits(ONE_OUTPUT.get(name))
                try:
                    result = _mapped(fn, args, kw)
                except typer.Exit as exc:
                    sig = pending()
                    if sig is not None and exc.exit_code != 128 + sig:  # a failure caused by the interrupt
                        _interrupted()
                    raise
                if pending() is not None:  # swallowed where no commit followed to notice it
                    _interrupted()
                if late() is not None:
                    warn("interrupted after every output was written: they are complete")
                return result

        from ._help import short_help

        kwargs.setdefault("short_help", short_help(fn.__doc__))
        return app.command(name, **kwargs)(wrapper)

    return decorator


def counted(n: int, noun: str) -> str:
    """``3 points``, ``1 point``."""
    return f"{n} {noun}{'s' * (n != 1)}"


def warn(message: str | None) -> None:
    """One ``warning:`` line on stderr for a message the library returned (nothing for ``None``)."""
    if message:
        typer.echo("warning: " + " ".join(str(message).split()), err=True)


def command_line(ctx: typer.Context) -> str:
    """The command line, for the ``command`` provenance attribute."""
    if state.argv is not None:
        return shlex.join(["dlqg", *state.argv])
    params = {k: (str(v) if isinstance(v, Path) else v) for k, v in ctx.params.items()}
    return f"{ctx.command_path} {json.dumps(params, default=str)}"


def emit(written: dict[str, Path | str], as_json: bool, extra: dict[str, Any] | None = None) -> None:
    """Print what a command wrote: one path per line, or one JSON object.

    Stdout carries only this, so ``traj=$(dlqg optimize ...)`` works.
    """
    if as_json:
        payload = {k: str(v) for k, v in written.items()}
        payload.update(extra or {})
        typer.echo(json.dumps(payload, default=_json_default))
    else:
        for path in written.values():
            typer.echo(str(path))


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "item"):
        return obj.item()
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return str(obj)


def format_progress(info: dict[str, Any]) -> str:
    """One status line from an optimizer progress dict."""
    return ", ".join(f"{k} {v:.6g}" if isinstance(v, float) else f"{k} {v}" for k, v in info.items())
