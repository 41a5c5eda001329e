"""``dlqg linearize``: the perturbation model along a trajectory."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from . import app
from ._common import ConfigArg, JsonOpt, OutputOpt, SetOpt, command, command_line, emit


@command(app, "linearize")
def linearize_command(
    ctx: typer.Context,
    config: ConfigArg,
    trajectory: Annotated[Path, typer.Argument(metavar="TRAJECTORY", help="Trajectory artifact from `dlqg optimize`.",
                                               show_default=False)],
    output: OutputOpt = "linear.h5",
    set_: SetOpt = None,
    json_: JsonOpt = False,
) -> None:
    """A0(t), B0(t) on the design grid and C0 at the samples, along TRAJECTORY (paper eq. 7).

    The Jacobians are the model's exact ones (analytic or complex-step),
    evaluated at every node and RK4 midpoint the design stage integrates on:
    linearize.substeps steps per sample, each interval re-integrated on that
    grid from the trajectory's state at its start (no re-optimisation).

    \b
    Example:
      dlqg linearize configs/ibm7535_angles.toml trajectory.h5 -o linear.h5
    """
    from ..config import load_config
    from ..pipeline import linearize_file

    from ..artifacts import read_artifact

    cfg = load_config(config, set_ or ())
    path = linearize_file(cfg, trajectory, output, command=command_line(ctx))
    art = read_artifact(path, "linearize", ())
    if int(art.attr("jacobian_substeps")) != int(art.attr("substeps")):
        typer.echo(f"linearize: Jacobians on {int(art.attr('jacobian_substeps'))} RK4 steps per sample "
                               f"(the trajectory has {int(art.attr('substeps'))}); re-integrating each interval "
                               f"moved its end state by at most {float(art.attr('nominal_change')):.2e}", err=True)
    emit({"linearize": path}, json_)
