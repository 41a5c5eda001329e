"""Sweeps: the true cost of each design method over a grid of config values.

How the parts fit:

``grid``        the swept keys and values (``--grid``, ``--sample-times``), the
                points of their cartesian product and the shards (``--shard I/K``)
``tasks``       the work, as two picklable tasks: design a point (optimize,
                linearize, design each method), simulate one (point, method)
``engine``      where tasks run: this process, a local process pool, or Dask
``runner``      the loop that submits tasks and checkpoints every finished
                (point, method)
``checkpoint``  the records on disk beside the output, for ``--resume``
``output``      the ``sweep`` artifact and its markdown table, and reading them
                back (for ``sweep-merge``): :class:`SweepTable`, the sweep's result type
``figure``      the figure beside them
``paths``       where the three files go, checked before any work
``from_config`` the sweep of a :class:`~dlqg_cli.config.Config` object (``dlqg.sweep``)

:func:`plan_sweep` makes the spec of a sweep of a config document (the
command line and ``dlqg.sweep`` both);
:func:`sweep` runs (a shard of) a sweep and returns its :class:`SweepTable`;
:func:`merge_shards` joins shard artifacts into the table of the whole sweep.
Every (point, method) has one status: its numbers, or the stage, reason and
exit code of its failure; the results do not depend on the engine, the
number of workers, the shard split or on interruptions.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ..errors import ArtifactError, ConfigError
from ..methods import DELAYED_FORM, METHODS
from .checkpoint import Checkpoint, checkpoint_dir
from .grid import Axis, Grid, make_grid, parse_grid_option, parse_shard, sample_times_axis, shard_points
from .output import SweepTable, read_sweep, summary_lines, table_header, table_rows, write_sweep
from .tasks import MethodResult, SweepSpec, point_config

__all__ = ["METHODS", "Axis", "Grid", "MethodResult", "SweepSpec", "SweepTable", "checkpoint_dir", "make_grid",
           "default_methods", "check_swept_keys", "plan_sweep", "sweep_identity", "merge_shards",
           "parse_grid_option", "parse_methods", "parse_shard", "read_sweep", "sample_times_axis", "summary_lines",
           "sweep", "table_header", "table_rows", "write_sweep", "config_identity", "point_config", "shard_points"]


def parse_methods(text: str | Sequence[str], source: str = "--methods") -> tuple[str, ...]:
    """``--methods a,b`` (or the names as a sequence): known, distinct, at least one (checked before any work)."""
    items = text.split(",") if isinstance(text, str) else [str(m) for m in text]
    chosen = [m.strip() for m in items if m.strip()]
    if not chosen:
        raise ConfigError(f"give at least one of {', '.join(METHODS)}", source=source)
    for m in chosen:
        if m not in METHODS:
            raise ConfigError(f"unknown method {m!r}: expected some of {', '.join(METHODS)}", source=source)
        if chosen.count(m) > 1:
            raise ConfigError(f"{m} is given twice", source=source)
    return tuple(chosen)


def check_swept_keys(grid: Grid, runs: str = "--runs", seed: str = "--seed", methods: str = "--methods",
                     source: str = "--grid") -> None:
    """Refuse sweeping what one sweep holds fixed: the Monte-Carlo size and stream (so methods and
    points compare) and the design method (each point is designed with every one of ``methods``).
    ``runs``, ``seed``, ``methods`` name where those are given instead."""
    for key, option in (("simulation.runs", runs), ("simulation.seed", seed)):
        if key in grid.keys:
            raise ConfigError(f"{key} cannot be swept: give {option} (one value for the whole sweep)", source=source)
    if "design.method" in grid.keys:
        raise ConfigError(f"design.method cannot be swept: give {methods} (each point is designed with every "
                          "one of them)", source=source)


def plan_sweep(data: Mapping[str, Any], source: str, base_dir: str | Path | None, grid: Grid,
               methods: Sequence[str] | None = None, runs: int | None = None, seed: int | None = None,
               shard: tuple[int, int] | None = None, keep_dir: str | None = None) -> tuple[SweepSpec, list[int]]:
    """The spec of a sweep of config document ``data`` and the points of ``shard`` (all by default).

    ``methods`` None: :func:`default_methods`; ``runs``, ``seed`` None: the config's
    ``[simulation]`` (the same at every point). Validates the first point's config.
    """
    points = shard_points(grid.size, shard)
    base = str(base_dir) if base_dir is not None else None
    spec = SweepSpec(data=data, source=source, base_dir=base, grid=grid, methods=METHODS, runs=1, seed=0,
                     keep_dir=keep_dir)
    if methods is None:
        methods = default_methods(spec, points)
    spec = replace(spec, methods=tuple(methods))
    sim = point_config(spec, points[0] if points else 0).simulation  # [simulation] is the same at every point
    return replace(spec, runs=sim.runs if runs is None else runs, seed=sim.seed if seed is None else seed), points


def default_methods(spec: SweepSpec, points: Sequence[int]) -> tuple[str, ...]:
    """The methods a sweep without ``--methods`` designs with: every one that has a form at each of
    ``points`` (a computation delay leaves out those without a delayed design)."""
    delayed = any(point_config(spec, i).design.delay > 0.0 for i in points)
    return tuple(m for m in METHODS if not delayed or m in DELAYED_FORM)


def sweep_identity(spec: SweepSpec, points: Sequence[int]) -> dict[str, Any]:
    """What the results of ``points`` depend on, as a checkpoint records it: the config, the grid,
    the Monte-Carlo size and seed, and the sha256 of each file a point's model reads (a URDF, by
    ``"<key> = <path>"``). Validates every point's config (a ConfigError names the bad one)."""
    files: dict[str, str] = {}
    for i in points:
        doc = spec.grid.apply(spec.data, i)
        for key, digest in point_config(spec, i).model.files.items():
            value: Any = doc
            for part in key.split("."):
                value = value.get(part, {}) if isinstance(value, dict) else {}
            files[f"{key} = {value}"] = digest
    return {"config_toml": config_identity(spec.data), "grid": spec.grid.to_json(), "runs": spec.runs,
            "seed": spec.seed, "model_files": files}


