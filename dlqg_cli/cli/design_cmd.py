"""``dlqg design``: the sampled-data LQG compensator."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from ..methods import METHODS
from . import app
from ._common import ConfigArg, JsonOpt, OutputOpt, SetOpt, command, command_line, emit, warn
from .console import stderr_console


Method = Enum("Method", {m: m for m in METHODS}, type=str)  # typer shows and checks the choices


@command(app, "design")
def design_command(
    ctx: typer.Context,
    config: ConfigArg,
    linear: Annotated[Path, typer.Argument(metavar="LINEAR", help="Linearization artifact from `dlqg linearize`.",
                                           show_default=False)],
    output: OutputOpt = "controller.h5",
    method: Annotated[
        Optional[Method],
        typer.Option("--method", help="Regulator design (default: [design] method).", show_default=False),
    ] = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """The digital LQG compensator about the trajectory, and its predicted true cost.

    digital: the regulator that minimises the continuous-time cost (eq. 9)
    by a piecewise-constant input (paper eqs. 22-24) with the one-step-ahead
    Kalman predictor (eqs. 25-27). discrete: the usual discrete LQR that
    weighs the samples only. emulated: Athans' continuous LQR sampled. All
    three are judged by the same true continuous cost of the sampled loop.

    \b
    Examples:
      dlqg design configs/ibm7535_angles.toml linear.h5 -o controller.h5
      dlqg design configs/ibm7535_angles.toml linear.h5 --method discrete -o discrete.h5
    """
    from ..config import load_config
    from ..pipeline import design_file

    cfg = load_config(config, set_ or ())
    path, d = design_file(cfg, linear, output, method=method.value if method else None,
                          command=command_line(ctx))
    timing = "" if d.timing is None else f" ({d.estimator} estimator, delay {d.delay * 1e3:.4g} ms)"
    stderr_console().print(f"design {d.method}{timing}: expected cost {d.expected_cost:.6g}")
    warn(d.accuracy_warning(cfg.design.rtol))
    for line in d.analysis.messages():
        warn(f"design: {line}")
    emit({"design": path}, json_, {"method": d.method, "expected_cost": d.expected_cost})
