"""The report's figures (paper figures 5-9 and more), each a function from checked artifacts to a figure.

Every ``*_figure`` function draws one :class:`matplotlib.figure.Figure` and returns it;
:func:`figure_plan` lists the figures a set of inputs makes, with their file
names, titles and captions, so that they can be drawn in any process.
Legends sit in a row of their own above the panels (or below them), where
they hide no data and need no search for a free corner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from ..artifacts import Artifact
from .canvas import figure_legend, grid, log_scale, new_figure, plot_line
from .ticks import decorate
from .inputs import ReportInputs, model_name, names, units

__all__ = ["PlannedFigure", "figure_plan", "FIGURE_NAMES", "staircase", "states_figure", "band_figure", "inputs_figure",
           "open_loop_figure", "gains_figure", "structure_figure", "cost_figure"]

#: Every file name a report may write (a re-run removes those it no longer makes).
FIGURE_NAMES = ("states.png", "states_band.png", "inputs.png", "open_loop.png", "gains.png", "structure.png",
                "cost.png")


@dataclass(frozen=True)
class PlannedFigure:
    """A figure to draw: its file name, its title and caption in ``index.md``, and how to draw it."""

    name: str
    title: str
    caption: str
    draw: Callable[[], object]
    #: Figures of one family reuse one figure object when drawn in one process (see :func:`.canvas.grid`).
    family: str = ""


def staircase(t: NDArray, u: NDArray, delay: float = 0.0) -> tuple[NDArray, NDArray]:
    """Points of the zero-order-hold staircase the plant receives: ``u[k]`` on ``[t[k] + delay, t[k+1] + delay)``.

    ``u[0]`` already from ``t[0]``; with a computation delay (docs/mathematics.md 5.8) the input
    computed at sample k switches at ``t_k + delay``.
    """
    if delay:
        t, u = np.concatenate([t[:1], t[:-1] + delay, t[-1:]]), np.concatenate([u[:1], u])
    return np.repeat(t, 2)[1:-1], np.repeat(u, 2, axis=0)


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def _state_labels(art: Artifact, n: int) -> list[str]:
    return [_label(a, u) for a, u in zip(names(art, "state", n), units(art, "state", n))]


def states_figure(c: Artifact, reuse: dict | None = None):
    """The ideal state and one closed-loop run, a panel a state (``states.png``)."""
    tn, x0, xs = c["t_nodes"], c["x_nodes"], c["stored/x"]
    n = x0.shape[1]
    fig, axes = grid(n, f"Ideal trajectory and closed-loop response of the {model_name(c)} model (one realisation)",
                     reuse=reuse)
    for i, ax in enumerate(axes):
        plot_line(ax, tn, x0[:, i], "k--", lw=1.4, label="ideal")
        if xs.shape[0]:
            plot_line(ax, tn, xs[0, :, i], "C0-", lw=1.2, label="response, run 1")
        ax.set_ylabel(_state_labels(c, n)[i])
    decorate(axes)  # after every panel is plotted: the shared limits are final
    figure_legend(fig, axes[0])
    return fig


def band_figure(c: Artifact, reuse: dict | None = None):
    """The Monte-Carlo mean and 2 sigma band of the state over the runs (``states_band.png``)."""
    t, tn, x0 = c["t_samples"], c["t_nodes"], c["x_nodes"]
    mean = c["x_nominal"] + c["dx_mean"]
    var = np.einsum("kii->ki", c["dx_second_moment"]) - c["dx_mean"] ** 2
    sd = np.sqrt(np.maximum(var, 0.0))
    xs = c["stored/x"]
    n = x0.shape[1]
    fig, axes = grid(n, f"Monte-Carlo band of the {model_name(c)} model: mean and 2 sigma over "
                        f"{c['runs/cost'].size} runs", reuse=reuse)
    for i, ax in enumerate(axes):
        for r in range(min(xs.shape[0], 10)):
            plot_line(ax, tn, xs[r, :, i], color="0.6", lw=0.5, alpha=0.6,
                      label="stored runs" if r == 0 else None)
        ax.fill_between(t, mean[:, i] - 2 * sd[:, i], mean[:, i] + 2 * sd[:, i], color="C0", alpha=0.3,
                        label="mean ± 2σ at the samples")
        ax.plot(t, mean[:, i], "C0-", lw=1.2, label="Monte-Carlo mean")
        plot_line(ax, tn, x0[:, i], "k--", lw=1.2, label="ideal")
        ax.set_ylabel(_state_labels(c, n)[i])
    decorate(axes)  # after every panel is plotted: the shared limits are final
    figure_legend(fig, axes[0])
    return fig


def inputs_figure(c: Artifact):
    """The ideal and one run's actual input, as the plant receives them (``inputs.png``)."""
    t, u0, us = c["t_samples"], c["u_nominal"], c["stored/u"]
    m = u0.shape[1]
    bound = c.attrs.get("u_max")
    labels = [_label(a, u) for a, u in zip(names(c, "input", m), units(c, "input", m))]
    delay = float(c.attrs.get("delay", 0.0) or 0.0)
    title = f"Ideal and actual input of the {model_name(c)} model"
    if delay:
        title += f", switching {delay * 1e3:.4g} ms after each sample"
    fig, axes = grid(m, title, panel=(4.4, 2.3))
    for i, ax in enumerate(axes):
        plot_line(ax, *staircase(t, u0[:, i], delay), "k--", lw=1.4, label="ideal u0")
        if us.shape[0]:
            plot_line(ax, *staircase(t, us[0, :, i], delay), "C1-", lw=1.2, label="actual, run 1")
        if bound is not None:
            for sign in (1, -1):
                ax.axhline(sign * bound[i], color="C3", lw=1, ls=":", label="bound" if sign == 1 else None)
        ax.set_ylabel(labels[i])
    decorate(axes)  # after every panel is plotted: the shared limits are final
    figure_legend(fig, axes[0])
    return fig


