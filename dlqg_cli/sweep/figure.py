"""The sweep's figure: the true cost of each method, and t_f, against the first numeric swept key."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .grid import toml_value
from .output import SweepTable

__all__ = ["figure"]


def figure(table: SweepTable, png: Path) -> Path:
    """Monte-Carlo (± 2 SE) and predicted cost per method, and t_f, against the first numeric key."""
    from ..report.canvas import new_figure, save_figure  # matplotlib without pyplot (faster to import)
    from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

    keys, rows = table.grid.keys, table.rows()
    values = [table.grid.point(i) for i in table.points]
    scalar = [a for a in range(len(keys)) if all(isinstance(v[a], (int, float)) and not isinstance(v[a], bool)
                                                  for v in values)]
    # x: the first key with numbers for values; else the first key's values in their order, as labels
    xa, numeric = (scalar[0], True) if scalar else (0, False)
    axis_values = list(table.grid.axes[xa].values)
    x = np.array([v[xa] if numeric else axis_values.index(v[xa]) for v in values], dtype=float)
    others = [a for a in range(len(keys)) if a != xa]
    series: dict[str, list[int]] = {}
    for row_index, v in enumerate(values):
        label = ", ".join(f"{keys[a]}={toml_value(v[a])}" for a in others)
        series.setdefault(label, []).append(row_index)
    # fixed margins: constrained_layout would double the time of the figure
    fig = new_figure(11, 4)
    ax1, ax2 = fig.subplots(1, 2)
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.15, top=0.97, wspace=0.22)
    M = len(table.methods)
    for s, (label, idx) in enumerate(series.items()):
        idx = sorted(idx, key=lambda r: x[r])
        for j, m in enumerate(table.methods):
            ok = [r for r in idx if rows[r][j].ok]
            if not ok:
                continue
            # methods often nearly coincide (digital and discrete): offset markers keep every curve visible
            span = float(np.ptp(x)) or 1.0
            shift = 0.005 * span * (j - (M - 1) / 2)
            name = f"{m}{': ' + label if label else ''}"
            color = f"C{(s * M + j) % 10}"
            ax1.errorbar(x[ok] + shift, [rows[r][j].mc_mean for r in ok], yerr=[2 * rows[r][j].mc_se for r in ok],
                         marker="osD"[j % 3], ms=5, capsize=3, color=color, ls="-", label=f"{name}: Monte-Carlo")
            ax1.plot(x[ok], [rows[r][j].predicted for r in ok], ls=("--", ":", "-.")[j % 3], lw=1.5, color=color,
                     label=f"{name}: predicted")
        tf = [r for r in idx if math.isfinite(rows[r][0].final_time)]
        ax2.plot(x[tf], [rows[r][0].final_time for r in tf], "o-", color=f"C{s % 10}", label=label or None)
    for ax in (ax1, ax2):
        ax.set_xlabel(keys[xa])
        ax.grid(alpha=0.3)
        if not numeric:
            ax.set_xticks(range(len(axis_values)), [toml_value(v) for v in axis_values], fontsize=8)
    ax1.set_ylabel("true cost J (Monte-Carlo ± 2 SE, predicted)")
    ax1.set_yscale("log")
    lo, hi = ax1.get_ylim()
    # labels even within one decade, not crowded over several
    ax1.yaxis.set_major_locator(LogLocator(subs=(1.0, 1.5, 2.0, 3.0, 5.0, 7.0) if hi / lo < 30 else (1.0, 2.0, 5.0)))
    ax1.yaxis.set_major_formatter(ScalarFormatter())  # 200, not 2x10^2
    ax1.yaxis.set_minor_formatter(NullFormatter())
    if ax1.get_legend_handles_labels()[0]:
        ax1.legend(fontsize=6)
    ax2.set_ylabel("final time t_f [s]")
    if len(series) > 1:
        ax2.legend(fontsize=6)
    save_figure(fig, png)
    return png
