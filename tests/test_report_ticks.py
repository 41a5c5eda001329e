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


def _hidden_y_labels():
    fig, axes = _single(np.linspace(0, 1.4, 50), np.linspace(-2, 3, 50))
    axes[0].tick_params(labelleft=False)
    return fig, axes


def _inverted_log():
    fig, axes = _single(np.linspace(0, 1, 30), np.geomspace(3, 3e3, 30))
    axes[0].set_yscale("log")
    axes[0].invert_xaxis()
    return fig, axes


CASES = {
    "plain": lambda: _single(np.linspace(0, 1.4, 50), np.sin(np.linspace(0, 6, 50)) * 5),
    "negative and wide": lambda: _single(np.linspace(-300, 20, 50), np.linspace(-0.002, 0.0045, 50)),
    # a multiplier is drawn where matplotlib draws it only on an axis without a label (else it joins the label)
    "multiplier 1e6, no labels": lambda: _single(np.linspace(0, 1, 20), np.linspace(2e6, 9e6, 20), xlabel="",
                                                 ylabel=""),
    "x multiplier 1e-7, no labels": lambda: _single(np.linspace(0, 3e-7, 20), np.linspace(0, 1, 20), xlabel="",
                                                    ylabel=""),
    "log, one decade (minor labels)": lambda: _single(np.geomspace(2, 9, 30), np.linspace(0, 40, 30), logx=True),
    "log, five decades": lambda: _single(np.geomspace(1e-3, 1e2, 30), np.linspace(0, 40, 30), logx=True),
    "no axis labels": lambda: _single(np.linspace(0, 1, 5), np.linspace(0, 1, 5), xlabel="", ylabel=""),
    "y tick labels hidden": lambda: _hidden_y_labels(),
    "inverted, log y": lambda: _inverted_log(),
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


def _drawn_texts(artist):
    """The texts under ``artist`` that a draw shows (none under a hidden artist, such as a decorated axis)."""
    from matplotlib.text import Text

    if not artist.get_visible():
        return
    if isinstance(artist, Text) and artist.get_text():
        yield artist
    for child in artist.get_children():
        yield from _drawn_texts(child)


def _texts(fig) -> list[str]:
    return [t.get_text() for t in _drawn_texts(fig)]


def test_a_multiplier_joins_the_axis_label():
    fig, axes = _single(np.linspace(0, 1, 20), np.linspace(2e6, 9e6, 20), ylabel="x1 [m]")
    decorate(axes)
    texts = _texts(fig)
    assert "x1 [m] (×1e6)" in texts and "1e6" not in texts
    assert {"2", "8"} <= set(texts)  # the tick labels are in units of the multiplier


def test_tick_labels_take_no_additive_offset():
    """matplotlib would write 0.1 .. 0.5 and "+1e3" over the axes (under the report's title or legend row)."""
    fig, axes = _single(np.linspace(0, 1, 20), np.linspace(1000.1, 1000.5, 20))
    decorate(axes)
    texts = _texts(fig)
    assert "1000.1" in texts and "1000.5" in texts and not any(t.startswith("+") for t in texts)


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


def test_fixed_labels_stay_on_their_ticks_when_some_lie_outside_the_limits():
    """A FixedFormatter labels by position: matplotlib formats every location, then drops those out of view."""
    from matplotlib.ticker import FixedFormatter, FixedLocator

    fig, (ax,) = _single(np.linspace(0.5, 3.5, 5), np.linspace(0, 1, 5))
    ax.xaxis.set_major_locator(FixedLocator([0, 1, 2, 3]))
    ax.xaxis.set_major_formatter(FixedFormatter(list("abcd")))
    ax.set_xlim(0.5, 3.5)
    assert tick_values(ax.xaxis) == ([1.0, 2.0, 3.0], ["b", "c", "d"])
    native = _pixels(fig)
    decorate([ax], grid=False)
    assert np.array_equal(native, _pixels(fig))


@pytest.mark.parametrize("style", [{"direction": "in"}, {"top": True}, {"labelright": True}, {"left": False}])
def test_a_tick_style_decorate_does_not_draw_is_an_error(style):
    fig, (ax,) = _single(np.linspace(0, 1, 5), np.linspace(0, 1, 5))
    ax.tick_params(**style)
    with pytest.raises(ValueError, match="decorate draws"):
        decorate([ax])


def test_decorate_draws_grid_lines_at_the_major_ticks():
    fig = new_figure(4, 3)
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 10])
    decorate([ax])
    xs = [seg[0][0] for seg in ax.collections[0].get_segments()]
    ys = [seg[0][1] for seg in ax.collections[1].get_segments()]
    assert xs == pytest.approx(_in_view(ax.xaxis)) and ys == pytest.approx(_in_view(ax.yaxis))
    assert len(xs) >= 3 and len(ys) >= 3


