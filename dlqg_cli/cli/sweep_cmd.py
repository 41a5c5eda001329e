"""``dlqg sweep``: true cost of each design method against the sample time."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import ConfigArg, JsonOpt, SeedOpt, SetOpt, command, command_line, emit, progress_bar, stderr_console


def _floats(text: str, name: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated numbers, got {text!r}", param_hint=name) from None


@command(app, "sweep")
def sweep_command(
    ctx: typer.Context,
    config: ConfigArg,
    sample_times: Annotated[str, typer.Option("--sample-times", help="Comma-separated sample times in seconds.",
                                              show_default=False)],
    methods: Annotated[str, typer.Option("--methods", help="Comma-separated design methods.")] = "digital,discrete,emulated",
    runs: Annotated[int, typer.Option("--runs", help="Monte-Carlo runs per point and method.")] = 200,
    seed: SeedOpt = None,
    jobs: Annotated[int, typer.Option("--jobs", "-j", help="Points run in parallel (processes).")] = 1,
    output: Annotated[Path, typer.Option("-o", "--output", help="Sweep artifact; the .md table and .png figure go beside it.")] = Path("sweep.h5"),
    keep: Annotated[Optional[Path], typer.Option("--keep-artifacts", help="Keep every point's artifacts in this directory.",
                                                 show_default=False)] = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """For each sample time: re-optimise (least N, then least energy), design with each method, simulate.

    A point that fails (e.g. the target is unreachable with trajectory.max_segments
    intervals) is recorded with its reason; the others go on. Exit 0 when at
    least one point succeeded, else the failures' exit code.

    \b
    Example:
      dlqg sweep configs/ibm7535_angles.toml --sample-times 0.03,0.05,0.07,0.1 --runs 200 -j 2 -o sweep.h5
    """
    from ..config import apply_overrides, parse_config, read_config_document
    from ..errors import ArtifactError, ConfigError, NumericalError
    from ..sweep import TABLE_HEADER, sweep, table_rows, write_sweep

    data, keys = apply_overrides(read_config_document(config), set_ or ())
    cfg = parse_config(data, source=str(config), base_dir=Path(config).resolve().parent, overridden=keys)
    times = _floats(sample_times, "--sample-times")
    chosen = [m.strip() for m in methods.split(",") if m.strip()]
    with progress_bar("sweep", total=len(times)) as bar:
        result = sweep(data, times, methods=chosen, runs=runs, seed=cfg.simulation.seed if seed is None else seed,
                       jobs=jobs, source=str(config), base_dir=Path(config).resolve().parent, keep_dir=keep,
                       progress=bar)
    written = write_sweep(result, output, config_toml=cfg.to_toml(), command=command_line(ctx))

    from rich.table import Table

    table = Table(title=f"sweep: {len(times)} sample times x {len(chosen)} methods, {runs} runs each",
                  title_justify="left")
    for col in TABLE_HEADER:
        table.add_column(col)
    for row in table_rows(result):
        table.add_row(*row)
    stderr_console().print(table)
    emit(written, json_, {"failed": [p.sample_time for p in result.points if not p.ok]})
    if not any(p.ok for p in result.points):
        # all bad config -> 2, else the worst numerical/artifact failure
        codes = {p.exit_code for p in result.points}
        error = ConfigError if codes == {2} else (ArtifactError if codes == {3} else NumericalError)
        message = f"every sample time failed (reasons in {written['table']}); the first: {result.points[0].reason}"
        raise error(message) if error is not ArtifactError else error(written["sweep"], message)
