"""report: the figures and statistics a control engineer reads (paper figures 5-9 and more).

:func:`write_report` takes the artifacts of a run -- a closed-loop
``simulate`` artifact, and optionally an open-loop one, the ``design`` and
the ``optimize`` artifact -- and writes PNG figures (matplotlib, Agg backend),
``summary.md`` with the table of :func:`summary_rows`, and ``index.md``
showing every figure with its caption.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from .artifacts import Artifact, atomic_path, read_artifact, write_text_atomic
from .errors import ArtifactError, ConfigError

__all__ = ["ReportInputs", "Figure", "Report", "collect_inputs", "summary_rows", "write_report", "pyplot",
           "save_figure"]

_STAGES = ("simulate", "design", "optimize", "linearize")
_FIGURE_NAMES = {"states.png", "states_band.png", "inputs.png", "open_loop.png", "gains.png", "cost.png"}


@dataclass
class ReportInputs:
    """The artifacts a report is made from, sorted by role."""

    closed: Artifact
    open: Artifact | None = None
    design: Artifact | None = None
    trajectory: Artifact | None = None

    @property
    def all(self) -> list[Artifact]:
        return [a for a in (self.closed, self.open, self.design, self.trajectory) if a is not None]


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


def collect_inputs(paths: Sequence[str | Path]) -> ReportInputs:
    """Read the artifacts and sort them by role.

    Raises
    ------
    ArtifactError
        An artifact is unreadable or of a stage a report cannot use.
    ConfigError
        No closed-loop simulation among them, or two of one role.
    """
    if not paths:
        raise ConfigError("give at least one closed-loop simulation artifact", key="report")
    roles: dict[str, Artifact] = {}
    for path in paths:
        art = read_artifact(path, _STAGES)
        role = {"design": "design", "optimize": "trajectory", "linearize": None}[art.stage] if art.stage != "simulate" \
            else ("open" if art.attrs.get("open_loop") else "closed")
        if role is None:
            continue  # a linearization adds nothing the design does not carry
        if role in roles:
            raise ConfigError(f"two {role} artifacts: {roles[role].path} and {art.path}", key="report")
        roles[role] = art
    if "closed" not in roles:
        raise ConfigError("no closed-loop simulation artifact among the inputs (made by `dlqg simulate`)",
                          key="report")
    return ReportInputs(**roles)


def _check_same_run(inputs: ReportInputs) -> None:
    """Raise unless the artifacts belong to one run (by their sha256 provenance)."""
    c = inputs.closed
    if inputs.design is not None and inputs.design.sha256 not in c.attrs.get("input_sha256", []):
        raise ArtifactError(inputs.design.path, f"is not the design {c.path} was simulated with (sha256 differs)")
    if inputs.open is not None and inputs.open.attrs.get("input_sha256") != c.attrs.get("input_sha256"):
        raise ArtifactError(inputs.open.path, f"was simulated with another design than {c.path}")
    if inputs.trajectory is not None:
        same = inputs.trajectory["x_nodes"].shape == c["x_nodes"].shape and \
            np.array_equal(inputs.trajectory["x_nodes"], c["x_nodes"])
        if not same:
            raise ArtifactError(inputs.trajectory.path, f"is not the trajectory {c.path} was simulated about")


# -- statistics ---------------------------------------------------------------------


def _names(art: Artifact, kind: str, count: int) -> list[str]:
    names = art.attrs.get(f"{kind}_names") or [f"{kind[0]}{i + 1}" for i in range(count)]
    return list(names)


def _units(art: Artifact, kind: str, count: int) -> list[str]:
    units = art.attrs.get(f"{kind}_units") or [""] * count
    return list(units)


def _quantities(names: list[str], values, units: list[str], digits: int = 3) -> str:
    """``theta1 0.12 rad, theta2 0.3 rad`` (no unit where there is none)."""
    return ", ".join(f"{a} {_fmt(v, digits)}" + (f" {u}" if u else "") for a, v, u in zip(names, values, units))


def _fmt(x: float, digits: int = 4) -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    return f"{x:.{digits}g}"


def summary_rows(inputs: ReportInputs) -> list[tuple[str, str]]:
    """The summary table: (quantity, value) rows, values formatted for people."""
    c = inputs.closed
    t = c["t_samples"]
    n = c["runs/final_error"].shape[1]
    m = c["runs/peak_input"].shape[1]
    sn, su = _names(c, "state", n), _units(c, "state", n)
    inn, iu = _names(c, "input", m), _units(c, "input", m)
    T = np.diff(t)
    rows: list[tuple[str, str]] = [
        ("design method", str(c.attrs.get("method", "n/a"))),
        ("sample time", f"{_fmt(T.mean() * 1e3)} ms" + ("" if np.allclose(T, T[0]) else " (mean; not equidistant)")),
        ("final time t_f", f"{_fmt(t[-1] - t[0], 7)} s"),
        ("samples N", str(t.size - 1)),
        ("Monte-Carlo runs", str(c.attrs.get("runs"))),
        ("predicted expected cost (linear)", _fmt(c.attrs.get("predicted_cost"), 6)),
        ("Monte-Carlo mean cost", f"{_fmt(c.attrs.get('mean_cost'), 6)} ± {_fmt(c.attrs.get('cost_standard_error'), 2)}"
                                  " (standard error)"),
        ("z-score (MC - predicted) / SE", _fmt(c.attrs.get("z_score"), 3)),
    ]
    fe = c["runs/final_error"]
    rms = np.sqrt(np.mean(fe**2, axis=0))
    rows.append(("final-state error, RMS", _quantities(sn, rms, su)))
    md = c["runs/max_deviation"]
    rows.append(("largest deviation incl. between samples, mean over runs", _quantities(sn, md.mean(axis=0), su)))
    rows.append(("largest deviation, worst run", _quantities(sn, md.max(axis=0), su)))
    peak = c["runs/peak_input"].max(axis=0)
    bound = c.attrs.get("u_max")
    bound = None if bound is None else np.atleast_1d(np.asarray(bound, dtype=float))
    rows.append(("peak input, worst run (bound)",
                 ", ".join(f"{a} {_fmt(v, 4)}" + (f" ({_fmt(bound[i], 4)})" if bound is not None else "")
                           + (f" {u}" if u else "") for i, (a, v, u) in enumerate(zip(inn, peak, iu)))))
    if inputs.open is not None:
        o = inputs.open
        ofe = np.sqrt(np.mean(o["runs/final_error"] ** 2, axis=0))
        rows.append(("open loop: predicted cost (linear, zero gains)", _fmt(o.attrs.get("predicted_cost"), 6)))
        rows.append(("open loop: Monte-Carlo mean cost",
                     f"{_fmt(o.attrs.get('mean_cost'), 6)} ± {_fmt(o.attrs.get('cost_standard_error'), 2)}"))
        rows.append(("open loop: final-state error, RMS",
                     _quantities(sn, ofe, su)))
    return rows


READING_NOTES = """\
How to read this:

- *predicted expected cost* is the exact expected value of the cost (eq. 9) for the
  **linearised** plant under this compensator (SPEC 5.5); the Monte-Carlo mean is measured
  on the **nonlinear** plant. The z-score says how many standard errors apart they are:
  near 0 the linearisation holds; a large positive z means the noise drives the plant
  where its linearisation is poor (SPEC 6: scale Sigma0, Xi, Theta down and the gap closes).
- *largest deviation incl. between samples* is taken over every integration node, so it
  shows inter-sample behaviour the sampled measurements never see.
- *peak input* is the largest |u| applied. The ideal input of a time-optimal trajectory
  sits on its bound, so every correction du pushes past it: the bounds of the optimisation
  must be conservative to leave room for feedback (paper section 5), or set
  `simulation.u_limit` to model actuator saturation.
- *open loop* applies the ideal input alone (paper figure 9); its linear prediction uses
  zero gains and can be far off, since the open-loop deviations grow large.
"""


def _markdown_table(rows: list[tuple[str, str]]) -> str:
    lines = ["| quantity | value |", "| --- | --- |"]
    lines += [f"| {k} | {v} |" for k, v in rows]
    return "\n".join(lines) + "\n"


# -- figures --------------------------------------------------------------------------


def _staircase(t: NDArray, u: NDArray) -> tuple[NDArray, NDArray]:
    """Points of a zero-order-hold staircase: u[k] on [t[k], t[k+1])."""
    return np.repeat(t, 2)[1:-1], np.repeat(u, 2, axis=0)


def _grid(plt, count: int, title: str):
    cols = 2 if count > 1 else 1
    rows = math.ceil(count / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 2.8 * rows + 0.6), squeeze=False,
                             sharex=True, constrained_layout=True)
    fig.suptitle(title)
    flat = axes.ravel()
    for ax in flat[count:]:
        ax.set_visible(False)
    for ax in flat[(rows - 1) * cols:]:
        ax.set_xlabel("t [s]")
    return fig, flat[:count]


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def pyplot():
    """matplotlib.pyplot on the Agg backend (files only, no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> None:
    """Save a figure as PNG atomically and free it."""
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    pyplot().close(fig)


def _fig_states(plt, c: Artifact, path: Path) -> Figure:
    tn, x0, xs = c["t_nodes"], c["x_nodes"], c["stored/x"]
    n = x0.shape[1]
    fig, axes = _grid(plt, n, "Trajectory and robot control system response (one realisation)")
    for i, ax in enumerate(axes):
        ax.plot(tn, x0[:, i], "k--", lw=1.4, label="ideal")
        if xs.shape[0]:
            ax.plot(tn, xs[0, :, i], "C0-", lw=1.2, label="response, run 1")
        ax.set_ylabel(_label(_names(c, "state", n)[i], _units(c, "state", n)[i]))
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    save_figure(fig, path)
    return Figure(path, "States: one realisation",
                  "Ideal state (broken) and the closed-loop response of one Monte-Carlo run (solid), "
                  "at every integration node (paper figures 5a-8a).")


def _fig_band(plt, c: Artifact, path: Path) -> Figure:
    t, tn, x0 = c["t_samples"], c["t_nodes"], c["x_nodes"]
    mean = c["x_nominal"] + c["dx_mean"]
    var = np.einsum("kii->ki", c["dx_second_moment"]) - c["dx_mean"] ** 2
    sd = np.sqrt(np.maximum(var, 0.0))
    xs = c["stored/x"]
    n = x0.shape[1]
    fig, axes = _grid(plt, n, f"Monte-Carlo band: mean and 2 sigma over {c.attrs.get('runs')} runs")
    for i, ax in enumerate(axes):
        for r in range(min(xs.shape[0], 10)):
            ax.plot(tn, xs[r, :, i], color="0.6", lw=0.5, alpha=0.6)
        ax.fill_between(t, mean[:, i] - 2 * sd[:, i], mean[:, i] + 2 * sd[:, i], color="C0", alpha=0.3,
                        label="mean ± 2σ at the samples")
        ax.plot(t, mean[:, i], "C0-", lw=1.2, label="Monte-Carlo mean")
        ax.plot(tn, x0[:, i], "k--", lw=1.2, label="ideal")
        ax.set_ylabel(_label(_names(c, "state", n)[i], _units(c, "state", n)[i]))
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    save_figure(fig, path)
    return Figure(path, "States: Monte-Carlo band",
                  "Mean and mean ± 2 standard deviations of the state at the sampling instants over all runs "
                  "(shaded), stored runs in grey, ideal state broken.")


def _fig_inputs(plt, c: Artifact, path: Path) -> Figure:
    t, u0, us = c["t_samples"], c["u_nominal"], c["stored/u"]
    m = u0.shape[1]
    bound = c.attrs.get("u_max")
    fig, axes = _grid(plt, m, "Ideal and actual control")
    for i, ax in enumerate(axes):
        ts, ys = _staircase(t, u0[:, i])
        ax.plot(ts, ys, "k--", lw=1.4, label="ideal u0")
        if us.shape[0]:
            ts, ya = _staircase(t, us[0, :, i])
            ax.plot(ts, ya, "C1-", lw=1.2, label="actual, run 1")
        if bound is not None:
            for sign in (1, -1):
                ax.axhline(sign * bound[i], color="C3", lw=1, ls=":", label="bound" if sign == 1 else None)
        ax.set_ylabel(_label(_names(c, "input", m)[i], _units(c, "input", m)[i]))
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    save_figure(fig, path)
    return Figure(path, "Inputs", "Ideal (broken) and actual (solid) piecewise-constant inputs of one run, "
                                  "with the input bounds dotted (paper figures 5b-8b).")


def _fig_open_loop(plt, o: Artifact, c: Artifact, path: Path) -> Figure:
    tn, x0 = o["t_nodes"], o["x_nodes"]
    xo, xc = o["stored/x"], c["stored/x"]
    n = x0.shape[1]
    fig, axes = _grid(plt, n, "Trajectory and uncertain system response: ideal input only (open loop)")
    for i, ax in enumerate(axes):
        ax.plot(tn, x0[:, i], "k--", lw=1.4, label="ideal")
        for r in range(min(xo.shape[0], 5)):
            ax.plot(tn, xo[r, :, i], "C3-", lw=0.9, alpha=0.8, label="open loop" if r == 0 else None)
        if xc.shape[0]:
            ax.plot(tn, xc[0, :, i], "C0-", lw=0.9, label="closed loop, run 1")
        ax.set_ylabel(_label(_names(o, "state", n)[i], _units(o, "state", n)[i]))
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    save_figure(fig, path)
    return Figure(path, "Open loop", "The ideal input applied alone to the uncertain plant (red, up to five runs; "
                                     "paper figure 9) against the ideal state (broken) and one closed-loop run (blue).")


def _fig_gains(plt, d: Artifact, path: Path) -> Figure:
    t, L, H = d["t_samples"], d["L"], d["H"]
    m, n = L.shape[1:]
    p = H.shape[2]
    sn = _names(d, "state", n)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), constrained_layout=True)
    for i in range(m):
        for j in range(n):
            ts, ys = _staircase(t, L[:, i, j])
            axes[0].plot(ts, ys, lw=1, label=f"L[{_names(d, 'input', m)[i]}, {sn[j]}]")
    axes[0].set_title(f"regulator gains L_k ({d.attrs.get('method')})")
    axes[0].set_ylabel("input per unit state")
    for i in range(n):
        for j in range(p):
            ts, ys = _staircase(t, H[:, i, j])
            axes[1].plot(ts, ys, lw=1, label=f"H[{sn[i]}, {_names(d, 'output', p)[j]}]")
    axes[1].set_title("predictor gains H_k")
    axes[1].set_ylabel("state per unit output")
    for ax in axes:
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)
    save_figure(fig, path)
    return Figure(path, "Gains", "The time-varying gains computed off-line: du_k = -L_k dxhat_k and the "
                                 "one-step-ahead predictor gain H_k, held over each sampling interval.")


