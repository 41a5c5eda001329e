"""Figures without pyplot: fixed-margin grids on the Agg canvas, thinned lines, atomic PNGs, two processes.

Why not pyplot and constrained_layout: importing pyplot costs about 0.25 s more
than :class:`matplotlib.figure.Figure` with an Agg canvas, and
constrained_layout draws every figure twice (measured 2x). The report's grids
are regular, so margins fixed in inches do the same job.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from ..artifacts import atomic_path

__all__ = ["DPI", "new_figure", "grid", "gridlines", "figure_legend", "thin", "plot_line", "save_figure", "pyplot",
           "render", "default_processes"]

#: Resolution of every PNG (pixels per inch).
DPI = 110

# Margins in inches: room for tick labels and an axis label on the left, a
# title row, a legend row and the x label.
_LEFT, _RIGHT, _BOTTOM = 0.85, 0.2, 0.5
_TITLE, _LEGEND_ROW, _TOP = 0.32, 0.24, 0.1
_COL_GAP, _ROW_GAP_SHARED, _ROW_GAP = 0.85, 0.15, 0.5


def new_figure(width: float, height: float):
    """A :class:`matplotlib.figure.Figure` of ``width`` x ``height`` inches on an Agg canvas (no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def grid(count: int, title: str, *, cols: int | None = None, panel: tuple[float, float] = (4.4, 2.5),
         sharex: bool = True, legend_rows: int = 1, xlabel: str = "t [s]", reuse: dict | None = None):
    """A figure of ``count`` panels of ``panel`` inches in a grid, a title and a figure legend row on top.

    ``reuse``: a dict kept across figures of one process; a figure of the same
    layout made earlier is emptied and returned instead of a new one. Its axes
    keep their tick objects, whose creation is a third of a figure's cost
    (measured: the whole report 7 % less CPU; the files are byte for byte the same).

    Returns the figure and the flat array of the ``count`` visible axes.
    """
    key = (count, cols, panel, sharex, legend_rows, xlabel)
    if reuse is not None and key in reuse:
        fig, visible = reuse[key]
        _empty(fig)
        if title:
            fig.suptitle(title, y=1 - _TOP / fig.get_figheight(), va="top")
        return fig, visible
    cols = cols or (2 if count > 1 else 1)
    rows = math.ceil(count / cols)
    row_gap = _ROW_GAP_SHARED if sharex else _ROW_GAP
    top = _TOP + (_TITLE if title else 0.0) + _LEGEND_ROW * legend_rows
    width = _LEFT + _RIGHT + cols * panel[0] + (cols - 1) * _COL_GAP
    height = top + _BOTTOM + rows * panel[1] + (rows - 1) * row_gap
    fig = new_figure(width, height)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=sharex)
    fig.subplots_adjust(left=_LEFT / width, right=1 - _RIGHT / width, bottom=_BOTTOM / height, top=1 - top / height,
                        wspace=_COL_GAP / panel[0], hspace=row_gap / panel[1])
    if title:
        fig.suptitle(title, y=1 - _TOP / height, va="top")
    flat = axes.ravel()
    for ax in flat[count:]:
        ax.set_visible(False)
    for i, ax in enumerate(flat[:count]):
        if not sharex or i + cols >= count:  # the lowest visible panel of each column
            ax.set_xlabel(xlabel)
            ax.xaxis.set_tick_params(labelbottom=True)
    if reuse is not None:
        reuse[key] = (fig, flat[:count])
    return fig, flat[:count]


def _empty(fig) -> None:
    """Remove what was plotted on a :func:`grid` figure (lines, fills, grid lines, legends), keep the axes."""
    from matplotlib.transforms import Bbox

    fig.legends.clear()
    for ax in fig.axes:
        for artist in [*ax.lines, *ax.collections, *ax.patches, *ax.texts]:
            artist.remove()
        ax.dataLim = Bbox.null()  # limits come from what is plotted next
        ax.ignore_existing_data_limits = True
        ax.set_autoscale_on(True)


def figure_legend(fig, ax, title: bool = True, fontsize: float = 8) -> None:
    """One legend of ``ax``'s labelled artists in the row under the title (it never hides data)."""
    handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return
    height = fig.get_figheight()
    y = 1 - (_TOP + (_TITLE if title else 0.0)) / height
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, y), ncol=len(handles), fontsize=fontsize,
               frameon=False, borderaxespad=0.0, handlelength=2.5)


def gridlines(ax) -> None:
    """Light grid lines at the current ticks, as two line collections (call after everything is plotted).

    The same look as ``ax.grid(alpha=0.3)``, which styles a line per tick:
    drawing those cost about 0.1 s of CPU per four-panel figure, the two
    collections a quarter of it (measured).
    """
    from matplotlib.collections import LineCollection

    style = {"colors": "#b0b0b0", "linewidths": 0.8, "alpha": 0.3, "zorder": 0.5}
    (x0, x1), (y0, y1) = sorted(ax.get_xlim()), sorted(ax.get_ylim())
    xs = [x for x in ax.get_xticks() if x0 <= x <= x1]
    ys = [y for y in ax.get_yticks() if y0 <= y <= y1]
    ax.add_collection(LineCollection([[(x, 0.0), (x, 1.0)] for x in xs], transform=ax.get_xaxis_transform(), **style),
                      autolim=False)
    ax.add_collection(LineCollection([[(0.0, y), (1.0, y)] for y in ys], transform=ax.get_yaxis_transform(), **style),
                      autolim=False)


