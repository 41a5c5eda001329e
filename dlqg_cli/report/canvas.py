"""Figures without pyplot: fixed-margin grids on the Agg canvas, thinned lines, plain-text log labels, atomic PNGs.

Why not pyplot and constrained_layout: importing pyplot costs about 0.25 s more
than :class:`matplotlib.figure.Figure` with an Agg canvas, and
constrained_layout draws every figure twice (measured 2x). The report's grids
are regular, so margins fixed in inches do the same job.
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..artifacts import atomic_path

__all__ = ["DPI", "new_figure", "grid", "figure_legend", "thin", "plot_line", "log_scale",
           "plain_text_math", "save_figure", "pyplot"]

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


#: Exponent characters: 10^{-3} written as 10⁻³.
_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")
_MATHDEFAULT = re.compile(r"\$\\mathdefault\{(.*)\}\$")
_EXPONENT = re.compile(r"\^\{(-?[0-9]+)\}")


def plain_text_math(label: str) -> str:
    r"""A log-axis tick label of matplotlib's (``$\mathdefault{2\times10^{-3}}$``) as plain text (``2×10⁻³``).

    The same characters mathtext draws, without mathtext: building its parser
    for the first label of a process cost 0.07-0.1 s (measured on the cost
    figure). Anything but a number, ``\times`` and integer exponents is
    returned as it was, for mathtext to draw.
    """
    match = _MATHDEFAULT.fullmatch(label)
    if match is None:
        return label
    body = _EXPONENT.sub(lambda m: m.group(1).translate(_SUPERSCRIPT), match.group(1).replace(r"\times", "×"))
    if any(c in body for c in "\\{}^_$"):
        return label
    return body.replace("-", "−")  # mathtext's minus sign


def log_scale(ax, axis: str = "x") -> None:
    """A log scale on ``axis`` whose tick labels are plain text (see :func:`plain_text_math`), major and minor."""
    from matplotlib.ticker import LogFormatterSciNotation

    class PlainLogFormatter(LogFormatterSciNotation):
        def __call__(self, x, pos=None):
            return plain_text_math(super().__call__(x, pos))

    getattr(ax, f"set_{axis}scale")("log")
    target = ax.xaxis if axis == "x" else ax.yaxis
    # the formatters matplotlib's log scale sets (matplotlib.scale.LogScale), in plain text
    target.set_major_formatter(PlainLogFormatter(10))
    target.set_minor_formatter(PlainLogFormatter(10, labelOnlyBase=False))


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display needed), for callers that want pyplot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> None:
    """Save a figure as PNG atomically and free it.

    The pixels are matplotlib's Agg rendering, as ``savefig`` draws them; the
    file is written by Pillow directly, as RGB where the figure is opaque
    (every report figure is: its alpha channel is 255 throughout) and at zlib
    level 1. Measured on the IBM report's six figures: encoding took 0.36 s
    of CPU as RGBA at matplotlib's level 6, 0.18 s as RGB at level 1, and the
    files came out 6 % smaller (784 against 737 kB). No ``Software`` text, so
    the bytes depend only on what is drawn, not on the library versions.
    """
    from PIL import Image

    if fig.dpi != DPI:  # a figure made elsewhere (pyplot's default is 100) is saved at the report's resolution
        fig.set_dpi(DPI)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    image = Image.fromarray(rgba[..., :3] if (rgba[..., 3] == 255).all() else rgba)
    with atomic_path(path) as tmp:
        image.save(tmp, format="PNG", compress_level=1, dpi=(DPI, DPI))
    if "matplotlib.pyplot" in sys.modules:  # a figure made through pyplot is held by it until closed
        sys.modules["matplotlib.pyplot"].close(fig)
