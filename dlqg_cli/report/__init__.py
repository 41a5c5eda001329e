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
  margins, lines thinned to the pixel width, atomic PNGs;
- :mod:`.ticks` draws each axes' ticks, labels and grid lines as a few
  artists (matplotlib's axis makes five per tick), matplotlib's pixels but
  for a multiplier, which joins the axis label;
- :mod:`.processes` draws them in a process forked before the artifacts are
  read (it imports matplotlib meanwhile) and on the second core.

Only this package imports matplotlib, and only when a report is written.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from ..artifacts import write_text_atomic
from ..errors import ConfigError
from .canvas import pyplot, save_figure
from .inputs import ReportInputs, collect_inputs
from .processes import FigureWorker, default_processes
from .summary import markdown_table, summary_markdown, summary_rows

__all__ = ["ReportInputs", "Figure", "Report", "collect_inputs", "summary_rows", "write_report", "draw_figures",
           "start_figure_worker", "pyplot", "save_figure"]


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


def prepare_figures() -> None:
    """Import what drawing the figures needs (0.2-0.4 s of CPU; a :class:`FigureWorker` does it early)."""
    from .processes import owns_process

    if owns_process():
        _skip_set_help_texts()
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.figure  # noqa: F401
    from PIL import Image, PngImagePlugin  # noqa: F401 - save_figure's encoder

    from . import figures  # noqa: F401


def _skip_set_help_texts() -> None:
    """Let matplotlib's artist classes defined from now on go without the help text of their ``set`` method.

    As each of its ~100 artist classes is defined, matplotlib inspects its
    setters to write the docstring and signature of its ``set`` method: 0.1 s
    of the 0.33 s that importing it takes here (measured, median of 6). Only
    in a process of dlqg's own (the command line's, a figure process), which
    never shows that help: ``set`` itself works the same (each class then
    inherits its parent's, which takes the same keywords), and the figures are
    the same bytes (tested). A library caller's matplotlib is left alone.
    """
    import matplotlib.artist

    artist = matplotlib.artist.Artist
    if hasattr(artist, "_update_set_signature_and_docstring"):  # private: if a version has it not, no harm done
        artist._update_set_signature_and_docstring = classmethod(lambda cls: None)


def start_figure_worker() -> FigureWorker | None:
    """A process that imports matplotlib now, for :func:`write_report` to draw in (None where it cannot fork)."""
    return FigureWorker.start(prepare_figures)


#: The order :func:`draw_figures` draws in; :func:`.processes.render` gives every second one to its second
#: process. Measured CPU of each (IBM report, s, median of 5): states 0.14, states_band 0.14, cost 0.055
#: against inputs 0.08, gains 0.13, open_loop 0.12: halves of 0.33-0.34 s each.
DRAW_ORDER = ("states.png", "inputs.png", "states_band.png", "gains.png", "structure.png", "cost.png",
              "open_loop.png")


def draw_figures(inputs: ReportInputs, outdir: Path, processes: int) -> None:
    """Write every figure of :func:`.figures.figure_plan` into ``outdir`` as PNG, in 1 or 2 processes."""
    from .figures import figure_plan
    from .processes import render

    prepare_figures()
    plan = {p.name: p for p in figure_plan(inputs)}
    # every planned figure is drawn; DRAW_ORDER only orders them (a figure it does not name comes last)
    order = sorted(plan.values(), key=lambda p: DRAW_ORDER.index(p.name) if p.name in DRAW_ORDER else len(DRAW_ORDER))
    render([lambda p=p: save_figure(p.draw(), outdir / p.name) for p in order], processes=processes)


def write_report(paths: Sequence[Any], outdir: str | Path, *, processes: int | None = None,
                 worker: FigureWorker | None = None) -> Report:
    """Write figures, ``summary.md`` and ``index.md`` for a run into ``outdir``.

    Parameters
    ----------
    paths : sequence of path or Artifact
        Artifacts (their paths, or read already): one closed-loop ``simulate``
        artifact, and optionally an open-loop one, a ``design`` and an
        ``optimize`` artifact.
    outdir : path
        Created if needed; files in it of the same names are replaced.
    processes : int, optional
        1: draw the figures in this process. 2: in a :class:`FigureWorker`
        forked at the start (it imports matplotlib while this process reads
        the artifacts) and a second process it forks. Default: 2 on a
        machine of two cores or more (:func:`.processes.default_processes`). The files
        are the same either way.
    worker : FigureWorker, optional
        One started earlier (:func:`start_figure_worker`; the command line
        starts it before parsing its options); implies ``processes=2``. It is
        closed (reaped) before this returns or raises.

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

    if worker is not None:
        processes = 2
    elif processes is None:
        processes = default_processes()
    if worker is None and processes >= 2:
        worker = start_figure_worker()
    try:
        inputs = collect_inputs(paths)
        check_same_run(inputs)  # before anything is created
        out = Path(outdir)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"cannot create the report directory: {exc.strerror}", source=str(out)) from None
        plan = figure_plan(inputs)
        figures = [Figure(out / p.name, p.title, p.caption) for p in plan]
        rows = summary_rows(inputs)
        summary_text = summary_markdown(rows, inputs)
        body = [f"# dlqg report\n\nSee [summary.md](summary.md) for the numbers.\n\n{markdown_table(rows)}"]
        for fig in figures:
            body.append(f"## {fig.title}\n\n![{fig.title}]({fig.path.name})\n\n{fig.caption}\n")
        if worker is not None:
            worker.submit(draw_figures, inputs, out, processes)
            worker.result()
        else:
            draw_figures(inputs, out, processes)
    finally:
        if worker is not None:
            worker.close()
    for name in set(FIGURE_NAMES) - {p.name for p in plan}:
        (out / name).unlink(missing_ok=True)  # a figure of an earlier report that this one does not make
    summary = write_text_atomic(out / "summary.md", summary_text)
    index = write_text_atomic(out / "index.md", "\n".join(body))
    return Report(directory=out, figures=figures, summary=summary, index=index, rows=rows)
