"""Axis decoration (ticks, tick labels, axis labels, grid lines) as a few artists per axis, not five per tick.

matplotlib draws an axis as one :class:`~matplotlib.axis.Tick` per tick
location, each made of two tick lines, a grid line and two texts, and
places the axis label by measuring every tick label of every shared
sibling. Measured on the IBM report's six figures (py-spy, one process):
``Axis.draw`` was half of the drawing time, making the tick objects alone
15 %. :func:`decorate` keeps matplotlib's locators and formatters (so the
tick values and their text are the ones matplotlib would choose), hides the
axis, and draws the same things as one marker line per axis and tick set,
one text per label, two grid line collections and the axis labels.

Sizes, pads and colours come from matplotlib's rcParams (``xtick.major.size``,
``xtick.major.pad``, ``axes.labelpad``, ...), so the figures look as they did,
with one departure where the report puts a title or a legend row right over
the axes (matplotlib writes a multiplier such as ``1e6`` over the top left
corner, under them): tick labels never take an additive offset (they read
300.05, not 0.05 and "+3e2"), and a multiplier goes into the axis label
("x1 [m] (×1e−6)"), written at the corner only for an axis without a label.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["decorate", "tick_values", "gridlines"]


def tick_values(axis, which: str = "major") -> tuple[list[float], list[str]]:
    """The ticks matplotlib would draw on ``axis`` (within its view interval, ends included) and their labels.

    Parameters
    ----------
    axis : matplotlib.axis.Axis
        With its final limits (call once everything is plotted).
    which : {"major", "minor"}

    Returns
    -------
    values : list of float
    labels : list of str
        The formatter's text, "" where it writes none (e.g. minor ticks of a log axis over many decades).
    """
    # as matplotlib's Axis._update_ticks: format every location (a FixedFormatter labels by position), drop
    # the minor ones on a major one (get_minorticklocs), then keep those in the view interval up to 1e-10 of
    # its span in the scale's coordinates (a tick on a limit survives rounding; log axes compared in log)
    if which == "major":
        locs, formatter = np.asarray(axis.get_majorticklocs(), dtype=float), axis.get_major_formatter()
    else:
        locs, formatter = np.asarray(axis.get_minorticklocs(), dtype=float), axis.get_minor_formatter()
    labels = list(formatter.format_ticks(locs)) if locs.size else []
    transform = axis.get_transform()
    with np.errstate(invalid="ignore", divide="ignore"):  # a log axis maps 0 and below to NaN: not in view
        low, high = sorted(transform.transform(np.asarray(axis.get_view_interval(), dtype=float)))
        where = transform.transform(locs) if locs.size else locs
    slack = 1e-10 * (high - low)
    keep = [i for i, t in enumerate(where) if low - slack <= t <= high + slack]
    values = [float(locs[i]) for i in keep]
    labels = [labels[i] for i in keep]
    return values, labels


def _shift(fig, dx: float, dy: float):
    """A translation by (``dx``, ``dy``) typographic points: an artist's place relative to the axes."""
    from matplotlib.transforms import ScaledTranslation

    return ScaledTranslation(dx / 72, dy / 72, fig.dpi_scale_trans)


def _rc(axis_name: str, which: str) -> dict[str, float | str]:
    """matplotlib's style of the ``which`` ticks of the x or y axis (sizes in points)."""
    import matplotlib as mpl

    rc, prefix = mpl.rcParams, f"{axis_name}tick"
    color = rc[f"{prefix}.color"]
    labelcolor = rc[f"{prefix}.labelcolor"]
    return {"size": rc[f"{prefix}.{which}.size"], "width": rc[f"{prefix}.{which}.width"],
            "pad": rc[f"{prefix}.{which}.pad"], "color": color, "labelsize": rc[f"{prefix}.labelsize"],
            "labelcolor": color if labelcolor == "inherit" else labelcolor}


def gridlines(ax, xs: Sequence[float], ys: Sequence[float]) -> None:
    """Light grid lines at ``xs`` and ``ys``, as two line collections (the look of ``ax.grid(alpha=0.3)``)."""
    from matplotlib.collections import LineCollection

    style = {"colors": "#b0b0b0", "linewidths": 0.8, "alpha": 0.3, "zorder": 0.5}
    ax.add_collection(LineCollection([[(x, 0.0), (x, 1.0)] for x in xs], transform=ax.get_xaxis_transform(), **style),
                      autolim=False)
    ax.add_collection(LineCollection([[(0.0, y), (1.0, y)] for y in ys], transform=ax.get_yaxis_transform(), **style),
                      autolim=False)


def _ticks(ax, name: str, which: str, ticks: Sequence[float], labels: Sequence[str], show_labels: bool) -> float:
    """The tick marks of one tick set as one marker line, and its labels as texts, placed as matplotlib does.

    Returns how far the labels (without labels, the marks) reach from the spine, in points: under the x
    axis, left of the y axis.
    """
    from matplotlib.lines import Line2D
    from matplotlib.markers import TICKDOWN, TICKLEFT

    fig, rc = ax.get_figure(), _rc(name, which)
    base = ax.get_xaxis_transform() if name == "x" else ax.get_yaxis_transform()
    zeros = [0.0] * len(ticks)
    ax.add_artist(Line2D(*((ticks, zeros) if name == "x" else (zeros, ticks)), transform=base,
                         marker=TICKDOWN if name == "x" else TICKLEFT, markersize=rc["size"],
                         markeredgewidth=rc["width"], color=rc["color"], linestyle="none", clip_on=False))
    if not show_labels:
        return rc["size"]  # the marks' length: matplotlib measures the spine with its ticks
    offset = rc["size"] + rc["pad"]
    style = {"fontsize": rc["labelsize"], "color": rc["labelcolor"], "clip_on": False}
    renderer = fig.canvas.get_renderer()
    reach = 0.0
    for value, label in zip(ticks, labels):
        if not label:
            continue
        if name == "x":
            text = ax.text(value, 0.0, label, transform=base + _shift(fig, 0, -offset), ha="center", va="top",
                           **style)
            extent = text.get_window_extent(renderer).height
        else:
            text = ax.text(0.0, value, label, transform=base + _shift(fig, -offset, 0), ha="right",
                           va="center_baseline", **style)
            extent = text.get_window_extent(renderer).width
        reach = max(reach, offset + extent * 72 / fig.dpi)
    return reach


