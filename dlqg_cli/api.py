"""The Python API: configs, the stages in memory, the whole pipeline, reading results back.

Everything here is also in the package namespace (``import dlqg_cli as dlqg``;
``dlqg.optimize(cfg)``). A config comes from a TOML file (:func:`load_config`)
or from Python (:func:`make_config`, with a model object of your own); each stage
takes the previous stage's result and returns its own, in memory; a result
is written with ``res.to_artifact(path)`` and read back with :func:`read`.
Shapes use ``N`` sampling intervals, ``n`` states, ``m`` inputs, ``p``
outputs, ``K = N substeps + 1`` RK4 nodes.
"""

from __future__ import annotations

import copy
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Mapping

if TYPE_CHECKING:
    from .config import Config
    from .export import ExportResult
    from .models.base import Model
    from .stages.base import StageResult
    from .stages.design import Design
    from .stages.linearization import Linearization
    from .stages.simulation import Simulation
    from .stages.trajectory import Trajectory
    from .sweep.output import SweepTable

__all__ = ["load_config", "make_config", "override", "optimize", "linearize", "design", "simulate", "export", "run",
           "sweep", "read", "Run"]

Overrides = Mapping[str, Any] | Iterable[str] | None


# --------------------------------------------------------------------------- configs
def _apply(doc: dict[str, Any], overrides: Overrides) -> tuple[dict[str, Any], list[str]]:
    """``doc`` with ``overrides`` applied: ``{"design.method": "discrete"}`` (None removes a key;
    ``{"model": {...}}`` replaces a section), or ``--set`` texts ``["design.method=discrete"]``."""
    from .config import apply_overrides
    from .errors import ConfigError

    if overrides is None:
        return doc, []
    if not isinstance(overrides, Mapping):
        return apply_overrides(doc, [str(o) for o in overrides])
    doc = copy.deepcopy(doc)
    for key, value in overrides.items():
        *tables, name = str(key).split(".")
        if not tables and not isinstance(value, Mapping):  # a section is given whole, as a table
            raise ConfigError(f"expected a dotted key like noise.Theta (or a section's whole table), got {key!r}",
                              source="overrides")
        table = doc
        for part in tables:
            table = table.setdefault(part, {})
            if not isinstance(table, dict):
                raise ConfigError(f"{part} is not a table", source=f"overrides[{key!r}]")
        if value is None:
            table.pop(name, None)
        else:
            table[name] = _plain(value)
    return doc, [str(k) for k in overrides]


def _plain(value: Any) -> Any:
    """A value as TOML holds it (arrays as nested lists)."""
    import numpy as np

    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


def load_config(path: str | Path, overrides: Overrides = None) -> "Config":
    """Read and validate a TOML config.

    Parameters
    ----------
    path : str or Path
    overrides : mapping or sequence of str, optional
        ``{"simulation.runs": 200, "design.method": "discrete"}`` (``None``
        removes a key; a section's name with a table replaces the section),
        or ``--set`` texts (``["simulation.runs=200"]``).

    Returns
    -------
    Config

    Raises
    ------
    ConfigError
        Naming the file and key.
    """
    from .config import parse_config, read_config_document

    path = Path(path)
    doc, keys = _apply(read_config_document(path), overrides)
    return parse_config(doc, source=str(path), base_dir=path.resolve().parent, overridden=keys)


def override(cfg: "Config", overrides: Overrides) -> "Config":
    """``cfg`` with ``overrides`` (as :func:`load_config` takes them); ``cfg`` itself is unchanged."""
    from .config import parse_config

    doc, keys = _apply(cfg.to_dict(), overrides)
    return parse_config(doc, source=cfg.source, base_dir=cfg.base_dir, overridden=(*cfg.overridden, *keys))


#: Models given to :func:`make_config` as objects, by the name their config's ``model.kind`` refers to.
_MODELS: dict[str, Any] = {}
_COUNT = itertools.count(1)


def __getattr__(name: str) -> Any:  # the factory of a model given as an object (model.kind "dlqg_cli.api:NAME")
    if name in _MODELS:
        model = _MODELS[name]
        return lambda: model
    raise AttributeError(name)


def make_config(model: Model | Mapping[str, Any], *, source: str = "<python>",
                **sections: Mapping[str, Any]) -> "Config":
    """A validated config from Python: a model and the other sections as keyword arguments.

    Parameters
    ----------
    model : Model or mapping
        A model object (the :class:`~dlqg_cli.models.Model` protocol; e.g. a
        :class:`~dlqg_cli.models.PlantModel` subclass), or the ``[model]``
        table (``{"kind": "lti", "A": ..., "B": ...}``).
    source : str
        How messages name this config.
    **sections : mapping
        ``trajectory={...}``, ``noise={...}``, ``cost={...}``, ``output=``,
        ``linearize=``, ``design=``, ``analysis=``, ``simulation=``,
        ``budget=``: the TOML tables (arrays may be numpy arrays).

    Returns
    -------
    Config
        A model object lives in this process only: its config names it
        ``dlqg_cli.api:<name>``, which another process cannot load.
    """
    from .config import parse_config

    if isinstance(model, Mapping):
        table = dict(model)
    else:
        name = f"model_{next(_COUNT)}_{type(model).__name__}"
        _MODELS[name] = model
        table = {"kind": f"{__name__}:{name}"}
    doc = {"model": table, **{k: dict(v) for k, v in sections.items()}}
    return parse_config(_plain(doc), source=source)