def thin(x: NDArray, y: NDArray, columns: int) -> tuple[NDArray, NDArray]:
    """Fewer points that draw the same line on ``columns`` pixel columns.

    A line of many more points than pixels is split into ``columns``
    consecutive blocks; each keeps its first, last, lowest and highest point,
    in their original order, so every pixel column spans the same values.

    Parameters
    ----------
    x : (K,) array, increasing
    y : (K,) array
    columns : int
        Pixel columns of the axes.

    Returns
    -------
    x, y : (K',) arrays, K' <= 4 columns + K mod columns (the input itself when already short)
    """
    K = x.shape[0]
    if columns < 1 or K <= 4 * columns:
        return x, y
    size = K // columns
    used = size * columns
    blocks = y[:used].reshape(columns, size)
    start = np.arange(columns) * size
    keep = np.concatenate([start, start + size - 1, start + blocks.argmin(axis=1), start + blocks.argmax(axis=1),
                           np.arange(used, K)])
    keep = np.unique(keep)  # sorted: the line visits the kept points in their original order
    return x[keep], y[keep]


def plot_line(ax, x: NDArray, y: NDArray, *args, **kwargs):
    """``ax.plot`` of one line, thinned to the axes' pixel width."""
    fig = ax.get_figure()
    columns = int(ax.get_position().width * fig.get_figwidth() * fig.dpi)
    xs, ys = thin(np.asarray(x), np.asarray(y), columns)
    return ax.plot(xs, ys, *args, **kwargs)


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display needed), for callers that want pyplot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> None:
    """Save a figure as PNG atomically and free it.

    No ``Software`` metadata, so the bytes depend only on what is drawn, not
    on the matplotlib version string.
    """
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=DPI, format="png", metadata={"Software": None})
    if "matplotlib.pyplot" in sys.modules:  # a figure made through pyplot is held by it until closed
        sys.modules["matplotlib.pyplot"].close(fig)


def default_processes() -> int:
    """2 where a second core is idle (1-minute load average below cores - 0.5, this process included), else 1.

    Measured on the IBM report (2 shared cores): in two processes the halves
    take 0.6-0.7 and 0.8-0.9 s of CPU against 1.3-1.5 s in one, so a free
    core can take about a third off the figures' wall time; with every core
    busy (load 3-4.7) two processes were 1.24x slower (median of 8 paired
    runs: the fork, and copy-on-write faults as the child touches the
    parent's objects).
    """
    cores = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except OSError:  # not every platform reports it
        return 1
    return 2 if cores >= 2 and load < cores - 0.5 else 1


def render(jobs: Sequence[Callable[[], object]], processes: int | None = None) -> None:
    """Run the figure jobs, in ``processes`` (1 or 2; default :func:`default_processes`) where the platform can fork.

    The child is forked after the artifacts are read and matplotlib is
    imported, so it starts warm; it takes every second job. An error in it
    comes back as the same dlqg error (or KeyboardInterrupt, or a
    RuntimeError naming it), raised once both halves have finished.
    """
    if processes is None:
        processes = default_processes()
    if processes < 2 or len(jobs) < 2 or not hasattr(os, "fork"):
        for job in jobs:
            job()
        return
    import pickle
    import warnings

    mine, theirs = list(jobs[0::2]), list(jobs[1::2])
    read_end, write_end = os.pipe()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # Python 3.12+ warns on fork of a threaded process
        pid = os.fork()
    if pid == 0:  # the child: never returns, never prints (stderr's lock may belong to another thread)
        os.close(read_end)
        warnings.simplefilter("ignore")
        sys.stdout = sys.stderr = open(os.devnull, "w")  # noqa: SIM115 - the process ends with os._exit
        code, payload = 0, b""
        try:
            for job in theirs:
                job()
        except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent
            code, payload = 1, pickle.dumps(_portable(exc))
        with os.fdopen(write_end, "wb") as fh:
            fh.write(payload)
        os._exit(code)
    os.close(write_end)
    try:
        for job in mine:
            job()
    finally:  # on Ctrl-C the child got SIGINT too: it cleans up its temporary files and ends
        with os.fdopen(read_end, "rb") as fh:
            payload = fh.read()
        os.waitpid(pid, 0)
    if payload:
        kind, args, kwargs = pickle.loads(payload)
        raise kind(*args, **kwargs)


def _portable(exc: BaseException) -> tuple[type, tuple, dict]:
    """(class, args, kwargs) that rebuild ``exc`` in another process (dlqg errors take keyword arguments)."""
    from ..errors import ArtifactError, ConfigError

    if isinstance(exc, ArtifactError):
        return ArtifactError, (exc.path, exc.message), {}
    if isinstance(exc, ConfigError):
        return ConfigError, (exc.message,), {"key": exc.key, "source": exc.source}
    if isinstance(exc, KeyboardInterrupt):
        return KeyboardInterrupt, (), {}
    return RuntimeError, (f"in a figure process: {type(exc).__name__}: {exc}",), {}