def open_loop_figure(o: Artifact, c: Artifact, reuse: dict | None = None):
    """The ideal input alone applied to the uncertain plant (``open_loop.png``)."""
    tn, x0 = o["t_nodes"], o["x_nodes"]
    xo, xc = o["stored/x"], c["stored/x"]
    n = x0.shape[1]
    fig, axes = grid(n, f"Ideal input only (open loop): response of the uncertain {model_name(o)} model", reuse=reuse)
    for i, ax in enumerate(axes):
        plot_line(ax, tn, x0[:, i], "k--", lw=1.4, label="ideal")
        for r in range(min(xo.shape[0], 5)):
            plot_line(ax, tn, xo[r, :, i], "C3-", lw=0.9, alpha=0.8, label="open loop" if r == 0 else None)
        if xc.shape[0]:
            plot_line(ax, tn, xc[0, :, i], "C0-", lw=0.9, label="closed loop, run 1")
        ax.set_ylabel(_state_labels(o, n)[i])
    decorate(axes)  # after every panel is plotted: the shared limits are final
    figure_legend(fig, axes[0])
    return fig


def _legend_columns(labels: list[str], width: float) -> int:
    """Columns of a legend of ``labels`` in 7-point type that fit ``width`` inches."""
    per_column = 0.055 * max(len(s) for s in labels) + 0.55  # measured: ~0.055 in per character, handle and gap
    return max(1, int(width / per_column))