# --------------------------------------------------------------------------- the stages
def optimize(cfg: "Config", *, progress: Callable[..., None] | None = None) -> "Trajectory":
    """The ideal trajectory of ``cfg``'s ``[trajectory]`` (``dlqg optimize``).

    Returns
    -------
    Trajectory
        ``t_samples`` (N+1,), ``u_nominal`` (N, m), ``x_nominal`` (N+1, n),
        ``x_nodes`` (K, n), ``y_nominal`` (N, p); ``final_time``, ``converged``, ...

    Raises
    ------
    NumericalError
        The solver did not converge, or the target is unreachable.
    """
    from .stages.trajectory import optimize as stage

    return stage(cfg, progress=progress)


def linearize(cfg: "Config", traj: "Trajectory", *, delay: float | None = None) -> "Linearization":
    """The Jacobians of the model along ``traj`` (``dlqg linearize``).

    Parameters
    ----------
    delay : float, optional
        The computation delay, s, the design will assume (overrides ``design.delay``): each
        interval's Jacobian grid is split at ``t_k + delay``, and the nominal is the plant's
        response to the input applied that late. Give :func:`design` the same ``delay``.

    Returns
    -------
    Linearization
        ``A`` (J, G, n, n), ``B`` (J, G, n, m) on each interval's Jacobian grid
        ``t_grid`` (J, G), ``J = N`` (``2 N`` with a delay); ``C`` (N, p, n) at the samples.
    """
    from .stages.linearization import linearize as stage

    if delay is not None:
        cfg = override(cfg, {"design.delay": delay})
    return stage(cfg, traj)


def design(cfg: "Config", lin: "Linearization", *, method: str | None = None, **options: Any) -> "Design":
    """The sampled-data LQG compensator and its predicted cost (``dlqg design``).

    Parameters
    ----------
    cfg : Config
    lin : Linearization
    method : {"digital", "discrete", "emulated"}, optional
        Overrides ``design.method``.
    **options
        Any other ``[design]`` key (``hold=True``, ``rtol=1e-8``,
        ``estimator="current"``, ``delay=0.01``): as
        ``override(cfg, {"design.hold": True})``, validated the same way. A
        ``delay`` must be the one ``lin`` was made for (``linearize(cfg, traj, delay=...)``).

    Returns
    -------
    Design
        Gains ``L`` (N, m, n) and ``H`` (N, n, p), the interval integrals
        ``Phi`` (N, n, n), ``Gamma`` (N, n, m), ...; ``expected_cost`` and
        ``expected_cost_open_loop``; ``des.compensator()`` is what simulate runs.
        With a delay or the current estimator also ``Lu`` (N, m, m), ``Gamma1``,
        ``Gamma2`` (N, n, m) and, current, ``K`` (N, n, p), ``P_filtered`` (N, n, n)
        (``des.timing()``: the compensator's timing fields).
    """
    from .stages.design import design as stage

    if options:
        cfg = override(cfg, {f"design.{key}": value for key, value in options.items()})
    return stage(cfg, lin, method=method)


def simulate(cfg: "Config", des: "Design", *, runs: int | None = None, seed: int | None = None,
             open_loop: bool = False, hold_time: float | None = None, controller: Any = None,
             progress: Callable[..., None] | None = None) -> "Simulation":
    """Monte-Carlo runs of the nonlinear plant under ``des`` (``dlqg simulate``).

    Parameters
    ----------
    runs, seed : int, optional
        Override ``simulation.runs``, ``simulation.seed``.
    open_loop : bool
        The nominal input alone.
    hold_time : float, optional
        Seconds of the design's hold law after t_f (``design.hold``).
    controller : SampleController, optional
        Any per-sample controller instead of ``des``'s compensator.

    Returns
    -------
    Simulation
        ``mean_cost``, ``cost_standard_error``, ``predicted_cost``, ``z_score``;
        ``sim["runs/cost"]`` (R,), ``dx_mean`` (N+1, n), ``stored/x`` (S, K, n), ...
    """
    from .stages.simulation import simulate as stage

    return stage(cfg, des, runs=runs, seed=seed, open_loop=open_loop, hold_time=hold_time, controller=controller,
                 progress=progress)


