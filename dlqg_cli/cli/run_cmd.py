"""``dlqg run``: the whole pipeline in one command."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import ConfigArg, JsonOpt, RunsOpt, SeedOpt, SetOpt, command, command_line, emit, format_progress, warn
from .console import COMPILING, stage_status


@command(app, "run")
def run_command(
    ctx: typer.Context,
    config: ConfigArg,
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", help="Directory for every artifact and the report [default: results/<config name>/].",
        show_default=False)] = None,
    runs: RunsOpt = None,
    seed: SeedOpt = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """optimize, linearize, design, simulate (closed and open loop) and report, in one go.

    With --json the object also carries "seconds": the wall time of each stage.

    \b
    Examples:
      dlqg run configs/ibm7535_angles.toml
      dlqg run configs/ibm7535_angles.toml --runs 200 -o /tmp/ibm --set design.method=discrete
    """
    import time

    from ..config import load_config
    from ..pipeline import run_pipeline
    from .report_cmd import print_summary, take_early_worker

    cfg = load_config(config, set_ or ())
    outdir = output if output is not None else Path("results") / Path(config).stem
    start = time.perf_counter()
    began: dict[str, float] = {}  # stage -> when it started, for the --json timings
    with stage_status("run") as status:
        def stage_started(stage: str) -> None:
            began[stage] = time.perf_counter()
            status.update(f"[bold]{stage}[/bold] ({began[stage] - start:.1f} s)", stage=stage)
            if stage.startswith("simulate") and not cfg.simulation.engine == "numpy":
                status.note(f"[bold]{stage}[/bold]: {COMPILING}")

        def progress(*args, **kw) -> None:
            if args and isinstance(args[0], dict):
                status.update(f"[bold]optimize[/bold]: {format_progress(args[0])}")
            elif len(args) >= 2:
                status.update(f"[bold]simulate[/bold]: {args[0]}/{args[1]} runs")

        worker = take_early_worker()  # forked by main() before any thread started; None if not
        try:
            result = run_pipeline(cfg, outdir, runs=runs, seed=seed, command=command_line(ctx),
                                  stage_started=stage_started, progress=progress, report_worker=worker)
        finally:
            if worker is not None:
                worker.close()  # a stage before the report failed (a no-op once the report has drawn)
    end = time.perf_counter()
    warn(result["design"].accuracy_warning(cfg.design.rtol))
    print_summary(result["report"].rows, f"dlqg run {config} -> {outdir} ({end - start:.1f} s)")
    stages = list(began)
    seconds = {s: (began[stages[i + 1]] if i + 1 < len(stages) else end) - began[s] for i, s in enumerate(stages)}
    emit(result["paths"], json_, extra={"seconds": seconds | {"run": end - start}})