def _line_style(k: int) -> dict[str, str]:
    """The k-th of many lines in one panel: the ten colours of the cycle, then again dashed, dotted, ..."""
    return {"color": f"C{k % 10}", "linestyle": ("-", "--", ":", "-.")[k // 10 % 4]}


def gains_figure(d: Artifact):
    """The regulator gains L_k and the predictor gains H_k over time (``gains.png``)."""
    t, L, H = d["t_samples"], d["L"], d["H"]
    m, n = L.shape[1:]
    p = H.shape[2]
    sn, inn, on = names(d, "state", n), names(d, "input", m), names(d, "output", p)
    l_labels = [f"L[{inn[i]}, {sn[j]}]" for i in range(m) for j in range(n)]
    h_labels = [f"H[{sn[i]}, {on[j]}]" for i in range(n) for j in range(p)]
    width, panel_w, panel_h = 11.0, 4.6, 2.9
    columns = [_legend_columns(lab, panel_w) for lab in (l_labels, h_labels)]
    legend_rows = max(math.ceil(len(lab) / c) for lab, c in zip((l_labels, h_labels), columns))
    legend_h = 0.155 * legend_rows + 0.1  # inches under the x label (measured: 0.15 in a row of 7-point type)
    height = 0.45 + panel_h + 0.5 + legend_h
    fig = new_figure(width, height)
    axes = fig.subplots(1, 2)
    fig.subplots_adjust(left=0.75 / width, right=1 - 0.2 / width, top=1 - 0.45 / height,
                        bottom=(0.5 + legend_h) / height, wspace=0.8 / panel_w)
    for k, (i, j) in enumerate((i, j) for i in range(m) for j in range(n)):
        axes[0].plot(*staircase(t, L[:, i, j]), lw=1, label=l_labels[k], **_line_style(k))
    axes[0].set_title(f"regulator gains L_k ({d.attrs.get('method')}), {model_name(d)} model")
    axes[0].set_ylabel("input per unit state")
    for k, (i, j) in enumerate((i, j) for i in range(n) for j in range(p)):
        axes[1].plot(*staircase(t, H[:, i, j]), lw=1, label=h_labels[k], **_line_style(k))
    axes[1].set_title("predictor gains H_k")
    axes[1].set_ylabel("state per unit output")
    for ax in axes:
        ax.set_xlabel("t [s]")
    decorate(axes)
    for ax, ncol in zip(axes, columns):
        ax.legend(fontsize=7, ncol=ncol, loc="upper center", bbox_to_anchor=(0.5, -0.45 / panel_h),
                  frameon=False, borderaxespad=0.0)
    return fig


#: Where a smallest scaled singular value of 0 is drawn on the log axis (below any round-off).
_SIGMA_FLOOR = 1e-18


def structure_figure(d: Artifact):
    """Smallest scaled singular values over time: sampled (solid) against continuous (broken), per window."""
    fig, axes = grid(2, f"Controllability and reconstructibility of the sampled linearization, {model_name(d)} "
                        f"model ({int(d.attrs['analysis_window'])}-sample windows)", legend_rows=1,
                     xlabel="window start t_k [s]")
    t = d["analysis/t_start"]
    rtol = float(d.attrs["analysis_rtol"])
    for ax, kind in zip(axes, ("reachability", "reconstructibility")):
        for name, style, label in (("sigma", "C0-", "sampled"), ("sigma_continuous", "k--", "continuous")):
            sigma = np.maximum(d[f"analysis/{kind}/{name}"], _SIGMA_FLOOR)
            ax.plot(t, sigma, style, lw=1.3, marker="o" if name == "sigma" else None, ms=2.5, label=label)
        ax.axhline(rtol, color="C3", ls=":", lw=1.2, label=f"analysis.rtol = {rtol:g}")
        log_scale(ax, "y")
        ax.set_ylabel(f"{kind}: smallest scaled s.v.")
    decorate(axes)
    figure_legend(fig, axes[0])
    return fig


def cost_figure(c: Artifact, o: Artifact | None):
    """The distribution of the true cost over the runs, its mean and prediction (``cost.png``)."""
    cost = c["runs/cost"]
    fig, axes = grid(1, "", panel=(5.4, 2.9), sharex=False, legend_rows=2, xlabel="true cost J (eq. 9) of one run")
    ax = axes[0]
    positive = cost.min() > 0 and (o is None or o["runs/cost"].min() > 0)
    bins = np.geomspace(cost.min(), cost.max() * 1.0001, 40) if positive else 40
    # stepfilled: one polygon per histogram, which looks like the default's gapless bars, one patch per bin
    ax.hist(cost, bins=bins, histtype="stepfilled", color="C0", alpha=0.7, label=f"closed loop ({cost.size} runs)")
    if o is not None:
        oc = o["runs/cost"]
        obins = np.geomspace(oc.min(), oc.max() * 1.0001, 40) if positive else 40
        ax.hist(oc, bins=obins, histtype="stepfilled", color="C3", alpha=0.5, label="open loop")
    ax.axvline(float(c.attrs["mean_cost"]), color="C0", lw=2, label="Monte-Carlo mean")
    pred = c.attrs.get("predicted_cost")
    if pred is not None and np.isfinite(pred):
        ax.axvline(float(pred), color="k", ls="--", lw=1.5, label="predicted (linear)")
    if positive:
        log_scale(ax, "x")
    ax.set_ylabel("runs")
    decorate(axes)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 1 - 0.1 / fig.get_figheight()), ncol=2,
               fontsize=8, frameon=False, borderaxespad=0.0)
    return fig