# -- every figure of a report, decorated against matplotlib's own axes ------------------------------------------

LTI = "configs/lti_double_integrator.toml"


def _in_view(axis) -> list[float]:
    """matplotlib's own major ticks of ``axis`` inside its limits (independent of tick_values)."""
    low, high = sorted(axis.get_view_interval())
    return [float(v) for v in axis.get_ticklocs() if low - 1e-9 * (high - low) <= v <= high + 1e-9 * (high - low)]


def _native(axes, grid: bool = True) -> None:
    """What decorate() replaces: matplotlib's own axes, and grid lines at its ticks."""
    from dlqg_cli.report.ticks import gridlines

    for ax in axes:
        if grid:
            gridlines(ax, _in_view(ax.xaxis), _in_view(ax.yaxis))


def _overlaps(fig) -> list[tuple[str, str]]:
    """Pairs of visible texts of ``fig`` whose boxes intersect (after a draw)."""
    renderer = fig.canvas.get_renderer()
    texts = list(_drawn_texts(fig))
    boxes = [t.get_window_extent(renderer) for t in texts]
    return [(texts[i].get_text(), texts[j].get_text()) for i in range(len(texts)) for j in range(i)
            if boxes[i].overlaps(boxes[j])]


@pytest.mark.parametrize("scale", [1.0, 1e6, 1e-6])
@pytest.mark.slow
def test_every_report_figure_is_drawn_as_matplotlibs_axes_draw_it(scale, tmp_path, monkeypatch):
    """Plants whose states are O(1), O(1e6) and O(1e-6): where matplotlib needs no multiplier the figures are
    matplotlib's own pixels; with one, it joins the axis label, and no text of any figure overlaps another
    (matplotlib's "1e6" over the corner ran into the legend row)."""
    from dlqg_cli.config import load_config
    from dlqg_cli.pipeline import run_pipeline
    from dlqg_cli.report import collect_inputs, figures

    sets = [f"trajectory.x_final=[{scale!r}, 0.0]", f"trajectory.u_max=[{scale!r}]",
            f"noise.Sigma0=[{1e-4 * scale**2!r}, {1e-4 * scale**2!r}]", f"noise.Xi=[0.0, {1e-2 * scale**2!r}]",
            f"noise.Theta=[{max(1e-4 * scale**2, 1e-11)!r}]"]  # the config refuses a variance below 1e-12
    out = tmp_path / "run"
    run_pipeline(load_config(LTI, sets), out, runs=16)
    inputs = collect_inputs([out / n for n in ("simulation.h5", "open_loop.h5", "controller.h5", "trajectory.h5")])
    drawn = {}
    for how, function in (("decorated", figures.decorate), ("native", _native)):
        monkeypatch.setattr(figures, "decorate", function)
        drawn[how] = {}
        for plan in figures.figure_plan(inputs):
            fig = plan.draw()
            drawn[how][plan.name] = (_pixels(fig), _overlaps(fig), _texts(fig))
    assert set(drawn["native"]) == set(figures.FIGURE_NAMES)
    for name, (pixels, overlaps, texts) in drawn["decorated"].items():
        assert overlaps == [], f"{name}: {overlaps}"
        if scale == 1.0:
            different = int((pixels != drawn["native"][name][0]).any(axis=2).sum())
            assert different == 0, f"{name}: {different} pixels differ"
        elif name.startswith("states"):
            assert f"x1 (×1e{'6' if scale > 1 else '−6'})" in texts, texts
