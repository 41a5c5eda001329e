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
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from .artifacts import Artifact, check_output, read_artifact
from .config import Config
from .errors import ArtifactError, ConfigError

__all__ = [
    "optimize_file",
    "linearize_file",
    "design_file",
    "analyze_file",
    "simulate_file",
    "simulation_problem",
    "SimulationProblem",
    "read_input",
    "agree",
    "run_pipeline",
    "run_stages",
]

Progress = Callable[..., None] | None


#: Config sections an input artifact must agree with, by the stage that made it:
#: what the artifact's numbers depend on. (A design may use other noise or
#: weights than the trajectory was made with; a simulation may not use other
#: noise or weights than its design predicted its cost for.)
_MUST_AGREE = {
    "optimize": ("model", "trajectory"),
    "linearize": ("model", "output", "trajectory", "linearize"),
    "design": ("model", "output", "trajectory", "linearize", "noise", "cost"),
}


#: Keys that cannot change the numbers of a later stage: how optimize searches,
#: not the problem it solves. An artifact stays valid when they change. (Names
#: and units are copied from artifact to artifact, so they must agree.)
NEUTRAL_KEYS = frozenset({"trajectory.starts", "trajectory.max_segments"})

_FIRST_READER = {"model": "optimize", "trajectory": "optimize", "output": "linearize", "linearize": "linearize",
                 "noise": "design", "cost": "design"}