def figure_plan(inputs: ReportInputs) -> list[PlannedFigure]:
    """The figures these inputs make, in the order ``index.md`` shows them."""
    c, o, d = inputs.closed, inputs.open, inputs.design
    grids: dict = {}  # the state figures share one n-panel figure per process
    plan = [
        PlannedFigure("states.png", "States: one realisation",
                      "Ideal state (broken) and the closed-loop response of one Monte-Carlo run (solid), "
                      "at every integration node (paper figures 5a-8a).", lambda: states_figure(c, grids), "states"),
        PlannedFigure("states_band.png", "States: Monte-Carlo band",
                      "Mean and mean ± 2 standard deviations of the state at the sampling instants over all runs "
                      "(shaded), stored runs in grey, ideal state broken.", lambda: band_figure(c, grids), "states"),
        PlannedFigure("inputs.png", "Inputs",
                      "Ideal (broken) and actual (solid) piecewise-constant inputs of one run, "
                      "with the input bounds dotted (paper figures 5b-8b)"
                      + (f"; each switches at t_k + {float(c.attrs['delay']) * 1e3:.4g} ms, when the plant "
                         "receives it (design.delay)." if c.attrs.get("delay") else "."), lambda: inputs_figure(c)),
    ]
    if o is not None:
        plan.append(PlannedFigure("open_loop.png", "Open loop",
                                  "The ideal input applied alone to the uncertain plant (red, up to five runs; "
                                  "paper figure 9) against the ideal state (broken) and one closed-loop run (blue).",
                                  lambda: open_loop_figure(o, c, grids), "states"))
    if d is not None:
        plan.append(PlannedFigure("gains.png", "Gains",
                                  "The time-varying gains computed off-line: du_k = -L_k dxhat_k and the "
                                  "one-step-ahead predictor gain H_k, held over each sampling interval.",
                                  lambda: gains_figure(d)))
    if d is not None and "analysis/t_start" in d:
        plan.append(PlannedFigure("structure.png", "Controllability and reconstructibility",
                                  "Smallest scaled singular value of the reachability and reconstructibility "
                                  "Gramians of each window of the sampled linearization (solid) and of its "
                                  "continuous counterpart (broken): 0 (drawn at 1e-18) where a direction of the "
                                  "state cannot be reached or seen; units do not change it.",
                                  lambda: structure_figure(d)))
    plan.append(PlannedFigure("cost.png", "Cost distribution",
                              "Distribution of the true continuous-time cost (eq. 9) over the runs, "
                              "its mean, and the design's linear prediction.", lambda: cost_figure(c, o)))
    return plan