def config_identity(data: Mapping[str, Any]) -> str:
    """The config document as canonical TOML: what checkpoints and shards must agree on."""
    import tomli_w

    def canonical(v: Any) -> Any:
        return {k: canonical(v[k]) for k in sorted(v)} if isinstance(v, dict) else v

    return tomli_w.dumps(canonical(dict(data)))


def sweep(
    spec: SweepSpec,
    output: str | Path,
    *,
    shard: tuple[int, int] | None = None,
    jobs: int = 1,
    scheduler: str | None = None,
    resume: bool = False,
    checkpoint: bool = True,
    on_result: Callable[[MethodResult], None] | None = None,
    on_point: Callable[[int, list[MethodResult]], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
    on_cap: Callable[[int, int, str], None] | None = None,
) -> SweepTable:
    """Run the points of ``shard`` (all by default) that are not yet done.

    Parameters
    ----------
    spec : SweepSpec
    output : path
        The sweep artifact to be written; the checkpoint lives beside it.
    resume : bool
        Continue from the checkpoint beside ``output`` (else one there is refused).
    checkpoint : bool
        Keep a checkpoint while running (the caller removes it once the
        artifact is written).
    jobs : int
        Local worker processes (``scheduler`` None), or with ``scheduler``
        ``local:W`` its W: capped to the (point, method) results still to
        compute and to the usable CPUs (:func:`~dlqg_cli.sweep.engine.worker_cap`).
    on_start : callable, optional
        Called with (results already done, results in all) before the work.
    on_cap : callable, optional
        Called with (workers asked, workers started, why) when the cap applies.

    Raises
    ------
    ConfigError
        A point's config is invalid (every point is checked before any work),
        or a checkpoint exists without ``resume``.
    ArtifactError
        The checkpoint was made by another sweep, config or dlqg version.
    KeyboardInterrupt
        Ctrl-C: the workers are stopped, the finished results stay checkpointed.
    """
    from .engine import open_engine
    from .runner import run_points

    if spec.runs < 1:
        raise ConfigError(f"must be at least 1, got {spec.runs}", source="--runs")
    if jobs < 1:
        raise ConfigError(f"must be at least 1, got {jobs}", source="--jobs")
    points = shard_points(spec.grid.size, shard)
    identity = sweep_identity(spec, points)  # every point's config checked: a bad value fails now, not after hours
    output = Path(output)
    ckpt = Checkpoint(output, identity) if checkpoint else None
    done: dict[tuple[int, str], MethodResult] = {}
    fresh = False
    if ckpt is not None:
        if ckpt.exists() and not resume:
            raise ConfigError("holds the results of an unfinished sweep: pass --resume to continue it, "
                              "or remove it to start afresh", source=str(ckpt.path))
        fresh = not ckpt.exists()
        # a finished sweep at -o is the checkpoint of --resume: checked (and refused if it is another
        # sweep's) before anything is written
        finished = _finished_records(output, ckpt) if resume and fresh else []
        ckpt.start()
        wanted = {(i, m) for i in points for m in spec.methods}
        done = {k: r for k, r in ckpt.load().items() if k in wanted}
        for r in finished:
            if (r.point, r.method) in wanted:
                ckpt.save(r)
                done[(r.point, r.method)] = r
    if on_start:
        on_start(len(done), len(points) * len(spec.methods))
    if len(done) < len(points) * len(spec.methods):  # a finished checkpoint needs no workers
        from .engine import worker_cap

        local = scheduler is not None and scheduler.startswith("local:")
        asked = int(scheduler.partition(":")[2]) if local else jobs
        if scheduler is None or local:  # a remote cluster's workers are its own
            workers, why = worker_cap(asked, len(points) * len(spec.methods) - len(done))
            if workers < asked:
                jobs, scheduler = (1, f"local:{workers}") if local else (workers, None)
                if on_cap:
                    on_cap(asked, workers, why)
        try:
            with open_engine(jobs, scheduler) as engine:
                run_points(spec, points, engine, ckpt, done, on_result=on_result, on_point=on_point)
        except BaseException:
            if ckpt is not None and fresh and not ckpt.load():
                ckpt.remove()  # nothing finished (say the scheduler was unreachable): nothing to resume
            raise
    return SweepTable(grid=spec.grid, points=points, methods=spec.methods, results=done, runs=spec.runs,
                      seed=spec.seed, config_toml=config_identity(spec.data), shard=shard or (1, 1))


def _finished_records(output: Path, ckpt: Checkpoint) -> list[MethodResult]:
    """The records of the finished sweep artifact at ``output``, for ``--resume`` (none if there is none).

    Raises
    ------
    ArtifactError
        ``output`` is a sweep artifact of another config, grid, runs, seed or
        dlqg version (as a checkpoint of another sweep is refused), or one
        changed since it was written.
    """
    if not output.is_file():
        return []
    from .output import ChangedArtifactError

    try:
        table, art = read_sweep(output)
    except ChangedArtifactError:
        raise  # its numbers were changed after it was written: say so rather than silently recompute
    except ArtifactError:
        return []
    ckpt.check_identity({"config_toml": table.config_toml, "grid": table.grid.to_json(), "runs": table.runs,
                         "seed": table.seed, "dlqg_version": art.attrs.get("dlqg_version")}, art.path)
    return [r for r in table.results.values() if r.stage != "worker"]


def merge_shards(paths: Sequence[str | Path]) -> SweepTable:
    """Join shard artifacts of one sweep into the table of the whole sweep.

    Raises
    ------
    ArtifactError
        A shard of another config, grid, methods, runs, seed or dlqg version,
        a shard (or point) given twice, or one changed since it was written
        (:class:`~dlqg_cli.sweep.output.ChangedArtifactError`, naming the dataset).
    ConfigError
        Shards are missing (the merged table would silently lack points).
    """
    if not paths:
        raise ConfigError("give the shard artifacts to merge", source="sweep-merge")
    first, first_art = read_sweep(paths[0])
    results: dict[tuple[int, str], MethodResult] = {}
    owner: dict[int, Path] = {}
    shards: dict[int, Path] = {}
    for path in paths:
        table, art = (first, first_art) if path is paths[0] else read_sweep(path)
        for what, a, b in (("config", table.config_toml, first.config_toml),
                           ("grid", table.grid.to_json(), first.grid.to_json()),
                           ("methods", table.methods, first.methods), ("runs", table.runs, first.runs),
                           ("seed", table.seed, first.seed), ("number of shards", table.shard[1], first.shard[1]),
                           ("dlqg version", art.attrs.get("dlqg_version"), first_art.attrs.get("dlqg_version"))):
            if a != b:
                raise ArtifactError(art.path, f"is a shard of another sweep than {first_art.path}: its {what} differs")
        if table.shard[0] in shards:
            raise ArtifactError(art.path, f"is shard {table.shard[0]}/{table.shard[1]} again "
                                          f"(already given as {shards[table.shard[0]]})")
        shards[table.shard[0]] = art.path
        for i in table.points:
            if i in owner:
                raise ArtifactError(art.path, f"holds point {i} again (already in {owner[i]})")
            owner[i] = art.path
        results |= table.results
    K = first.shard[1]
    missing = [k for k in range(1, K + 1) if k not in shards]
    if missing or len(owner) != first.grid.size:
        raise ConfigError(f"shard{'s' * (len(missing) != 1)} {', '.join(f'{k}/{K}' for k in missing) or '?'} "
                          f"{'is' if len(missing) == 1 else 'are'} missing "
                          f"({first.grid.size - len(owner)} of {first.grid.size} points)", source="sweep-merge")
    return SweepTable(grid=first.grid, points=sorted(owner), methods=first.methods, results=results,
                      runs=first.runs, seed=first.seed, config_toml=first.config_toml)


# calling this module runs the API's function of its name (dlqg_cli._stage_module): dlqg.sweep(cfg, grid)
import sys as _sys  # noqa: E402

from .._stage_module import StageModule as _StageModule  # noqa: E402

_sys.modules[__name__].__class__ = _StageModule
