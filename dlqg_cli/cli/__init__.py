"""The ``dlqg`` command line: a thin typer layer over the library.

Each subcommand lives in its own module of this package, parses its options
and calls one plain library function; :mod:`._common` maps library exceptions
to exit codes (0 success, 1 numerical failure, 2 bad usage or config, 3 bad
artifact), and :func:`main` gives typer's own usage errors the same one-line
form.
"""

from __future__ import annotations

import errno
import os
import signal
import sys
import traceback
from typing import Annotated, Callable, Optional


def _is_the_program() -> bool:
    """Whether this process is the ``dlqg`` program (its script, or ``python -m dlqg_cli``), not a host."""
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    script = os.path.basename(getattr(main, "__file__", "") or "")
    return getattr(spec, "name", "") == "dlqg_cli.__main__" or os.path.splitext(script)[0] == "dlqg"


if _is_the_program():  # before the heavy imports: a Ctrl-C while they run is exit 130, not a traceback
    from ..interrupt import starting

    starting()

import typer  # noqa: E402

from .. import __version__  # noqa: E402
from ..errors import DlqgError  # noqa: E402
from ._common import state  # noqa: E402
from ._help import CONTEXT_SETTINGS, install  # noqa: E402

install()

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
    context_settings=CONTEXT_SETTINGS,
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
from . import optimize_cmd, linearize_cmd, analyze_cmd, design_cmd, simulate_cmd, export_cmd, report_cmd, run_cmd, sweep_cmd, sweep_merge_cmd, config_cmd  # noqa: E402,F401,I001


def main() -> None:
    """Console-script entry point.

    Runs the app outside typer's standalone mode so that usage errors (an
    unknown option, a value that does not parse) come out as one line on
    stderr, like every other error, with exit code 2.
    """
    _open_standard_streams()
    state.argv = sys.argv[1:]
    # The report's figure process is forked here, before typer parses (its help option alone imports pydantic)
    # and before any thread starts (numba's, rich's spinner): it imports matplotlib meanwhile. Only `report`
    # and `run` (whose last stage is the report) fork; the first word that is not an option names the
    # subcommand (the app's own options take no value).
    if next((a for a in state.argv if not a.startswith("-")), None) in ("report", "run"):
        report_cmd.start_early(state.argv)
    from ..interrupt import handling, pending

    with handling(restore=False):  # SIGINT and SIGTERM from here to the exit (the commands' own use is this one)
        # a signal during start-up (recorded, see interrupt.starting) stops it before any work
        code = _written_out(_run_app) if pending() is None else 0
        # the command is over: a signal from here (or a dropped interrupt delivered again by now) must not
        # turn the exit into a death by signal during the interpreter's shutdown
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, signal.SIG_IGN)
        sig = pending()
        if sig is not None and code != 128 + sig:  # outside a command (start-up, parsing), or swallowed there
            _say("error: interrupted")
            code = 128 + sig
    sys.exit(code)


def _open_standard_streams() -> None:
    """A standard stream closed at start (``>&-``, ``2>&-``) is opened on /dev/null: what dlqg would
    print there is discarded, as the user asked, and no file this process opens gets its number
    (where a library's stray write to fd 1 or 2 would land in an artifact)."""
    for fd in (0, 1, 2):
        try:
            os.fstat(fd)
        except OSError:
            null = os.open(os.devnull, os.O_RDWR)
            if null != fd:
                os.dup2(null, fd)
                os.close(null)
    if sys.stdout is None:
        sys.stdout = open(1, "w", closefd=False)
    if sys.stderr is None:
        sys.stderr = open(2, "w", closefd=False)


def _say(line: str) -> None:
    """One line on stderr, if stderr still takes it."""
    try:
        typer.echo(line, err=True)
    except OSError:
        pass


def _written_out(run: Callable[[], int]) -> int:
    """``run()``'s exit code, with stdout and stderr flushed (see :func:`._common.stream_failure`)."""
    from ._common import is_stream_error, stream_failure

    try:
        try:
            code = run()
        except SystemExit:  # typer's own reaction to a closed pipe (in --help): wrap stdout, exit 1
            if type(sys.stdout).__name__ != "PacifyFlushWrapper":
                raise
            sys.stdout, sys.stderr = (getattr(s, "wrapped", s) for s in (sys.stdout, sys.stderr))
            return stream_failure(BrokenPipeError(errno.EPIPE, os.strerror(errno.EPIPE)), known="stdout")
        sys.stdout.flush()
        sys.stderr.flush()
        return code
    except OSError as exc:
        if not is_stream_error(exc):
            raise
        return stream_failure(exc)


def _run_app() -> int:
    from ..interrupt import pending

    try:
        code = app(prog_name="dlqg", standalone_mode=False)
    except typer.Abort:
        typer.echo("error: aborted", err=True)
        code = 130
    except KeyboardInterrupt:  # outside a command: while typer parsed the command line
        typer.echo("error: interrupted", err=True)
        code = 128 + int(pending() or signal.SIGINT)
    except DlqgError as exc:  # only with --debug: the command layer re-raised it for the traceback
        traceback.print_exc()
        code = exc.exit_code
    except typer.TyperException as exc:  # typer's usage errors: BadParameter, NoSuchOption, ...
        message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
        if type(exc).__name__ == "NoArgsIsHelpError":  # plain `dlqg`: the help, not an error
            typer.echo(message)
            return 0
        where = getattr(getattr(exc, "ctx", None), "command_path", "dlqg")
        typer.echo(f"error: {' '.join(message.split())} (see `{where} --help`)", err=True)
        code = getattr(exc, "exit_code", 2)
    return code if isinstance(code, int) else 0
