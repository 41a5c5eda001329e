"""``dlqg report``: figures and statistics from the artifacts of a run."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from . import app
from ._common import JsonOpt, command, emit
from .console import print_table

#: The figure process :func:`start_early` forked, for :func:`report_command` to draw in.
_early_worker = None


def start_early(argv: list[str]) -> None:
    """Fork the report's figure process before the command line is parsed (called by :func:`dlqg_cli.cli.main`).

    It imports matplotlib (0.2-0.3 s) while this process parses the command
    line and reads the artifacts (``report``) or runs the pipeline (``run``),
    and is forked before any thread is started. Not for ``--help``, nor on one core
    (:func:`dlqg_cli.report.processes.default_processes`); a process
    never handed a report (a usage error) is stopped at exit. It also claims
    this process for dlqg (:func:`dlqg_cli.report.processes.claim_process`).
    """
    global _early_worker
    if _early_worker is not None or any(a in ("-h", "--help") for a in argv):
        return
    from ..report.processes import claim_process, default_processes

    claim_process()  # matplotlib in this process, if it draws, draws dlqg's figures only
    if default_processes() < 2:
        return
    import atexit

    from ..report import start_figure_worker

    try:
        _early_worker = start_figure_worker()
    except OSError:  # no process to spare (EAGAIN): write_report draws in this one
        return
    if _early_worker is not None:
        atexit.register(_early_worker.close)


def take_early_worker():
    """The figure process :func:`start_early` forked (None if it did not), handed over once."""
    global _early_worker
    worker, _early_worker = _early_worker, None
    return worker


def print_summary(rows: list[tuple[str, str]], title: str) -> None:
    """The summary table on stderr (stdout carries only paths)."""
    from rich.table import Table

    table = Table(title=title, title_justify="left", show_header=True)
    table.add_column("quantity")
    table.add_column("value")
    for key, value in rows:
        table.add_row(key, value)
    print_table(table)


#: How the report's own files begin (index.md; summary.md, which also lists its artifacts' digests).
_INDEX_TITLE, _SUMMARY_TITLE, _SUMMARY_SOURCES = "# dlqg report", "# Summary", "data sha256 `"


def _written_by_a_report(path: Path) -> bool:
    """Whether ``path`` (index.md, summary.md or a figure's name in the report directory) is a dlqg
    report's: a markdown file as the report writes it, a PNG beside such a file."""
    def text(p: Path) -> str:
        try:
            with open(p, encoding="utf-8", errors="replace") as f:
                return f.read(1 << 20)
        except OSError:
            return ""

    def index(p: Path) -> bool:
        return text(p).startswith(_INDEX_TITLE + "\n")

    def summary(p: Path) -> bool:
        t = text(p)
        return t.startswith(_SUMMARY_TITLE + "\n") and _SUMMARY_SOURCES in t

    if path.name == "index.md":
        return index(path)
    if path.name == "summary.md":
        return summary(path)
    try:
        with open(path, "rb") as f:
            png = f.read(8) == b"\x89PNG\r\n\x1a\n"
    except OSError:
        return False
    return png and (index(path.parent / "index.md") or summary(path.parent / "summary.md"))


def _check_replaceable(output: Path) -> None:
    """Refuse (before any work) a report directory holding a file of the report's names that is not a
    report's: the report would overwrite it (or, a figure this report does not draw, remove it)."""
    from ..report.figures import FIGURE_NAMES
    from ..rundir import refuse_foreign

    if not output.is_dir():
        return
    names = ["index.md", "summary.md", *FIGURE_NAMES]
    foreign = [n for n in names if os.path.lexists(output / n) and not _written_by_a_report(output / n)]
    refuse_foreign(output, foreign, "which is not a dlqg report's", "the report would replace it")


@command(app, "report")
def report_command(
    artifacts: Annotated[list[Path], typer.Argument(
        metavar="ARTIFACT...",
        help="A closed-loop simulation artifact, optionally an open-loop one, the design and the trajectory.",
        show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Directory for the figures and tables (other files in it are kept; one of "
                                                     "the report's names that is not a report's is refused).")] = Path(
        "results/report"),
    json_: JsonOpt = False,
) -> None:
    """PNG figures (paper figures 5-9 and more), summary.md and index.md.

    \b
    Examples:
      dlqg report simulation.h5 open_loop.h5 controller.h5 -o results/ibm/
      dlqg report results/ibm7535_angles/simulation.h5 -o /tmp/quick
    """
    import rich.table  # noqa: F401 - for print_summary; imported while the figure process imports matplotlib

    from ..report import write_report

    _check_replaceable(output)
    rep = write_report(artifacts, output, worker=take_early_worker())
    print_summary(rep.rows, f"dlqg report -> {rep.directory}")
    emit({"index": rep.index, "summary": rep.summary} | {f.path.stem: f.path for f in rep.figures}, json_)
