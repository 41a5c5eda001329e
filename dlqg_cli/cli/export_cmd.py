"""``dlqg export``: the compensator as the controller computer runs it."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from . import app
from ._common import JsonOpt, command, emit
from .console import stderr_console

Format = Enum("Format", {f: f for f in ("c", "mat", "json")}, type=str)  # typer shows and checks the choices
Precision = Enum("Precision", {p: p for p in ("double", "float")}, type=str)


@command(app, "export")
def export_command(
    controller: Annotated[Path, typer.Argument(metavar="CONTROLLER", help="Controller artifact from `dlqg design`.",
                                               show_default=False)],
    fmt: Annotated[Format, typer.Option("--format", help="c: NAME.h + NAME.c (C99); mat: NAME.mat (MATLAB); "
                                                          "json: NAME.json.", show_default=False)],
    output: Annotated[Path, typer.Option("-o", "--output", help="Directory to write into (created if needed).",
                                         show_default=False)],
    name: Annotated[str, typer.Option("--name", help="Prefix of every C name and stem of the files "
                                                     "(a C identifier).")] = "dlqg_controller",
    precision: Annotated[Precision, typer.Option("--precision", help="Type of the C tables, state and API "
                                                                     "(float: for an FPU without double).")]
    = Precision.double,
    json_: JsonOpt = False,
) -> None:
    """Write the compensator for the target: C99, MATLAB .mat or JSON.

    The export computes exactly the inputs `dlqg simulate` applies: per
    sample u_k = u0_k - L_k xhat_k, then after y_k
    xhat_k+1 = F_k xhat_k + H_k (y_k - y0_k), F_k = Phi_k - Gamma_k L_k - H_k C_k
    (with simulation.u_limit: the clipped input feeds the predictor). With
    design.hold = true a stationary law about x_final continues after t_N.
    Stderr: the multiply-adds per sample and the bytes of tables (and, for
    float, the largest input deviation from double on the nominal case).

    \b
    Examples:
      dlqg export controller.h5 --format c -o target/
      dlqg export controller.h5 --format c --precision float --name arm -o target/
      dlqg export controller.h5 --format mat -o matlab/
    """
    from ..export import export_controller

    res = export_controller(controller, fmt.value, output, name=name, precision=precision.value)
    console = stderr_console()
    notes = "".join([", inputs clipped (simulation.u_limit)" if res.saturated else "",
                     ", hold law after t_f" if res.hold else ", ends at t_f (no hold law)"])
    console.print(f"export {fmt.value}: {res.multiply_adds} multiply-adds per sample, "
                  f"{res.table_bytes} bytes of {res.precision} tables{notes}", highlight=False, soft_wrap=True)
    extra = {"multiply_adds": res.multiply_adds, "table_bytes": res.table_bytes}
    if res.float_deviation is not None:
        d = res.float_deviation
        console.print(f"float vs double on the nominal case ({d['samples']} samples): largest input deviation "
                      f"{d['max_abs']:.3g} ({d['max_rel']:.3g} of the largest input)", highlight=False, soft_wrap=True)
        extra["float_deviation"] = d
    keys = ("header", "source") if fmt.value == "c" else (fmt.value,)
    emit(dict(zip(keys, res.paths)), json_, extra)
