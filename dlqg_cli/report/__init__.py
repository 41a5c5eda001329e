"""report: the figures and statistics a control engineer reads (paper figures 5-9 and more).

:func:`write_report` takes the artifacts of a run -- a closed-loop
``simulate`` artifact, and optionally an open-loop one, the ``design`` and
the ``optimize`` artifact -- and writes PNG figures, ``summary.md`` with the
table of :func:`summary_rows`, and ``index.md`` showing every figure with its
caption.

How the parts fit:

- :mod:`.inputs` reads the artifacts, sorts them by role and checks every
  dataset and attribute the report uses (a corrupt one is exit 3, named);
- :mod:`.summary` turns them into the summary table and ``summary.md``;
- :mod:`.figures` draws each figure from them;
- :mod:`.canvas` is the matplotlib plumbing: figures without pyplot on fixed
  margins, lines thinned to the pixel width, atomic PNGs, two processes.

Only this package imports matplotlib, and only when a report is written.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import zip_longest
from pathlib import Path
from typing import Sequence

from ..artifacts import write_text_atomic
from ..errors import ConfigError
from .canvas import pyplot, render, save_figure
from .inputs import ReportInputs, collect_inputs
from .summary import markdown_table, summary_markdown, summary_rows

__all__ = ["ReportInputs", "Figure", "Report", "collect_inputs", "summary_rows", "write_report", "pyplot",
           "save_figure"]


@dataclass(frozen=True)
class Figure:
    path: Path
    title: str
    caption: str


@dataclass
class Report:
    """What :func:`write_report` wrote."""

    directory: Path
    figures: list[Figure]
    summary: Path
    index: Path
    rows: list[tuple[str, str]] = field(default_factory=list)


def write_report(paths: Sequence[str | Path], outdir: str | Path, *, processes: int | None = None) -> Report:
    """Write figures, ``summary.md`` and ``index.md`` for a run into ``outdir``.

    Parameters
    ----------
    paths : sequence of path
        Artifacts: one closed-loop ``simulate`` artifact, and optionally an
        open-loop one, a ``design`` and an ``optimize`` artifact.
    outdir : path
        Created if needed; files in it of the same names are replaced.
    processes : int, optional
        Draw the figures in this many processes (1 or 2; 2 forks once).
        Default: 2 when a second core is idle (see
        :func:`.canvas.default_processes`); the files are the same either way.

    Raises
    ------
    ArtifactError
        An input is unreadable or corrupt (naming the file and dataset), or
        the inputs are not of one run.
    ConfigError
        No closed-loop simulation among the inputs, or ``outdir`` cannot be made.
    """
    from .figures import FIGURE_NAMES, figure_plan
    from .inputs import check_same_run

    inputs = collect_inputs(paths)
    check_same_run(inputs)  # before anything is created
    out = Path(outdir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the report directory: {exc.strerror}", source=str(out)) from None
    plan = figure_plan(inputs)
    figures = [Figure(out / p.name, p.title, p.caption) for p in plan]
    import matplotlib.backends.backend_agg  # noqa: F401 - imported before the fork: both processes start warm
    import matplotlib.figure  # noqa: F401

    # one family in the even places, which one process draws (render's split), the rest between
    family, rest = [p for p in plan if p.family], [p for p in plan if not p.family]
    order = [p for pair in zip_longest(family, rest) for p in pair if p is not None]
    render([lambda p=p: save_figure(p.draw(), out / p.name) for p in order], processes=processes)
    for name in set(FIGURE_NAMES) - {p.name for p in plan}:
        (out / name).unlink(missing_ok=True)  # a figure of an earlier report that this one does not make
    rows = summary_rows(inputs)
    summary = write_text_atomic(out / "summary.md", summary_markdown(rows, inputs))
    body = [f"# dlqg report\n\nSee [summary.md](summary.md) for the numbers.\n\n{markdown_table(rows)}"]
    for fig in figures:
        body.append(f"## {fig.title}\n\n![{fig.title}]({fig.path.name})\n\n{fig.caption}\n")
    index = write_text_atomic(out / "index.md", "\n".join(body))
    return Report(directory=out, figures=figures, summary=summary, index=index, rows=rows)
