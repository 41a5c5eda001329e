"""The ``dlqg`` command line: a thin typer layer over the library.

Each subcommand lives in its own module of this package, parses its options
and calls one plain library function; :mod:`._common` maps exceptions to exit
codes (0 success, 1 numerical failure, 2 bad usage or config, 3 bad artifact).
"""

from __future__ import annotations

import sys
from typing import Annotated, Optional

import typer

from .. import __version__
from ._common import state

app = typer.Typer(
    name="dlqg",
    help=(
        "Digital optimal control of nonlinear uncertain systems.\n\n"
        "optimize -> linearize -> design -> simulate -> report, each stage an HDF5 artifact, "
        "all driven by one TOML config.\n\n"
        "Example:  dlqg config configs/ibm7535_angles.toml --set cost.R0=[0.2,0.2]"
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"dlqg {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        Optional[bool],
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit."),
    ] = None,
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks instead of one-line errors.")] = False,
) -> None:
    state.debug = debug


# Subcommands register themselves on import, in pipeline order (the order of
# `dlqg --help`); their modules import nothing heavy.
from . import optimize_cmd, linearize_cmd, design_cmd, simulate_cmd, report_cmd, run_cmd, sweep_cmd, config_cmd  # noqa: E402,F401,I001


def main() -> None:
    """Console-script entry point."""
    state.argv = sys.argv[1:]
    app()
