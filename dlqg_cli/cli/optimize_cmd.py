"""``dlqg optimize``: the ideal piecewise-constant input-state response."""

from __future__ import annotations


import typer

from . import app
from ._common import ConfigArg, JsonOpt, OutputOpt, SetOpt, command, command_line, emit, format_progress
from .console import print_table, stage_status, stderr_console


@command(app, "optimize")
def optimize_command(
    ctx: typer.Context,
    config: ConfigArg,
    output: OutputOpt = "trajectory.h5",
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """The optimal piecewise-constant input on the sampling grid and the state it produces.

    [trajectory] objective = "time" with segments = N minimises t_f (the
    sample time t_f/N is an output); with sample_time = T it finds the least
    N reaching x_final and, on it, the least control energy; "quadratic"
    minimises a quadratic cost over a fixed final_time. Aperiodic instants:
    sample_fractions = [0, ..., 1] (time-optimal, t_k = f_k t_f) or
    sample_instants = [0, ..., t_N] (quadratic). Several starts are
    tried and the best is kept (the table on stderr shows them).

    \b
    Examples:
      dlqg optimize configs/ibm7535_angles.toml -o trajectory.h5
      traj=$(dlqg optimize configs/ibm7535_angles.toml --set trajectory.segments=40 -o t40.h5)
      dlqg optimize configs/ibm7535_angles.toml --set trajectory.segments=none --set trajectory.sample_time=0.05 -o t50ms.h5
      dlqg optimize configs/ibm7535_aperiodic.toml -o aperiodic.h5
    """
    from ..config import load_config
    from ..pipeline import optimize_file

    cfg = load_config(config, set_ or ())
    console = stderr_console()
    with stage_status("optimize") as status:
        def progress(info: dict) -> None:
            status.update("optimizing: " + format_progress(info))

        path, res = optimize_file(cfg, output, command=command_line(ctx), progress=progress)
    _print_summary(console, res)
    emit({"optimize": path}, json_, {"final_time": res.final_time, "sample_time": res.sample_time,
                                     "segments": res.segments, "iterations": res.iterations})


def _print_summary(console, res) -> None:
    from rich.table import Table

    if not res.starts:  # no search ran (objective = "hold"): there is nothing to tabulate
        console.print(f"optimize: {res.message}")
        console.print(f"t_f = {res.final_time:.7g} s, T = {res.sample_time * 1e3:.4g} ms, N = {res.segments}, "
                      f"{res.iterations} iterations, {res.solve_seconds:.3g} s")
        return
    table = Table(title=f"optimize: {res.message}", title_justify="left")
    for col in ("start", "N", "t_f [s]", "objective", "converged", "iterations", "terminal error"):
        table.add_column(col, justify="right" if col != "start" else "left")
    for r in res.starts:
        table.add_row(r.kind, str(r.segments), f"{r.t_f:.7g}", f"{r.objective:.7g}", "yes" if r.converged else "no",
                      str(r.iterations), f"{r.terminal_error:.1e}")
    print_table(table, console)
    import numpy as np

    T = np.diff(res.t_samples)
    pace = (f"T = {res.sample_time * 1e3:.4g} ms" if np.ptp(T) <= 1e-9 * T[0] else
            f"T = {T.min() * 1e3:.4g} .. {T.max() * 1e3:.4g} ms (aperiodic)")
    console.print(f"t_f = {res.final_time:.7g} s, {pace}, N = {res.segments}, "
                  f"{res.iterations} iterations, {res.solve_seconds:.3g} s")
