"""``dlqg export``: the compensator as the controller computer runs it (C99, MATLAB .mat, JSON).

:func:`export_controller` reads a design artifact, derives the on-line
tables once (:mod:`.tables`) and writes one format; it returns the paths
and the figures the command reports (multiply-adds per sample, table bytes,
the float deviation). Nothing here prints.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..errors import ConfigError

__all__ = ["FORMATS", "PRECISIONS", "ExportResult", "export_controller"]

FORMATS = ("c", "mat", "json")
PRECISIONS = ("double", "float")


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_controller` wrote and measured.

    Attributes
    ----------
    paths : list of Path
    multiply_adds : int
        On-line multiply-adds per sample (input and update).
    table_bytes : int
        Bytes of the C tables in the chosen precision (also given for .mat and JSON: the
        tables a C target would hold).
    float_deviation : dict or None
        ``--precision float`` only: ``max_abs`` and ``max_rel`` deviation of the float
        controller's inputs from the double one on the nominal case
        (:mod:`.precision`), and the number of ``samples`` compared.
    hold : bool
        Whether a hold law continues after ``k = N``.
    saturated : bool
        Whether the inputs are clipped (``simulation.u_limit``).
    """

    paths: list[Path]
    multiply_adds: int
    table_bytes: int
    precision: str
    float_deviation: dict | None = field(default=None)
    hold: bool = False
    saturated: bool = False


def export_controller(controller: str | Path, fmt: str, outdir: str | Path, *, name: str = "dlqg_controller",
                      precision: str = "double") -> ExportResult:
    """Export the compensator of a design artifact.

    Parameters
    ----------
    controller : path
        A ``design`` artifact (``dlqg design``).
    fmt : {"c", "mat", "json"}
        ``c``: ``OUTDIR/NAME.h`` and ``OUTDIR/NAME.c``; ``mat``: ``OUTDIR/NAME.mat``;
        ``json``: ``OUTDIR/NAME.json``.
    outdir : path
        Directory to write into (created if needed).
    name : str
        A C identifier: the prefix of every C name and the files' stem.
    precision : {"double", "float"}
        Of the C tables and state; the .mat and JSON files are always double.

    Returns
    -------
    ExportResult

    Raises
    ------
    ConfigError
        Unknown format or precision, a name that is not a C identifier, an
        output directory that cannot be written (exit 2).
    ArtifactError
        Not a design artifact, or an inconsistent one (exit 3).
    """
    from ..artifacts import atomic_path, check_output, read_artifact
    from .tables import REQUIRED, check_c_name, controller_tables

    if fmt not in FORMATS:
        raise ConfigError(f"unknown format {fmt!r}, expected one of {', '.join(FORMATS)}", key="--format")
    if precision not in PRECISIONS:
        raise ConfigError(f"unknown precision {precision!r}, expected double or float", key="--precision")
    if precision == "float" and fmt != "c":
        raise ConfigError("float applies to --format c only (the .mat and JSON files hold doubles)",
                          key="--precision")
    check_c_name(name)
    outdir = check_output(outdir, [controller], kind="directory")
    art = read_artifact(controller, "design", REQUIRED)
    tables = controller_tables(art)
    deviation = None
    paths: list[Path]
    if fmt == "c":
        from .c99 import c_source

        src = c_source(tables, name, precision)
        h, c = outdir / f"{name}.h", outdir / f"{name}.c"
        # both temporaries are complete before either is renamed: never a new .h with an old .c
        with atomic_path(h) as th, atomic_path(c) as tc:
            th.write_text(src.header)
            tc.write_text(src.source)
        paths = [h, c]
        if precision == "float":
            from .precision import nominal_measurements
            from .reference import float_deviation

            deviation = float_deviation(tables, nominal_measurements(art, tables))
    elif fmt == "mat":
        from .matlab import write_mat

        paths = [write_mat(tables, outdir / f"{name}.mat")]
    else:
        from .json_ import write_json

        paths = [write_json(tables, outdir / f"{name}.json")]
    return ExportResult(paths=paths, multiply_adds=tables.multiply_adds, table_bytes=tables.table_bytes(precision),
                        precision=precision, float_deviation=deviation, hold=tables.hold is not None,
                        saturated=tables.saturated)


# calling this module runs the API's stage function of its name (dlqg_cli._stage_module)
import sys as _sys  # noqa: E402

from .._stage_module import StageModule as _StageModule  # noqa: E402

_sys.modules[__name__].__class__ = _StageModule