def export(des: "Design | str | Path", fmt: str = "c", directory: str | Path = ".", *,
           name: str = "dlqg_controller", precision: str = "double") -> "ExportResult":
    """The compensator as C99 (``fmt="c"``), a .mat or a JSON file (``dlqg export``).

    Parameters
    ----------
    des : Design or path
        A design, or a design artifact's path. The export names the artifact
        it was made from (and its sha256): a design only in memory is first
        written to ``directory/controller.h5``.
    fmt : {"c", "mat", "json"}
    directory : path
        Created if needed.
    name : str
        The C prefix and the files' stem.
    precision : {"double", "float"}
        Of the C tables.

    Returns
    -------
    ExportResult
        ``paths`` written, ``multiply_adds`` per sample, ``table_bytes``, ...
    """
    from .export import export_controller
    from .stages.base import StageResult

    if isinstance(des, StageResult):
        if des.path is None:
            Path(directory).mkdir(parents=True, exist_ok=True)
            des = des.to_artifact(Path(directory) / "controller.h5")
        des = des.path
    return export_controller(des, fmt, directory, name=name, precision=precision)


@dataclass(frozen=True)
class Run:
    """Every result of :func:`run`: ``trajectory``, ``linearization``, ``design``, ``simulation``
    (closed loop) and ``open_loop``; ``directory`` where they were written (or None)."""

    trajectory: Trajectory
    linearization: Linearization
    design: Design
    simulation: Simulation
    open_loop: Simulation
    directory: Path | None = None


def run(cfg: "Config", *, runs: int | None = None, seed: int | None = None,
        directory: str | Path | None = None) -> Run:
    """optimize, linearize, design and simulate (closed and open loop): ``dlqg run``.

    Parameters
    ----------
    runs, seed : int, optional
        Override ``[simulation]``.
    directory : path, optional
        Write every artifact and the report there (as ``dlqg run -o``); by
        default nothing is written.

    Returns
    -------
    Run
    """
    if directory is None:
        from .pipeline import run_stages

        out = run_stages(cfg, runs=runs, seed=seed)
    else:
        from .pipeline import run_pipeline

        out = run_pipeline(cfg, directory, runs=runs, seed=seed)["results"]
    return Run(out["optimize"], out["linearize"], out["design"], out["simulate"], out["simulate_open_loop"],
               None if directory is None else Path(directory))


def sweep(cfg: "Config", grid: Mapping[str, Iterable[Any]], *, methods: str | Iterable[str] | None = None,
          runs: int | None = None, seed: int | None = None, jobs: int = 1, scheduler: str | None = None,
          shard: tuple[int, int] | None = None, output: str | Path | None = None, resume: bool = False,
          progress: Callable[[int, int], None] | None = None) -> "SweepTable":
    """The true cost of each design method over a grid of config values (``dlqg sweep``).

    Parameters
    ----------
    grid : mapping of str to list
        The swept keys and their values: ``{"trajectory.sample_time": [0.05, 0.07]}``;
        the points are the cartesian product (the last key varies fastest).
    methods : str or sequence of str, optional
        Default: every method with a form at every point (``dlqg_cli.sweep.default_methods``).
    runs, seed : int, optional
        The Monte-Carlo size and seed of every (point, method); default ``[simulation]``'s.
    jobs, scheduler, shard
        As ``--jobs``, ``--scheduler`` (``"local:W"`` or an address), ``--shard I/K`` as ``(I, K)``.
    output : path, optional
        Write the sweep artifact there, with its ``.md`` table and ``.png`` figure
        beside it, checkpointing each finished (point, method) in ``OUTPUT.checkpoint/``
        while running (``resume=True`` continues from it). By default nothing is written.
    progress : callable, optional
        Called with (results done, results in all).

    Returns
    -------
    SweepTable
        ``records()``: one dict per (point, method); ``complete``: every point has a result;
        ``to_artifact(path)``. A failed (point, method) is a record (``ok`` False, its stage
        and reason), not an exception; a bad key or value is a ConfigError before any work.
    """
    from .sweep.from_config import sweep_config

    return sweep_config(cfg, grid, methods=methods, runs=runs, seed=seed, jobs=jobs, scheduler=scheduler,
                        shard=shard, output=output, resume=resume, progress=progress)


def read(path: str | Path) -> "StageResult | SweepTable":
    """The result an artifact holds, as its stage's type (validated).

    Returns
    -------
    Trajectory, Linearization, Design, Simulation or SweepTable

    Raises
    ------
    ArtifactError
        Not a dlqg artifact of one of these stages, or invalid.
    """
    from .artifacts import read_artifact
    from .stages.design import Design
    from .stages.linearization import Linearization
    from .stages.simulation import Simulation
    from .stages.trajectory import Trajectory
    from .sweep.output import SweepTable

    types: dict[str, Any] = {cls.STAGE: cls for cls in (Trajectory, Linearization, Design, Simulation)}
    types["sweep"] = SweepTable
    return types[(art := read_artifact(path, tuple(types))).stage].from_read(art)
