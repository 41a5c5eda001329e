"""The stages as file-to-file functions, and the checks every stage's input goes through.

Each ``*_file`` function takes a validated :class:`~dlqg_cli.config.Config`,
reads its input artifact into the previous stage's result, runs its stage in
memory (:mod:`dlqg_cli.stages`) and writes one artifact atomically, never
reading back what it wrote. :func:`agree` is the one check that an input
(file or result) fits the config. None of them prints; progress goes through
an optional callback.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .artifacts import check_output
from .config import Config
from .errors import ArtifactError, ConfigError  # noqa: F401 - what callers of the stages catch
from .stages.design import analysis_group, hold_period, structure_analysis
from .stages.inputs import FILES_ATTR, NEUTRAL_KEYS, OVERRIDES_ATTR, agree, provenance_attrs, read_input
from .stages.simulation import SimulationProblem, simulation_problem
from .stages.trajectory import optimize_problem

__all__ = [
    "optimize_file",
    "linearize_file",
    "design_file",
    "analyze_file",
    "simulate_file",
    "simulation_problem",
    "SimulationProblem",
    "optimize_problem",
    "structure_analysis",
    "analysis_group",
    "hold_period",
    "provenance_attrs",
    "read_input",
    "agree",
    "run_pipeline",
    "run_stages",
    "NEUTRAL_KEYS",
    "OVERRIDES_ATTR",
    "FILES_ATTR",
]

Progress = Callable[..., None] | None


def check_stage_output(cfg: Config, output: str | Path, stage: str, *inputs: str | Path) -> Path:
    """Check a stage's ``-o`` before any work (see :func:`~dlqg_cli.artifacts.check_output`).

    Its inputs are the config file (``cfg.source``, when it is a file) and
    the input artifacts; ``-o DIR/`` is refused with the file name
    ``dlqg run`` would use as the suggestion.
    """
    return check_output(output, [cfg.source, *inputs], suggest=RUN_FILES.get(stage, f"{stage}.h5"))


def optimize_file(
    cfg: Config, output: str | Path, *, command: str = "", progress: Progress = None
) -> tuple[Path, Any]:
    """``dlqg optimize``: the ideal piecewise-constant input and its state.

    Returns the path written and the :class:`~dlqg_cli.optimize.OptimizeResult`.

    Raises
    ------
    NumericalError
        The target is unreachable, or the solver did not converge (then no
        artifact is written: later stages must never take it as converged).
    """
    from .stages.trajectory import optimize

    check_stage_output(cfg, output, "optimize")
    traj = optimize(cfg, progress=progress, command=command).to_artifact(output)
    return traj.path, traj.core


def linearize_file(cfg: Config, trajectory: str | Path, output: str | Path, *, command: str = "") -> Path:
    """``dlqg linearize``: A0, B0 on the design grid and C0 at the samples, along a trajectory.

    Parameters
    ----------
    cfg : Config
    trajectory : path
        An ``optimize`` artifact.
    output : path
        The ``linearize`` artifact to write.
    """
    from .stages.linearization import NEEDS, linearize
    from .stages.trajectory import Trajectory

    check_stage_output(cfg, output, "linearize", trajectory)
    traj = Trajectory.from_artifact(trajectory, NEEDS)
    return linearize(cfg, traj, command=command).to_artifact(output).path


def design_file(
    cfg: Config, linear: str | Path, output: str | Path, *, method: str | None = None, command: str = ""
) -> tuple[Path, Any]:
    """``dlqg design``: the sampled-data LQG compensator and its predicted cost.

    Parameters
    ----------
    method : {"digital", "discrete", "emulated"}, optional
        Overrides ``[design] method``.

    Returns the path written and the :class:`~dlqg_cli.design.Design`.
    """
    from .stages.design import NEEDS, design
    from .stages.linearization import Linearization

    check_stage_output(cfg, output, "design", linear)
    cfg.require("noise", "design")
    cfg.require("cost", "design")
    lin = Linearization.from_artifact(linear, NEEDS)
    des = design(cfg, lin, method=method, command=command).to_artifact(output)
    return des.path, des.core


def analyze_file(cfg: Config, linear: str | Path) -> Any:
    """``dlqg analyze``: the structure analysis of a linearization, without designing.

    The sampled system's ``Phi`` and ``Gamma`` are the design's interval
    integrals of ``linear`` (exact where time-invariant), so the figures equal
    those ``dlqg design`` stores. Returns the
    :class:`~dlqg_cli.analysis.StructureAnalysis`.
    """
    from .design import interval_integrals, timing_integrals

    cfg.require("cost", "analyze")
    cfg.require("noise", "analyze")
    lin, cfg = read_input(linear, "linearize", cfg, ("t_samples", "t_grid", "A", "B", "C"))
    cost = cfg.cost
    t_grid = lin["t_grid"]
    n, s_grid = cfg.n, (t_grid.shape[1] - 1) // 2
    tau = float(lin.attrs.get("delay", 0.0))
    zero = np.zeros((n, n))
    if tau:  # the switching grid's two parts per interval, composed (as the design's integrals are)
        ii = timing_integrals(lin["t_samples"], tau, t_grid, lin["A"], lin["B"], zero, cost.R0, zero,
                              s_grid).whole()
    else:
        ii = interval_integrals(lin["t_samples"], t_grid, lin["A"], lin["B"], zero, cost.R0, zero, s_grid)
    return structure_analysis(cfg, lin, ii)


def simulate_file(
    cfg: Config,
    controller: str | Path,
    output: str | Path,
    *,
    runs: int | None = None,
    seed: int | None = None,
    open_loop: bool = False,
    hold_time: float | None = None,
    controller_object: Any = None,
    command: str = "",
    progress: Progress = None,
    result: Any = None,
) -> tuple[Path, Any]:
    """``dlqg simulate``: Monte-Carlo runs of the nonlinear plant under the compensator.

    ``runs`` and ``seed`` override ``[simulation]``; ``hold_time`` (seconds)
    runs the design's hold law (``design.hold``) that long after ``t_f``;
    ``controller_object`` replaces the built-in compensator by any per-sample
    controller (:mod:`dlqg_cli.simulate.controller`), e.g. the exported C.
    ``result``: the :class:`~dlqg_cli.simulate.SimulationResult` of this very
    problem, computed elsewhere (merged from blocks): only the artifact is written.
    Returns the path written and the :class:`~dlqg_cli.simulate.SimulationResult`.
    """
    from .stages.design import COMPENSATOR, Design
    from .stages.simulation import simulate

    check_stage_output(cfg, output, "simulate", controller)
    des = Design.from_artifact(controller, tuple(COMPENSATOR))
    out = simulate(cfg, des, runs=runs, seed=seed, open_loop=open_loop, hold_time=hold_time,
                   controller=controller_object, progress=progress, result=result, command=command)
    out = out.to_artifact(output)
    return out.path, out.core


#: File names of the artifacts `dlqg run` writes into its directory, by stage.
RUN_FILES = {
    "optimize": "trajectory.h5",
    "linearize": "linear.h5",
    "design": "controller.h5",
    "simulate": "simulation.h5",
    "simulate_open_loop": "open_loop.h5",
}


def run_pipeline(
    cfg: Config,
    outdir: str | Path,
    *,
    runs: int | None = None,
    seed: int | None = None,
    command: str = "",
    stage_started: Callable[[str], None] | None = None,
    progress: Progress = None,
    report_worker: Any = None,
) -> dict[str, Any]:
    """``dlqg run``: optimize, linearize, design, simulate (closed and open loop) and report.

    Parameters
    ----------
    cfg : Config
    outdir : path
        Every artifact and the report go here (names in :data:`RUN_FILES`).
    runs, seed : int, optional
        Override ``[simulation]``.
    stage_started : callable, optional
        Called with the stage name as each stage begins.
    progress : callable, optional
        Passed to the optimize and simulate stages.
    report_worker : dlqg_cli.report.processes.FigureWorker, optional
        A figure process for the report to draw in (``dlqg run`` forks it
        before any thread starts); the report closes it, the caller too if
        an earlier stage fails (closing is idempotent).

    Returns
    -------
    dict
        ``"paths"``: what was written, by stage; ``"report"``: the
        :class:`~dlqg_cli.report.Report`; ``"trajectory"``, ``"design"``,
        ``"simulation"``, ``"open_loop"``: the in-memory results.
    """
    from .artifacts import recorded_as
    from .checks import as_int
    from .report import write_report
    from .rundir import staged_directory

    from .budget import check_run_budget

    out = Path(outdir)
    note = stage_started or (lambda stage: None)
    runs = None if runs is None else as_int(runs, "--runs", minimum=1)
    check_run_budget(cfg, runs)
    with staged_directory(out, run_file_names(), inputs=[cfg.source]) as tmp, recorded_as(tmp, out):
        paths: dict[str, Path] = {}
        results = run_stages(cfg, runs=runs, seed=seed, command=command, stage_started=note, progress=progress,
                             directory=tmp)
        paths |= {stage: res.path for stage, res in results.items()}
        note("report")
        # the report takes the results as the artifacts they were written as: nothing is read back
        report = write_report([results[k].as_artifact() for k in ("simulate", "simulate_open_loop", "design",
                                                                 "optimize")], tmp, worker=report_worker)
        paths |= {"report": report.index, "summary": report.summary} | {f.path.stem: f.path for f in report.figures}
    # what was built in tmp now lives in out
    paths = {k: out / Path(v).relative_to(tmp) for k, v in paths.items()}
    report = _moved_report(report, tmp, out)
    results = {k: dataclasses.replace(r, path=paths[k]) for k, r in results.items()}
    return {"paths": paths, "report": report, "trajectory": results["optimize"].core,
            "design": results["design"].core, "simulation": results["simulate"].core,
            "open_loop": results["simulate_open_loop"].core, "results": results}


def run_stages(cfg: Config, *, runs: int | None = None, seed: int | None = None, command: str = "",
               stage_started: Callable[[str], None] | None = None, progress: Progress = None,
               directory: str | Path | None = None) -> dict[str, Any]:
    """optimize, linearize, design, simulate (closed and open loop) in memory.

    With ``directory`` each result is written there as it is made (names in
    :data:`RUN_FILES`), once, and never read back. Returns the results by
    stage (``"optimize"``, ``"linearize"``, ``"design"``, ``"simulate"``,
    ``"simulate_open_loop"``).
    """
    from .stages.design import design
    from .stages.linearization import linearize
    from .stages.simulation import simulate
    from .stages.trajectory import optimize

    note = stage_started or (lambda stage: None)
    keep = (lambda stage, res: res.to_artifact(Path(directory) / RUN_FILES[stage])) if directory is not None \
        else (lambda stage, res: res)
    out: dict[str, Any] = {}
    note("optimize")
    out["optimize"] = keep("optimize", optimize(cfg, progress=progress, command=command))
    note("linearize")
    out["linearize"] = keep("linearize", linearize(cfg, out["optimize"], command=command))
    note("design")
    out["design"] = keep("design", design(cfg, out["linearize"], command=command))
    note("simulate")
    out["simulate"] = keep("simulate", simulate(cfg, out["design"], runs=runs, seed=seed, progress=progress,
                                                command=command))
    note("simulate (open loop)")
    out["simulate_open_loop"] = keep("simulate_open_loop", simulate(cfg, out["design"], runs=runs, seed=seed,
                                                                    open_loop=True, progress=progress,
                                                                    command=command))
    return out


def run_file_names() -> set[str]:
    """Every file name `dlqg run` writes into its directory (artifacts and report).

    The report's figure names come from the report itself
    (``report.figures.FIGURE_NAMES``), so a new figure is known here too.
    """
    try:
        from .report.figures import FIGURE_NAMES as figures
    except ImportError:  # a report module without the figures split
        from . import report

        figures = getattr(report, "FIGURE_NAMES", None) or getattr(report, "_FIGURE_NAMES", ())
    return set(RUN_FILES.values()) | {"summary.md", "index.md"} | set(figures)


def _moved_report(report: Any, old: Path, new: Path) -> Any:
    import dataclasses

    move = lambda p: new / Path(p).relative_to(old)  # noqa: E731
    figures = [dataclasses.replace(f, path=move(f.path)) for f in report.figures]
    return dataclasses.replace(report, directory=new, figures=figures, summary=move(report.summary),
                               index=move(report.index))
