"""``dlqg report``: figures and statistics from the artifacts of a run."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from . import app
from ._common import JsonOpt, command, emit, stderr_console


def print_summary(rows: list[tuple[str, str]], title: str) -> None:
    """The summary table on stderr (stdout carries only paths)."""
    from rich.table import Table

    table = Table(title=title, title_justify="left", show_header=True)
    table.add_column("quantity")
    table.add_column("value")
    for key, value in rows:
        table.add_row(key, value)
    stderr_console().print(table)


@command(app, "report")
def report_command(
    artifacts: Annotated[list[Path], typer.Argument(
        metavar="ARTIFACT...",
        help="A closed-loop simulation artifact, optionally an open-loop one, the design and the trajectory.",
        show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Directory for the figures and tables.")] = Path(
        "results/report"),
    json_: JsonOpt = False,
) -> None:
    """PNG figures (paper figures 5-9 and more), summary.md and index.md.

    \b
    Examples:
      dlqg report simulation.h5 open_loop.h5 controller.h5 -o results/ibm/
      dlqg report results/ibm7535_angles/simulation.h5 -o /tmp/quick
    """
    from ..report import write_report

    rep = write_report(artifacts, output)
    print_summary(rep.rows, f"dlqg report -> {rep.directory}")
    emit({"index": rep.index, "summary": rep.summary} | {f.path.stem: f.path for f in rep.figures}, json_)
