"""What every subcommand shares: option types, the error mapping, output, progress.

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
from typing import Annotated, Any, Callable, Optional, Sequence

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
    "progress_bar",
    "stage_status",
    "COMPILING",
    "stderr_console",
    "print_table",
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


#: Width of tables written to a pipe or file: rich would assume 80 columns and
#: cut cells ("bang-bang…"); a log line may be long, a lost value is worse.
PIPE_WIDTH = 240


def stderr_console():
    """A rich console on stderr (progress and tables never touch stdout).

    On a terminal it uses the terminal's width; piped, ``$COLUMNS`` or
    :data:`PIPE_WIDTH`, so tables are not truncated.
    """
    from rich.console import Console

    if sys.stderr.isatty():
        return Console(stderr=True)
    columns = os.environ.get("COLUMNS", "")
    return Console(stderr=True, width=int(columns) if columns.isdigit() and int(columns) > 0 else PIPE_WIDTH)


def print_table(table: Any, console: Any = None) -> None:
    """Print a rich table of text cells on stderr whole: no cell is ever cut short.

    rich fits a table to the console by wrapping cells and then cutting them
    ("0.264…"), which would lose digits. Here each column gets a fixed width:
    never below its longest word, so a number is never cut or split; the room
    left over unwraps whole columns, the narrowest first. On a
    console narrower than the longest words need (``COLUMNS=20``), the table is
    printed at the width it needs and the terminal wraps its lines.

    Parameters
    ----------
    table : rich.table.Table
        Default box and padding (one space each side); cells are strings.
    console : rich.console.Console, optional
        Default :func:`stderr_console`.
    """
    from rich.console import Console

    console = console or stderr_console()
    columns = table.columns
    if not columns:
        console.print(table)
        return
    texts = [[str(col.header), *(str(c) for c in col.cells)] for col in columns]
    least = [max((len(w) for t in cells for w in t.split()), default=1) for cells in texts]
    most = [max((max((len(line) for line in t.splitlines()), default=0) for t in cells), default=1)
            for cells in texts]
    frame = (len(columns) + 1 if table.show_edge else len(columns) - 1) if table.box else 0
    frame += 2 * len(columns)  # the padding: one space each side of a cell
    width = console.width
    if sum(most) + frame <= width:
        console.print(table)  # it fits as it is
        return
    widths = list(least)
    spare = width - sum(least) - frame
    for j in sorted(range(len(columns)), key=lambda k: most[k] - least[k]):  # the cheapest to unwrap first
        grow = max(0, min(spare, most[j] - least[j]))
        widths[j] += grow
        spare -= grow
    for col, w in zip(columns, widths):
        col.width, col.min_width, col.overflow = w, w, "fold"
    need = sum(widths) + frame
    if need > width:  # narrower than the longest words: the table at its least width
        console = Console(file=console.file, width=need, color_system=console.color_system,
                          force_terminal=console.is_terminal, no_color=console.no_color)
    console.print(table)


def stdout_table(title: str, columns: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
    """A command's product as a rich table on stdout (the first column left, numbers right)."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title, title_justify="left")
    for i, col in enumerate(columns):
        table.add_column(col, justify="left" if i == 0 else "right", overflow="fold")
    for row in rows:
        table.add_row(*row)
    print_table(table, Console() if sys.stdout.isatty() else Console(width=PIPE_WIDTH))


#: How often a log (stderr not a terminal) gets a line from a long stage, s: often enough to show
#: a CI job is alive, rare enough to keep its log short.
LOG_EVERY = 5.0
#: A stage silent for this long says why, s: numba's first compilation of the Monte-Carlo loop
#: after an install takes 10-30 s before the first run starts.
SLOW_START = 2.0
COMPILING = "loading the compiled Monte-Carlo engine (the first run after an install compiles it: 10-30 s)"


class _Note:
    """``say(text)`` once, from a timer thread, unless cancelled within :data:`SLOW_START` seconds."""

    def __init__(self, say: Callable[[str], None], text: str):
        import threading

        self._timer = threading.Timer(SLOW_START, say, args=(text,))
        self._timer.daemon = True
        self._timer.start()

    def cancel(self) -> None:
        self._timer.cancel()


