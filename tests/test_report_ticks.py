"""decorate() draws an axes' ticks, labels and axis labels as matplotlib's own axis does, pixel for pixel.

The independent truth is matplotlib itself: each case is drawn twice, once
with matplotlib's axes and once decorated, and the two renderings must be
the same image (the report's six figures came out byte for byte the same).
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from dlqg_cli.report.canvas import grid, log_scale, new_figure  # noqa: E402
from dlqg_cli.report.ticks import decorate, tick_values  # noqa: E402


def _pixels(fig) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba()).copy()


def _single(x, y, *, logx: bool = False, xlabel: str = "t [s]", ylabel: str = "y [m]"):
    fig = new_figure(5.0, 3.2)
    ax = fig.add_axes((0.2, 0.2, 0.7, 0.65))
    ax.plot(x, y, "k-")
    if logx:
        log_scale(ax, "x")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    return fig, [ax]


CASES = {
    "plain": lambda: _single(np.linspace(0, 1.4, 50), np.sin(np.linspace(0, 6, 50)) * 5),
    "negative and wide": lambda: _single(np.linspace(-300, 20, 50), np.linspace(-0.002, 0.0045, 50)),
    "multiplier 1e6": lambda: _single(np.linspace(0, 1, 20), np.linspace(2e6, 9e6, 20)),
    "additive offset": lambda: _single(np.linspace(0, 1, 20), np.linspace(1000.1, 1000.5, 20)),
    "x offset": lambda: _single(np.linspace(5e5, 5e5 + 0.3, 20), np.linspace(0, 1, 20)),
    "log, one decade (minor labels)": lambda: _single(np.geomspace(2, 9, 30), np.linspace(0, 40, 30), logx=True),
    "log, five decades": lambda: _single(np.geomspace(1e-3, 1e2, 30), np.linspace(0, 40, 30), logx=True),
    "no axis labels": lambda: _single(np.linspace(0, 1, 5), np.linspace(0, 1, 5), xlabel="", ylabel=""),
}


@pytest.mark.parametrize("case", list(CASES))
def test_decorated_axes_look_as_matplotlib_draws_them(case):
    fig, _ = CASES[case]()
    native = _pixels(fig)
    fig, axes = CASES[case]()
    decorate(axes, grid=False)
    assert not axes[0].xaxis.get_visible()  # matplotlib's own axis is not drawn too
    decorated = _pixels(fig)
    different = np.abs(native.astype(int) - decorated.astype(int)).max(axis=2) > 0
    assert different.sum() == 0, f"{different.sum()} pixels differ"


def test_shared_column_labels_only_the_lowest_panel():
    def make():
        fig, axes = grid(4, "four panels", reuse=None)
        for i, ax in enumerate(axes):
            ax.plot(np.linspace(0, 2, 40), np.cos(np.linspace(0, 2, 40) * (i + 1)) * 10 ** i)
            ax.set_ylabel(f"x{i + 1}")
        return fig, axes

    fig, _ = make()
    native = _pixels(fig)
    fig, axes = make()
    decorate(axes, grid=False)
    assert np.array_equal(native, _pixels(fig))


@pytest.mark.parametrize("logx", [False, True])
def test_tick_values_and_labels_are_matplotlibs_within_the_limits(logx):
    fig, (ax,) = _single(np.geomspace(0.013, 0.987, 9), np.linspace(-3.3, 7.1, 9), logx=logx)
    ours = {which: tick_values(ax.xaxis, which) for which in ("major", "minor")}
    fig.canvas.draw()  # matplotlib's own ticks, as it draws them
    low, high = ax.get_xlim()
    for which, ticks in (("major", ax.xaxis.get_major_ticks()), ("minor", ax.xaxis.get_minor_ticks())):
        drawn = [(t.get_loc(), t.label1.get_text()) for t in ticks
                 if low <= t.get_loc() <= high and t.get_visible()]
        values, labels = ours[which]
        assert values == pytest.approx([v for v, _ in drawn], rel=1e-12)
        assert labels == [label for _, label in drawn]
    assert ours["major"][0]  # the case has ticks to compare


def test_decorate_draws_grid_lines_at_the_major_ticks():
    fig = new_figure(4, 3)
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 10])
    decorate([ax])
    xs = [seg[0][0] for seg in ax.collections[0].get_segments()]
    ys = [seg[0][1] for seg in ax.collections[1].get_segments()]
    assert xs == tick_values(ax.xaxis)[0] and ys == tick_values(ax.yaxis)[0]
