"""A sweep of a :class:`~dlqg_cli.config.Config` object, as :func:`dlqg_cli.api.sweep` runs it.

The same spec, tasks and runner as ``dlqg sweep`` (:func:`~dlqg_cli.sweep.plan_sweep`,
:func:`~dlqg_cli.sweep.sweep`); the differences are at the edge: the grid is a
mapping of values, not TOML text; the config is the resolved one (what the
artifact records as ``config_toml``); and nothing is written unless an output
path is given.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ..errors import ConfigError
from .grid import _KEY, Axis, Grid, make_grid, toml_value

__all__ = ["grid_from_mapping", "sweep_config"]


def grid_from_mapping(grid: Mapping[str, Sequence[Any]] | Grid) -> Grid:
    """``{"trajectory.sample_time": [0.05, 0.07], ...}`` as a :class:`Grid` (the first key varies slowest).

    Raises
    ------
    ConfigError
        Naming the key: not dotted, no values or not a list of them, a value given twice
        or not a TOML value.
    """
    from ..api import _plain

    if isinstance(grid, Grid):
        return grid
    if not isinstance(grid, Mapping) or not grid:
        raise ConfigError("give the points to sweep as {key: [values]}, e.g. "
                          "{'trajectory.sample_time': [0.05, 0.07]}", source="grid")
    axes = []
    for key, values in grid.items():
        where = f"grid[{key!r}]"
        if not isinstance(key, str) or not _KEY.fullmatch(key):
            raise ConfigError(f"expected a dotted key like trajectory.u_max, got {key!r}", source="grid")
        values = _plain(values)
        if not isinstance(values, list) or not values:
            raise ConfigError(f"expected a non-empty list of values, got {values!r}", source=where)
        for i, v in enumerate(values):
            try:
                text = toml_value(v)
            except TypeError:
                raise ConfigError(f"value {v!r} is not a TOML value", source=where) from None
            if v in values[:i]:
                raise ConfigError(f"value {text} is given twice", source=where)
        axes.append(Axis(key, tuple(values)))
    return make_grid(axes)


def sweep_config(cfg: Any, grid: Mapping[str, Sequence[Any]] | Grid, *, methods: str | Sequence[str] | None = None,
                 runs: int | None = None, seed: int | None = None, jobs: int = 1, scheduler: str | None = None,
                 shard: tuple[int, int] | None = None, output: str | Path | None = None, resume: bool = False,
                 progress: Callable[[int, int], None] | None = None) -> Any:
    """The :class:`~dlqg_cli.sweep.output.SweepTable` of ``cfg`` over ``grid`` (see :func:`dlqg_cli.api.sweep`)."""
    from . import check_swept_keys, parse_methods, plan_sweep, sweep
    from .checkpoint import Checkpoint
    from .engine import parse_scheduler

    the_grid = grid_from_mapping(grid)
    check_swept_keys(the_grid, runs="runs=", seed="seed=", methods="methods=", source="grid")
    chosen = parse_methods(methods, source="methods") if methods is not None else None
    for value, name, least in ((jobs, "jobs", 1), (runs, "runs", 1), (seed, "seed", 0)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < least):
            raise ConfigError(f"must be an integer of at least {least}, got {value!r}", source=name)
    if shard is not None:
        if not (len(shard) == 2 and all(isinstance(k, int) for k in shard) and 1 <= shard[0] <= shard[1]):
            raise ConfigError(f"expected (I, K) with 1 <= I <= K, got {shard!r}", source="shard")
        shard = (shard[0], shard[1])
    if resume and output is None:
        raise ConfigError("resume continues from the checkpoint beside an output: give output=", source="resume")
    scheduler = parse_scheduler(scheduler)
    if scheduler is not None and jobs != 1:
        raise ConfigError("choose one: jobs runs a local pool, scheduler runs on Dask", source="jobs")
    if (jobs > 1 or scheduler is not None) and cfg.model.kind.startswith("dlqg_cli.api:"):
        raise ConfigError("a model object lives in this process, which the workers cannot load: give jobs=1, "
                          "or name the model's factory in model.kind", source="jobs")
    path = None
    if output is not None:
        from .paths import sweep_outputs

        path = sweep_outputs(str(output), [])
    spec, points = plan_sweep(cfg.to_dict(), cfg.source, cfg.base_dir, the_grid, chosen, runs, seed, shard)
    done = [0, len(points) * len(spec.methods)]

    def start(already: int, total: int) -> None:
        done[:] = [already, total]
        if progress:
            progress(already, total)

    def result(_: Any) -> None:
        done[0] += 1
        if progress:
            progress(done[0], done[1])

    # without an output nothing is written: no checkpoint, and the engine's path is only a name
    table = sweep(spec, path if path is not None else "sweep.h5", shard=shard, jobs=jobs,
                  scheduler=scheduler, resume=resume, checkpoint=path is not None, on_start=start, on_result=result)
    if path is None:
        return table
    table = table.to_artifact(path)
    Checkpoint(path, {}).remove_unless_more(set(table.results))  # the artifact holds every record now
    return table
