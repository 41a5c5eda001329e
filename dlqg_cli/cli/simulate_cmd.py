"""``dlqg simulate``: Monte-Carlo runs of the nonlinear plant under the compensator."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from . import app
from ._common import ConfigArg, JsonOpt, OutputOpt, RunsOpt, SeedOpt, SetOpt, command, command_line, emit
from .console import COMPILING, progress_bar, stderr_console


@command(app, "simulate")
def simulate_command(
    ctx: typer.Context,
    config: ConfigArg,
    controller: Annotated[Path, typer.Argument(metavar="CONTROLLER", help="Controller artifact from `dlqg design`.",
                                               show_default=False)],
    output: OutputOpt = "simulation.h5",
    runs: RunsOpt = None,
    seed: SeedOpt = None,
    open_loop: Annotated[bool, typer.Option("--open-loop", help="Apply the ideal input only (paper figure 9).")] = False,
    hold_time: Annotated[Optional[float], typer.Option(
        "--hold-time", metavar="SECONDS", help="Also run the design's hold law (design.hold = true) this long "
        "after t_f.", show_default=False)] = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """Monte-Carlo runs of the nonlinear plant with process and measurement noise.

    Each run starts from x(t_0) ~ N(x0_mean, Sigma0), adds white process
    noise of intensity Xi on every RK4 step, samples y_k = g(x(t_k)) +
    theta_k and applies the compensator's input through a zero-order hold.
    The same seed gives bit-identical results. [simulation.plant] makes the
    simulated plant differ from the design model (robustness).

    \b
    Examples:
      dlqg simulate configs/ibm7535_angles.toml controller.h5 --runs 2000 -o simulation.h5
      dlqg simulate configs/ibm7535_angles.toml controller.h5 --open-loop -o open_loop.h5
      dlqg simulate configs/ibm7535_angles.toml controller.h5 --set simulation.plant.m2=23.1 -o heavier.h5
    """
    from ..config import load_config
    from ..pipeline import simulate_file

    cfg = load_config(config, set_ or ())
    slow = None if cfg.simulation.engine == "numpy" else COMPILING
    with progress_bar("simulate", total=runs or cfg.simulation.runs, slow_start=slow) as bar:
        path, res = simulate_file(cfg, controller, output, runs=runs, seed=seed, open_loop=open_loop,
                                  hold_time=hold_time, command=command_line(ctx), progress=bar)
    se = res.cost_standard_error
    spread = " (one run: no standard error)" if math.isnan(se) else f" ± {se:.2g} (standard error)"
    stderr_console().print(f"simulate{' (open loop)' if open_loop else ''}: {res.runs} run{'s' * (res.runs != 1)}, "
                           f"mean cost {res.mean_cost:.6g}{spread}")
    emit({"simulate": path}, json_, {"runs": res.runs, "mean_cost": res.mean_cost,
                                     "cost_standard_error": res.cost_standard_error})
