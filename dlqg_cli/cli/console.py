"""What a command shows while it works and what it prints as tables, on the terminal or in a log.

:func:`stderr_console` is the console of progress and tables (stderr, as wide
as the terminal, or :data:`PIPE_WIDTH` when piped); :func:`print_table` prints a
rich table with no cell cut short; :func:`stdout_table` a command's product as
a table on stdout; :class:`progress_bar` and :class:`stage_status` say how far a
long stage or command is: a bar or a spinner on a terminal, a plain line every
:data:`LOG_EVERY` seconds in a log, and a note when a stage is silent for
:data:`SLOW_START` seconds. Nothing heavy is imported at module level (rich on
first use), so ``dlqg --help`` stays instant.
"""

from __future__ import annotations

import os
import sys
from typing import Any, Callable, Sequence

import typer

__all__ = ["PIPE_WIDTH", "LOG_EVERY", "SLOW_START", "COMPILING", "stderr_console", "print_table", "stdout_table",
           "progress_bar", "stage_status"]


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