def _fig_cost(plt, c: Artifact, o: Artifact | None, path: Path) -> Figure:
    cost = c["runs/cost"]
    fig, ax = plt.subplots(figsize=(6.4, 3.8), constrained_layout=True)
    bins = np.geomspace(max(cost.min(), 1e-12), cost.max() * 1.0001, 40) if cost.min() > 0 else 40
    ax.hist(cost, bins=bins, color="C0", alpha=0.7, label=f"closed loop ({cost.size} runs)")
    if o is not None and cost.min() > 0:
        ax.hist(o["runs/cost"], bins=np.geomspace(max(o["runs/cost"].min(), 1e-12), o["runs/cost"].max() * 1.0001, 40),
                color="C3", alpha=0.5, label="open loop")
    ax.axvline(float(c.attrs["mean_cost"]), color="C0", lw=2, label="Monte-Carlo mean")
    pred = c.attrs.get("predicted_cost")
    if pred is not None and np.isfinite(pred):
        ax.axvline(float(pred), color="k", ls="--", lw=1.5, label="predicted (linear)")
    if cost.min() > 0:
        ax.set_xscale("log")
    ax.set_xlabel("true cost J (eq. 9) of one run")
    ax.set_ylabel("runs")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, path)
    return Figure(path, "Cost distribution", "Distribution of the true continuous-time cost (eq. 9) over the runs, "
                                             "its mean, and the design's linear prediction.")