def _flatten(table: Any, prefix: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        return {prefix: table}
    out: dict[str, Any] = {}
    for key, value in table.items():
        out |= _flatten(value, f"{prefix}.{key}")
    return out


#: Where a user who changed a section on purpose should look instead.
_HINTS = {("design", "model"): " (to simulate another plant, use [simulation.plant])",
          ("design", "output"): " (to simulate another plant, use [simulation.plant])"}

#: The root attribute listing the config keys given by ``--set`` to the stage that wrote an
#: artifact (or taken over from its input): a list of dotted keys.
OVERRIDES_ATTR = "config_overrides"


def provenance_attrs(cfg: Config) -> dict[str, list[str]]:
    """What an artifact records beside its ``config_toml``: the keys its config got by ``--set``."""
    return {OVERRIDES_ATTR: sorted(cfg.overridden)}


def _recorded_overrides(art: Artifact) -> tuple[str, ...]:
    """The keys an artifact's stage was given by ``--set`` (none if it does not say: older files)."""
    keys = art.attrs.get(OVERRIDES_ATTR, [])
    if not (isinstance(keys, list) and all(isinstance(k, str) for k in keys)):
        raise ArtifactError(_where(art), f"its {OVERRIDES_ATTR} attribute is not a list of config keys")
    return tuple(keys)


def _covered(key: str, by: Sequence[str]) -> bool:
    """Whether dotted ``key`` is one of ``by``, inside one (a table set whole) or holds one."""
    return any(key == k or key.startswith(k + ".") or k.startswith(key + ".") for k in by)


def _set_text(key: str, value: Any) -> str:
    """The ``--set`` giving ``key`` its ``value`` (``none``: remove it); JSON scalars and arrays are TOML."""
    import json

    return f"--set {key}={'none' if value is None else json.dumps(value)}"


def _adopt_upstream(art: Artifact, cfg: Config, sections: Sequence[str]) -> Config:
    """``cfg`` with the input artifact's values where its stage was given them by ``--set``.

    The rule, for every key of ``sections`` (what the input's numbers depend on) whose value in
    the artifact differs from ``cfg``'s:

    - the artifact's value came from a ``--set`` (recorded in :data:`OVERRIDES_ATTR`) and this
      stage has no ``--set`` of the key: the artifact's value is taken (a pipeline need not
      repeat an override at every stage; the file's value was what that ``--set`` replaced);
    - else (the file was changed since, or this stage's ``--set`` says otherwise): refused,
      naming the key, both values and the ``--set`` that would agree.
    """
    import copy
    import tomllib

    from .config import parse_config

    # config_toml is a resolved Config written by to_toml(): its TOML document
    # compares directly with cfg.to_dict(), no need to validate it again
    try:
        made_with = tomllib.loads(art.config_toml)
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        raise ArtifactError(_where(art), f"its config_toml is not valid TOML ({exc})") from None
    upstream = _recorded_overrides(art)
    current = cfg.to_dict()
    taken: dict[str, Any] = {}
    for section in sections:
        a, b = _flatten(made_with.get(section, {}), section), _flatten(current.get(section, {}), section)
        for key in sorted((a.keys() | b.keys()) - NEUTRAL_KEYS):
            if a.get(key) == b.get(key):
                continue
            if _covered(key, upstream) and not _covered(key, cfg.overridden):
                taken[key] = a.get(key)
                continue
            made, here, hint = _show(a.get(key)), _show(b.get(key)), _HINTS.get((art.stage, section), "")
            first, artifacts = _FIRST_READER[section], _set_text(key, a.get(key))
            if _covered(key, cfg.overridden):  # this stage's --set says otherwise
                same = (f"pass the same {artifacts} as `dlqg {art.stage}` was given" if _covered(key, upstream)
                        else f"pass {artifacts} (the artifact's)")
                raise ArtifactError(_where(art), f"was made with {key} = {made}, but {cfg.source} with --set has "
                                              f"{here}: re-run from `dlqg {first}` with {_set_text(key, b.get(key))}, "
                                              f"or {same}{hint}")
            raise ArtifactError(_where(art), f"was made with {key} = {made}, but {cfg.source} has {here}: re-run from "
                                          f"`dlqg {first}`, or pass {artifacts} to use the artifact's{hint}")
    if not taken:
        return cfg
    doc = copy.deepcopy(current)
    for key, value in taken.items():
        *tables, name = key.split(".")
        table = doc
        for part in tables:
            table = table.setdefault(part, {})
        if value is None:
            table.pop(name, None)
        else:
            table[name] = copy.deepcopy(value)
    return parse_config(doc, source=cfg.source, base_dir=cfg.base_dir,
                        overridden=(*cfg.overridden, *sorted(taken)))


def _where(art: Any) -> Any:
    """How messages name an input: its path, or what a result only in memory is."""
    return getattr(art, "label", None) or art.path


def _show(value: Any) -> str:
    return "(unset)" if value is None else repr(value)


def read_input(
    path: str | Path,
    stage: str,
    cfg: Config,
    require: Sequence[str],
    dims: str = "nmp",
    output: str | Path | None = None,
) -> tuple[Artifact, Config]:
    """Read an input artifact, and the config to go on with: ``cfg`` made to agree with it.

    ``output``, the file the stage will write, must not be the input.

    Every config key the artifact's numbers depend on (:data:`_MUST_AGREE`) must agree with
    ``cfg``, but where the artifact's stage was given the key by ``--set`` and this stage is
    not: its value is taken over (see :func:`_adopt_upstream`). The model dimensions listed
    in ``dims`` (a trajectory has no outputs) must then agree. A stage never silently mixes
    two configs.

    Returns
    -------
    (Artifact, Config)
        The artifact, and the config the stage must use (``cfg`` itself when nothing is taken).
    """
    if output is not None:
        check_output(output, [path])
    art = read_artifact(path, stage, require)
    return art, agree(art, stage, cfg, require, dims)


def agree(art: Any, stage: str, cfg: Config, require: Sequence[str] = (), dims: str = "nmp") -> Config:
    """The config to go on with from input ``art`` (an artifact or a stage result of ``stage``).

    ``cfg`` made to agree with it, as :func:`read_input` says; ``require``: datasets it must have.

    Raises
    ------
    ArtifactError
        ``art`` is of another stage, lacks a dataset, or was made with another config or model.
    """
    where = _where(art)
    if art.stage != stage:
        raise ArtifactError(where, f"is a '{art.stage}' result, expected a '{stage}' one")
    for name in require:
        if name not in art:
            raise ArtifactError(where, f"missing dataset '{name}'")
    have = {k: int(art.attr(k)) for k in dims}

    def check_dims(c: Config) -> None:
        want = {k: getattr(c, k) for k in dims}
        if have != want:  # said first: another model altogether is the likelier mistake
            fmt = lambda d: ", ".join(f"{k}={v}" for k, v in d.items())  # noqa: E731
            raise ArtifactError(where, f"was made for a model with {fmt(have)}, but {c.source} has {fmt(want)}")

    try:
        adopted = _adopt_upstream(art, cfg, _MUST_AGREE[stage])
    except ArtifactError:
        check_dims(cfg)
        raise
    check_dims(adopted)
    return adopted


def check_stage_output(cfg: Config, output: str | Path, stage: str, *inputs: str | Path) -> Path:
    """Check a stage's ``-o`` before any work (see :func:`~dlqg_cli.artifacts.check_output`).

    Its inputs are the config file (``cfg.source``, when it is a file) and
    the input artifacts; ``-o DIR/`` is refused with the file name
    ``dlqg run`` would use as the suggestion.
    """
    return check_output(output, [cfg.source, *inputs], suggest=RUN_FILES.get(stage, f"{stage}.h5"))


def optimize_problem(cfg: Config):
    """The :class:`~dlqg_cli.optimize.OptimizeProblem` of the config's ``[trajectory]``."""
    from dataclasses import fields

    from .optimize import OptimizeProblem

    traj = cfg.require("trajectory", "optimize")
    names = {f.name for f in fields(OptimizeProblem)}
    values = {f.name: getattr(traj, f.name) for f in fields(traj) if f.name in names}
    if traj.objective == "quadratic" and traj.final_time is None:
        # segments samples of sample_time: the optimiser wants the horizon and N
        values["final_time"], values["sample_time"] = traj.segments * traj.sample_time, None
    return OptimizeProblem(**values)


def optimize_file(
    cfg: Config, output: str | Path, *, command: str = "", progress: Progress = None, coarse: Any = None
) -> tuple[Path, Any]:
    """``dlqg optimize``: the ideal piecewise-constant input and its state.

    Returns the path written and the :class:`~dlqg_cli.optimize.OptimizeResult`.
    ``coarse``: a :class:`~dlqg_cli.optimize.CoarseSolution` shared by a sweep
    over sample times (the same result, computed once).

    Raises
    ------
    NumericalError
        The target is unreachable, or the solver did not converge (then no
        artifact is written: later stages must never take it as converged).
    """
    from .stages.trajectory import optimize

    check_stage_output(cfg, output, "optimize")
    traj = optimize(cfg, progress=progress, coarse=coarse, command=command).to_artifact(output)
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


def structure_analysis(cfg: Config, lin: Artifact, integrals: Any) -> Any:
    """Controllability and reconstructibility of a linearization's sampled system (``[analysis]``).

    ``integrals``: the design's :class:`~dlqg_cli.design.IntervalIntegrals`
    of ``lin`` (its ``Phi`` and ``Gamma``). Scaled by ``cost.R0`` and
    ``noise.Theta`` (:mod:`dlqg_cli.analysis`).

    Raises
    ------
    ConfigError
        ``analysis.window`` is longer than the horizon.
    """
    from .analysis import analyse

    t = lin["t_samples"]
    N = t.size - 1
    window = cfg.analysis.window if cfg.analysis.window is not None else min(2 * cfg.n, N)
    if window > N:
        raise ConfigError(f"{window} intervals is longer than the horizon of {_where(lin)} (N = {N} intervals)",
                          key="analysis.window", source=cfg.source)
    s_grid = (lin["t_grid"].shape[1] - 1) // 2
    return analyse(t, lin["t_grid"], lin["A"], lin["B"], lin["C"], integrals.Phi, integrals.Gamma,
                   cfg.require("cost", "design").R0, cfg.require("noise", "design").Theta, s_grid,
                   window=window, rtol=cfg.analysis.rtol)


def analyze_file(cfg: Config, linear: str | Path) -> Any:
    """``dlqg analyze``: the structure analysis of a linearization, without designing.

    The sampled system's ``Phi`` and ``Gamma`` are the design's interval
    integrals of ``linear`` (exact where time-invariant), so the figures equal
    those ``dlqg design`` stores. Returns the
    :class:`~dlqg_cli.analysis.StructureAnalysis`.
    """
    from .design import interval_integrals

    cfg.require("cost", "analyze")
    cfg.require("noise", "analyze")
    lin, cfg = read_input(linear, "linearize", cfg, ("t_samples", "t_grid", "A", "B", "C"))
    cost = cfg.cost
    t_grid = lin["t_grid"]
    n = cfg.n
    ii = interval_integrals(lin["t_samples"], t_grid, lin["A"], lin["B"], np.zeros((n, n)), cost.R0,
                            np.zeros((n, n)), (t_grid.shape[1] - 1) // 2)
    return structure_analysis(cfg, lin, ii)


def analysis_group(an: Any) -> tuple[dict[str, Any], dict[str, str]]:
    """The ``analysis/`` group of a design artifact: its datasets and their descriptions.

    One dataset per window time and per :data:`dlqg_cli.analysis.FIELDS` entry and kind.
    """
    from .analysis import FIELDS, KINDS, WINDOWS

    data = {f"analysis/{name}": getattr(an.reachability, name) for name in WINDOWS}
    text = {f"analysis/{name}": what for name, what in WINDOWS.items()}
    for kind in KINDS:
        data |= {f"analysis/{kind}/{name}": getattr(getattr(an, kind), name) for name in FIELDS}
        text |= {f"analysis/{kind}/{name}": f"{what} ({kind})" for name, (_, what) in FIELDS.items()}
    return data, text


@dataclass(frozen=True)
class SimulationProblem:
    """What ``dlqg simulate`` simulates, from a config and a design.

    ``simulate(*args, runs=runs, seed=seed, **options)`` runs it, and
    ``simulate_blocks(*args, blocks=..., runs=runs, seed=seed, **options)``
    any range of its 64-run blocks, anywhere (the sweep's Dask engine).
    """

    ctrl: Any  # the Design (dlqg_cli.stages.design)
    args: tuple  # plant, compensator, uncertainty, Q0, R0, F0
    options: dict[str, Any]  # simulate's keyword options but workers and progress
    runs: int
    seed: int
    hold: Any  # (hold law, samples) of --hold-time, or None
    noise_differs: bool
    cfg: Config | None = None  # the config the problem was made with: the one given, agreeing with ctrl


def simulation_problem(cfg: Config, controller: Any, *, runs: int | None = None, seed: int | None = None,
                       open_loop: bool = False, hold_time: float | None = None, controller_object: Any = None,
                       output: str | Path | None = None) -> SimulationProblem:
    """Check the inputs of :func:`simulate_file`: ``controller`` a design artifact's path or a
    :class:`~dlqg_cli.stages.design.Design` (``output`` only names the stage in messages)."""
    from .checks import as_int
    from .noise import plant_noise
    from .simulate import Uncertainty
    from .stages.design import COMPENSATOR, Design

    sim = cfg.simulation
    runs = sim.runs if runs is None else as_int(runs, "--runs", minimum=1)
    seed = sim.seed if seed is None else as_int(seed, "--seed", minimum=0)
    cfg.require("noise", "simulate")
    cfg.require("cost", "simulate")
    if isinstance(controller, Design):
        ctrl, cfg = controller, agree(controller, "design", cfg, tuple(COMPENSATOR))
    else:
        art, cfg = read_input(controller, "design", cfg, tuple(COMPENSATOR), output=output)
        ctrl = Design.from_read(art)
    noise, cost = cfg.noise, cfg.cost
    s = int(ctrl.attr("substeps"))
    from .budget import check_budget, estimate_simulate, may_run_compiled

    hold = None
    if hold_time is not None:  # known before the budget: the hold lengthens the horizon
        from .hold import hold_samples

        hold = ctrl.hold_law()
        if hold is None:
            raise ConfigError(f"{ctrl.label} has no hold law: design it with design.hold = true", key="--hold-time")
        hold = (hold, hold_samples(hold_time, hold.sample_time))
    check_budget(estimate_simulate(ctrl["t_samples"].size - 1, s, cfg.n, cfg.m, cfg.p, runs=runs,
                                   noise_substeps=sim.noise_substeps, chunk_size=sim.chunk_size,
                                   store_runs=sim.store_runs, workers=sim.workers,
                                   compiled=may_run_compiled(cfg, cfg.simulation_plant()),
                                   hold_samples=0 if hold is None else hold[1], hold_time=hold_time), cfg.budget)
    comp = ctrl.compensator()
    if hold is not None:
        from .hold import extend_compensator

        comp = extend_compensator(comp, *hold)
    truth, noise_differs = plant_noise(noise, sim)  # [noise] with the [simulation] overrides
    unc = Uncertainty(**truth, Xi_convention=noise.Xi_convention)
    options = dict(open_loop=open_loop, u_limit=sim.u_limit, noise_substeps=sim.noise_substeps,
                   chunk_size=sim.chunk_size, store_runs=sim.store_runs, engine=sim.engine,
                   controller=controller_object, max_diverged_fraction=sim.max_diverged_fraction)
    return SimulationProblem(ctrl=ctrl, args=(cfg.simulation_plant(), comp, unc, cost.Q0, cost.R0, cost.F0),
                             options=options, runs=runs, seed=seed, hold=hold, noise_differs=noise_differs, cfg=cfg)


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
        report = write_report([paths["simulate"], paths["simulate_open_loop"], paths["design"], paths["optimize"]],
                              tmp, worker=report_worker)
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