def _check_supported(ax) -> None:
    """Raise ValueError for a tick style :func:`decorate` does not draw (it draws the report's: matplotlib's
    defaults, ticks out on the bottom and left spines, labels there or hidden)."""
    import matplotlib as mpl

    for name, axis, drawn, other in (("x", ax.xaxis, "bottom", "top"), ("y", ax.yaxis, "left", "right")):
        params = axis.get_tick_params(which="major")
        direction = params.get("direction", mpl.rcParams[f"{name}tick.direction"])
        if direction != "out":
            raise ValueError(f"decorate draws ticks pointing out; the {name} axis has direction={direction!r}")
        if not params.get(drawn, True) or params.get(other, False) or params.get(f"label{other}", False):
            raise ValueError(f"decorate draws {name} ticks on the {drawn} spine only; the {name} axis has "
                             f"{ {k: v for k, v in params.items() if k in (drawn, other, 'label' + other)} }")


def decorate(axes: Sequence, *, grid: bool = True) -> None:
    """Draw the ticks, tick labels, axis labels (and grid lines) of ``axes`` as few artists; hide their axes.

    Call once everything is plotted on every one of ``axes`` (shared limits
    are then final). The tick labels of an axes are drawn where matplotlib
    would show them (``labelbottom`` and ``labelleft`` of its tick parameters:
    a panel of a shared-x column shows them on the lowest one only); other
    tick styles (ticks in, on the top or right) are a ValueError. The axis labels are
    the ones set with ``set_xlabel`` / ``set_ylabel`` (with a formatter's
    multiplier appended), and the multiplier of an axis without a label is
    written where matplotlib writes it: 3 points under the x tick labels at
    the right end, 3 points over the top left corner.
    """
    import matplotlib as mpl
    from matplotlib.ticker import ScalarFormatter

    rc = mpl.rcParams
    label_style = {"fontsize": rc["axes.labelsize"], "color": rc["axes.labelcolor"], "clip_on": False}
    for ax in axes:
        _check_supported(ax)  # before anything is changed or added
        fig = ax.get_figure()
        xaxis, yaxis = ax.xaxis, ax.yaxis
        for axis in (xaxis, yaxis):
            if isinstance(axis.get_major_formatter(), ScalarFormatter):
                axis.get_major_formatter().set_useOffset(False)  # the labels are the values (module docstring)
        values = {name: {which: tick_values(axis, which) for which in ("major", "minor")}
                  for name, axis in (("x", xaxis), ("y", yaxis))}
        if grid:
            gridlines(ax, values["x"]["major"][0], values["y"]["major"][0])
        show_x = bool(xaxis.get_tick_params(which="major").get("labelbottom", True))
        show_y = bool(yaxis.get_tick_params(which="major").get("labelleft", True))
        # how far the tick labels reach from the spine (points): the axis label goes beyond
        below = max([_ticks(ax, "x", which, *values["x"][which], show_x) for which in ("major", "minor")
                     if values["x"][which][0]], default=0.0)
        left = max([_ticks(ax, "y", which, *values["y"][which], show_y) for which in ("major", "minor")
                    if values["y"][which][0]], default=0.0)
        # a multiplier ("1e6"; never an offset, see above) goes into the axis label, or at the corner without one
        x_offset = xaxis.get_major_formatter().get_offset() if values["x"]["major"][0] and show_x else ""
        y_offset = yaxis.get_major_formatter().get_offset() if values["y"]["major"][0] and show_y else ""
        pad = rc["axes.labelpad"]
        if xaxis.get_label_text():
            text = xaxis.get_label_text() + (f" (×{x_offset})" if x_offset else "")
            ax.text(0.5, 0.0, text, transform=ax.transAxes + _shift(fig, 0, -(below + pad)), ha="center", va="top",
                    **label_style)
            x_offset = ""
        if yaxis.get_label_text():
            text = yaxis.get_label_text() + (f" (×{y_offset})" if y_offset else "")
            ax.text(0.0, 0.5, text, transform=ax.transAxes + _shift(fig, -(left + pad), 0), ha="center",
                    va="bottom", rotation=90, rotation_mode="anchor", **label_style)
            y_offset = ""
        if x_offset:
            x_rc = _rc("x", "major")
            ax.text(1.0, 0.0, x_offset, transform=ax.transAxes + _shift(fig, 0, -below - 3.0), ha="right", va="top",
                    fontsize=x_rc["labelsize"], color=x_rc["labelcolor"], clip_on=False)
        if y_offset:
            y_rc = _rc("y", "major")
            ax.text(0.0, 1.0, y_offset, transform=ax.transAxes + _shift(fig, 0, 3.0), ha="left", va="baseline",
                    fontsize=y_rc["labelsize"], color=y_rc["labelcolor"], clip_on=False)
        xaxis.set_visible(False)
        yaxis.set_visible(False)