def write_report(paths: Sequence[str | Path], outdir: str | Path) -> Report:
    """Write figures, ``summary.md`` and ``index.md`` for a run into ``outdir``.

    Parameters
    ----------
    paths : sequence of path
        Artifacts: one closed-loop ``simulate`` artifact, and optionally an
        open-loop one, a ``design`` and an ``optimize`` artifact.
    outdir : path
        Created if needed; files in it of the same names are replaced.
    """
    plt = pyplot()
    inputs = collect_inputs(paths)
    _check_same_run(inputs)  # before anything is created
    out = Path(outdir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the report directory: {exc.strerror}", source=str(out)) from None
    c = inputs.closed
    figures = [_fig_states(plt, c, out / "states.png"), _fig_band(plt, c, out / "states_band.png"),
               _fig_inputs(plt, c, out / "inputs.png")]
    if inputs.open is not None:
        figures.append(_fig_open_loop(plt, inputs.open, c, out / "open_loop.png"))
    if inputs.design is not None:
        figures.append(_fig_gains(plt, inputs.design, out / "gains.png"))
    figures.append(_fig_cost(plt, c, inputs.open, out / "cost.png"))

    for name in _FIGURE_NAMES - {f.path.name for f in figures}:
        (out / name).unlink(missing_ok=True)  # a figure of an earlier report that this one does not make
    rows = summary_rows(inputs)
    sources = "\n".join(f"- `{a.path.name}` ({a.stage}, sha256 `{a.sha256[:12]}`)" for a in inputs.all)
    summary = out / "summary.md"
    write_text_atomic(summary, f"# Summary\n\n{_markdown_table(rows)}\n{READING_NOTES}\nMade from:\n\n{sources}\n")
    index = out / "index.md"
    body = [f"# dlqg report\n\nSee [summary.md](summary.md) for the numbers.\n\n{_markdown_table(rows)}"]
    for fig in figures:
        body.append(f"## {fig.title}\n\n![{fig.title}]({fig.path.name})\n\n{fig.caption}\n")
    write_text_atomic(index, "\n".join(body))
    return Report(directory=out, figures=figures, summary=summary, index=index, rows=rows)