class progress_bar:
    """A rich progress bar on stderr, usable as ``callback(done, total)``.

    When stderr is not a terminal (a log), no bar is drawn: a plain line
    every :data:`LOG_EVERY` seconds says how far the stage is instead.
    ``slow_start`` is shown (in the bar, or as a line) if the first call is
    :data:`SLOW_START` seconds in coming.
    """

    LOG_EVERY = LOG_EVERY

    def __init__(self, description: str, total: float | None = None, slow_start: str | None = None):
        import time

        self.description = description
        self.total = total
        self.slow_start = slow_start
        self._note: _Note | None = None
        self._progress = None
        self._task = None
        self._logged = time.monotonic()

    def __enter__(self) -> "progress_bar":
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        self._progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(), console=stderr_console(), transient=False,
            disable=not sys.stderr.isatty(),
        )
        self._progress.__enter__()
        self._task = self._progress.add_task(self.description, total=self.total, info="")
        if self.slow_start:
            self._note = _Note(self._say, self.slow_start)
        return self

    def _say(self, text: str) -> None:
        assert self._progress is not None
        if self._progress.disable:
            typer.echo(f"{self.description}: {text}", err=True)
        else:
            self._progress.update(self._task, info=text)

    def __call__(self, done: float, total: float | None = None, info: str = "") -> None:
        from ..interrupt import check

        check()  # a Ctrl-C some code swallowed stops the stage here, not only at its commit
        assert self._progress is not None
        if self._note is not None:
            self._note.cancel()
            self._note = None
        self._progress.update(self._task, completed=done, total=total or self.total, info=info)
        if self._progress.disable:
            import time

            now = time.monotonic()
            if now - self._logged >= self.LOG_EVERY:
                self._logged = now
                whole = total or self.total
                typer.echo(f"{self.description}: {done:g}" + (f"/{whole:g}" if whole else "") + (f", {info}" if info else ""),
                           err=True)

    def __exit__(self, *exc: object) -> None:
        assert self._progress is not None
        if self._note is not None:
            self._note.cancel()
        self._progress.__exit__(*exc)


def _plain(markup: str) -> str:
    from rich.text import Text

    return Text.from_markup(markup).plain


class stage_status:
    """What a command is doing, on stderr: a spinner line on a terminal; in a log, a plain line
    whenever the stage changes and at most one every :data:`LOG_EVERY` seconds within a stage.

    ``update(text, stage=...)`` takes rich markup; a new ``stage`` always gets its line.
    ``note(text)`` shows ``text`` if the next update is :data:`SLOW_START` seconds in coming.
    """

    def __init__(self, name: str):
        self.name = name
        self._status: Any = None
        self._stage = ""
        self._logged = 0.0
        self._note: _Note | None = None

    def __enter__(self) -> "stage_status":
        import time

        self._logged = time.monotonic()  # a quick command that fails says one line: its error
        if sys.stderr.isatty():
            self._status = stderr_console().status(self.name)
            self._status.__enter__()
        return self

    def update(self, text: str, stage: str | None = None) -> None:
        import time

        from ..interrupt import check

        check()  # a Ctrl-C some code swallowed stops the command here, not only at its commit

        if self._note is not None:
            self._note.cancel()
            self._note = None
        if self._status is not None:
            self._status.update(text)
            return
        now = time.monotonic()
        if (stage is not None and stage != self._stage) or now - self._logged >= LOG_EVERY:
            self._stage, self._logged = stage or self._stage, now
            typer.echo(f"{self.name}: {_plain(text)}", err=True)

    def note(self, text: str) -> None:
        """Say ``text`` unless an update comes within :data:`SLOW_START` seconds."""
        if self._note is not None:
            self._note.cancel()
        self._note = _Note(self._say, text)

    def _say(self, text: str) -> None:
        if self._status is not None:
            self._status.update(text)
        else:
            typer.echo(f"{self.name}: {_plain(text)}", err=True)

    def __exit__(self, *exc: object) -> None:
        if self._note is not None:
            self._note.cancel()
        if self._status is not None:
            self._status.__exit__(*exc)
