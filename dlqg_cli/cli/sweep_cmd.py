"""``dlqg sweep``: the true cost of each design method over a grid of config values."""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from . import app
from ._common import ConfigArg, JsonOpt, RunsOpt, SeedOpt, SetOpt, command, command_line, counted, emit
from .console import progress_bar

__all__ = ["sweep_command", "sweep_outputs", "finish_sweep"]


def sweep_outputs(text: str, inputs: list[Path]) -> Path:
    """:func:`dlqg_cli.sweep.paths.sweep_outputs` (imported when called: the command line starts light)."""
    from ..sweep.paths import sweep_outputs as check

    return check(text, inputs)


class _Reporter:
    """Progress on stderr: a bar on a terminal, one plain line per finished point in a log."""

    def __init__(self, grid: Any, npoints: int, scheduler: str | None = None):
        self.grid, self.npoints, self.points_done, self.scheduler = grid, npoints, 0, scheduler
        self.tty = sys.stderr.isatty()
        self.bar: progress_bar | None = None
        self.done = self.total = 0

    def start(self, done: int, total: int) -> None:
        self.done, self.total = done, total
        if done:
            typer.echo(f"sweep: resuming, {done} of {total} (point, method) results already done", err=True)
        if self.tty:
            self.bar = progress_bar("sweep", total=total).__enter__()
            self.bar(done, total)

    def cap(self, asked: int, workers: int, why: str) -> None:
        option = f"--jobs {asked}" if self.scheduler is None else f"--scheduler {self.scheduler}"
        typer.echo(f"sweep: {option} capped to {counted(workers, 'worker')}: {why}", err=True)

    def result(self, r: Any) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar(self.done, self.total, info=self.grid.label(r.point))

    def point(self, index: int, results: list[Any]) -> None:
        self.points_done += 1
        if self.tty:
            return
        head = results[0]
        shape = f"N {head.segments}, t_f {head.final_time:.5g} s; " if head.segments else ""
        parts = [f"{r.method} {r.mc_mean:.5g} ± {r.mc_se:.2g}" if r.ok else
                 f"{r.method} failed in {r.stage} (exit {r.exit_code})" for r in results]
        # the point's place in the grid (stable across shards and --resume), then how far this run is
        typer.echo(f"sweep: point {index + 1}/{self.grid.size} {self.grid.label(index)}: {shape}"
                   + ", ".join(parts) + f" ({self.points_done} of {self.npoints} done)", err=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.__exit__(None, None, None)
            self.bar = None


def finish_sweep(table: Any, output: Path, ctx: typer.Context, json_: bool, what: str,
                 written: Any = None) -> None:
    """Write the artifact, table and figure; print the table, the summary and the paths; set the exit code."""
    from rich.table import Table

    from ..errors import NumericalError
    from ..sweep import summary_lines, table_header, table_rows, write_sweep
    from .console import print_table

    # the three outputs in one commit, the command's last: a signal after it lets the command finish, exit 0
    paths = write_sweep(table, output, command=command_line(ctx), final=True)
    if written is not None:
        written()
    rich_table = Table(title=what, title_justify="left")
    for col in table_header(table):
        rich_table.add_column(col)
    for row in table_rows(table, reasons=False):  # the summary below gives the reasons
        rich_table.add_row(*row)
    print_table(rich_table)
    summary = summary_lines(table)
    for line in summary:
        typer.echo(f"sweep: {line}", err=True)
    failed = [{"point": r.point, "method": r.method, "stage": r.stage, "exit_code": r.exit_code, "reason": r.reason}
              for row in table.rows() for r in row if not r.ok]
    emit(paths, json_, {"failed": failed})
    # exit 0 only when every point has a result: a CI job must not pass with a hole in its grid
    empty = [i for i in table.points if not table.point_ok(i)]
    if empty:
        first = table.results[(empty[0], table.methods[0])]
        which = ("every point failed" if len(empty) == len(table.points)
                 else f"{len(empty)} of {len(table.points)} points have no result (every method failed there)")
        raise NumericalError(f"{which}; reasons in {paths['table']}; the first, {table.grid.label(empty[0])}: "
                             f"{first.stage}: {first.reason}")


@command(app, "sweep")
def sweep_command(
    ctx: typer.Context,
    config: ConfigArg,
    grid: Annotated[Optional[list[str]], typer.Option(
        "--grid", metavar="KEY=V1,V2,...",
        help="Sweep a config key over TOML values (arrays keep their commas: 'trajectory.u_max=[20,8],[25,9]'). "
             "Repeatable: the points are the cartesian product.", show_default=False)] = None,
    sample_times: Annotated[Optional[str], typer.Option(
        "--sample-times", metavar="T1,T2,...",
        help="Shorthand for --grid trajectory.sample_time=T1,T2,... (seconds).", show_default=False)] = None,
    methods: Annotated[Optional[str], typer.Option(
        "--methods", metavar="M1,M2,...",
        help="Comma-separated design methods [default: every one with a form at every point: digital, discrete, "
             "and emulated unless a point has design.delay > 0].", show_default=False)] = None,
    runs: RunsOpt = None,
    seed: SeedOpt = None,
    jobs: Annotated[int, typer.Option("--jobs", "-j", help="Local worker processes.")] = 1,
    scheduler: Annotated[Optional[str], typer.Option(
        "--scheduler", metavar="ADDRESS|local:W",
        help="Run on dask.distributed: a scheduler address, or local:W for a LocalCluster of W processes "
             "(needs the [distributed] extra).", show_default=False)] = None,
    shard: Annotated[Optional[str], typer.Option(
        "--shard", metavar="I/K", help="Run only the I-th of K disjoint slices of the grid (join with sweep-merge).",
        show_default=False)] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue from the checkpoint beside -o; "
                                                          "nothing finished is computed again.")] = False,
    output: Annotated[str, typer.Option("-o", "--output", metavar="FILE", help="Sweep artifact; the .md table and .png figure "
                                                                "go beside it.")] = "sweep.h5",
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Check the options, every point's config and -o, "
                                                            "list the points on stderr, compute nothing.")] = False,
    keep: Annotated[Optional[Path], typer.Option("--keep-artifacts", help="Keep every point's artifacts in this directory.",
                                                 show_default=False)] = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """For each point of the grid: optimize, linearize, design with each method, simulate.

    Every (point, method) gets one status: its costs, or the stage, reason and
    exit code of its failure (the other methods go on). Each finished one is
    checkpointed in OUTPUT.checkpoint/ at once; after a crash or Ctrl-C,
    --resume computes only what is missing. Exit 0 when every point has a
    result (from at least one method), 1 when some point has none, 130 when
    interrupted.

    \b
    Example:
      dlqg sweep configs/ibm7535_angles.toml --sample-times 0.03,0.05,0.07,0.1 --runs 200 -j 2 -o sweep.h5
      dlqg sweep configs/ibm7535_angles.toml --grid 'trajectory.u_max=[20,7.2],[25,9]' --shard 1/2 -o s1.h5
    """
    from ..config import apply_overrides, read_config_document
    from ..errors import ConfigError
    from ..sweep import (check_swept_keys, checkpoint_dir, make_grid, parse_grid_option, parse_methods,
                         parse_shard, plan_sweep, point_config, sample_times_axis, sweep)
    from ..sweep.engine import parse_scheduler

    # every option is checked before the config is read, and the config before any work
    try:
        chosen = parse_methods(methods) if methods is not None else None
        axes = [parse_grid_option(g) for g in grid or ()]
        if sample_times is not None:
            axes.insert(0, sample_times_axis(sample_times))
        the_grid = make_grid(axes)
        the_shard = parse_shard(shard) if shard is not None else None
        scheduler = parse_scheduler(scheduler)
        if scheduler is not None and jobs != 1:
            raise ConfigError("choose one: --jobs runs a local pool, --scheduler runs on Dask", source="--jobs")
        for value, option, least in ((jobs, "--jobs", 1), (runs, "--runs", 1), (seed, "--seed", 0)):
            if value is not None and value < least:
                raise ConfigError(f"must be at least {least}, got {value}", source=option)
        check_swept_keys(the_grid)
    except ConfigError as exc:  # a bad option value is a usage error, reported as typer reports them
        raise typer.BadParameter(exc.message, param_hint=exc.source) from None
    path = sweep_outputs(output, [config])
    if keep is not None:  # before any work: the first point would fail to write there, late and for every point
        from ..artifacts import check_output

        check_output(str(keep), [config], kind="directory")
    data, _ = apply_overrides(read_config_document(config), set_ or ())
    spec, points = plan_sweep(data, str(config), Path(config).resolve().parent, the_grid, chosen, runs, seed,
                              the_shard, keep_dir=str(keep.resolve()) if keep else None)
    chosen = spec.methods
    npoints = len(points)
    if dry_run:
        if not points:
            typer.echo(f"sweep: shard {the_shard[0]}/{the_shard[1]} of the {the_grid.size}-point grid has no points",
                       err=True)
        for i in points:
            point_config(spec, i)
            typer.echo(f"sweep: point {i + 1}/{the_grid.size} {the_grid.label(i)}: {', '.join(chosen)}, "
                       f"{spec.runs} runs", err=True)
        return
    reporter = _Reporter(the_grid, npoints, scheduler)
    try:
        # SIGTERM (a CI runner cancelling the job) stops it as Ctrl-C does: `command` handles both
        table = sweep(spec, path, shard=the_shard, jobs=jobs, scheduler=scheduler, resume=resume,
                      on_result=reporter.result, on_point=reporter.point, on_start=reporter.start,
                      on_cap=reporter.cap)
    except KeyboardInterrupt:
        reporter.close()
        _interrupted(path, f"{reporter.done} of {reporter.total}")
    finally:
        reporter.close()
    n = len(table.points)
    what = (f"sweep: {counted(n, 'point')} x {counted(len(chosen), 'method')}, {spec.runs} runs each"
            + (f" (shard {the_shard[0]}/{the_shard[1]} of {the_grid.size} points)" if the_shard else ""))
    from ..sweep.checkpoint import Checkpoint

    def written() -> None:  # once the artifact holds every record, the checkpoint has done its job
        others = Checkpoint(path, {}).remove_unless_more(set(table.results))
        if others:
            typer.echo(f"sweep: {checkpoint_dir(path)} is kept: it holds {others} more (point, method) result"
                       f"{'s' * (others != 1)} than this run's (other shards or methods), for their --resume",
                       err=True)

    try:
        finish_sweep(table, path, ctx, json_, what, written=written)
    except KeyboardInterrupt:  # before its outputs were replaced (together, or not at all); the checkpoint has it all
        _interrupted(path, f"all {reporter.total}", finishing=True)


def _interrupted(path: Path, how_many: str, finishing: bool = False) -> None:
    """Ctrl-C or SIGTERM: say what is kept for --resume, exit 130 (143)."""
    from ..sweep import checkpoint_dir

    if checkpoint_dir(path).exists():
        typer.echo(f"error: interrupted; {how_many} (point, method) results are kept in {checkpoint_dir(path)}: "
                   "rerun with --resume to finish", err=True)
    elif finishing:  # before the commit of the three outputs, which were all left as they were
        typer.echo(f"error: interrupted; {path} and the table and figure beside it were not replaced", err=True)
    else:
        typer.echo("error: interrupted before any (point, method) finished; nothing to resume", err=True)
    from ..interrupt import pending

    raise typer.Exit(128 + int(pending() or signal.SIGINT))
