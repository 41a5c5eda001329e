"""What each stage's artifact holds: the one place readers validate datasets and attributes.

:func:`validate` is called by :func:`~dlqg_cli.artifacts.read_artifact` on
every artifact it reads. Every dataset and attribute listed for the stage is
checked when present (shape in the model's and the trajectory's dimensions,
dtype, finite, increasing where time runs) and must be present unless marked
optional; anything not listed is allowed, so a newer writer's extra datasets
do not break an older reader. A helper that adds a dataset lists it here.

Shapes are written in these symbols:

``N``  sampling intervals (``t_samples`` has N + 1 entries)
``n``, ``m``, ``p``  states, inputs, outputs (root attributes)
``s``  RK4 steps per interval (attribute ``substeps``); ``K = N s + 1`` nodes,
       ``G = 2 j + 1`` grid points per interval (nodes and midpoints of the
       Jacobian grid, ``j`` = attribute ``jacobian_substeps``, else s)
``J``  rows of the Jacobian grid: ``N``, or ``2 N`` sub-intervals of the switching grid for a
       computation delay (attribute ``delay`` > 0)
``R``  Monte-Carlo runs (attribute ``runs``); ``S`` the stored runs (any, <= R)
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from .errors import ArtifactError
from .stages import design as _design
from .stages import linearization as _linearization
from .stages import simulation as _simulation
from .stages import trajectory as _trajectory
from .stages.base import Data

__all__ = ["DATASETS", "ATTRIBUTES", "validate", "check_finite_output", "Data", "Attr"]


@dataclass(frozen=True)
class Attr:
    """A root attribute: ``kind`` is int, float, bool, str, names:D (list of D strings), floats[:D], json."""

    kind: str
    optional: bool = False
    finite: bool = True
    minimum: float | None = None


_NAMES = {f"{what}_{kind}": Attr(f"names:{d}") for what, d in (("state", "n"), ("input", "m"), ("output", "p"))
          for kind in ("names", "units")}

#: Each stage's datasets: the tables of the stage results (:mod:`dlqg_cli.stages`), with shapes,
#: units and descriptions.
DATASETS: dict[str, dict[str, Data]] = {
    "optimize": _trajectory.DATASETS, "linearize": _linearization.DATASETS, "design": _design.DATASETS,
    "simulate": _simulation.DATASETS,
}

_COMMON = {
    "schema_version": Attr("int"), "dlqg_version": Attr("str"), "created": Attr("str"),
    "config_toml": Attr("toml"), "command": Attr("str"), "input_paths": Attr("names:*"),
    "config_overrides": Attr("json", optional=True),  # the config keys given by --set, a list
    "model_files": Attr("json", optional=True),  # the sha256 of the model's files (a URDF), by config key
    "input_stages": Attr("names:*"), "input_sha256": Attr("names:*"),
    "n": Attr("int", minimum=1), "m": Attr("int", minimum=1), "p": Attr("int", minimum=1),
    "substeps": Attr("int", minimum=1), **_NAMES,
}

ATTRIBUTES: dict[str, dict[str, Attr]] = {
    "optimize": {
        **_COMMON, "objective": Attr("str"), "final_time": Attr("float", minimum=0.0),
        "sample_time": Attr("float", minimum=0.0), "segments": Attr("int", minimum=1), "converged": Attr("bool"),
        "iterations": Attr("int", minimum=0), "max_terminal_error": Attr("float"),
        "solve_seconds": Attr("float"), "objective_value": Attr("float"), "control_energy": Attr("float"),
        "bound_fraction": Attr("float"), "message": Attr("str"), "starts": Attr("json"),
    },
    "linearize": {**_COMMON, "sample_times_equidistant": Attr("bool"),
                  # the Jacobian grid may be finer than the trajectory's (linearize.substeps): G = 2 j + 1
                  "jacobian_substeps": Attr("int", optional=True, minimum=1),
                  "nominal_change": Attr("float", optional=True, minimum=0.0),
                  "delay": Attr("float", optional=True, minimum=0.0)},
    "design": {**_COMMON, "method": Attr("str"), "expected_cost": Attr("float", minimum=0.0),
               "estimator": Attr("str", optional=True), "delay": Attr("float", optional=True, minimum=0.0),
               "expected_cost_closed": Attr("float", optional=True, finite=False),
               # how far the numbers can be trusted (error estimates may be inf)
               "jacobian_substeps": Attr("int", optional=True, minimum=1),
               "rtol": Attr("float", optional=True, minimum=0.0),
               "exact_intervals": Attr("int", optional=True, minimum=0),
               "integral_error_max": Attr("float", optional=True, finite=False),
               "L_uncertainty": Attr("float", optional=True, finite=False),
               "H_uncertainty": Attr("float", optional=True, finite=False),
               "expected_cost_uncertainty": Attr("float", optional=True, finite=False),
               "accuracy_warning": Attr("str", optional=True),
               "analysis_window": Attr("int", optional=True, minimum=1),
               "analysis_rtol": Attr("float", optional=True, minimum=0.0),
               "analysis_warnings": Attr("names:*", optional=True),
               # the moment propagation with zero gains: what simulate --open-loop is compared with
               "expected_cost_open_loop": Attr("float", optional=True, minimum=0.0)},
    "simulate": {
        **_COMMON, "method": Attr("str", optional=True), "runs": Attr("int", minimum=1),
        "seed": Attr("int", minimum=0), "open_loop": Attr("bool"), "noise_substeps": Attr("int", minimum=1),
        "estimator": Attr("str", optional=True), "delay": Attr("float", optional=True, minimum=0.0),
        "mean_cost": Attr("float"), "cost_standard_error": Attr("float", finite=False),
        "predicted_cost": Attr("float"), "z_score": Attr("float", finite=False),
        "u_max": Attr("floats:m", optional=True), "u_limit": Attr("floats:m", optional=True),
        "plant_overrides": Attr("json"),
        "Xi_convention": Attr("str", optional=True), "engine": Attr("str", optional=True),
        "noise_differs": Attr("json", optional=True), "plant_differs": Attr("bool", optional=True),
        # simulate --hold-time: the last hold_samples samples (hold_time s from hold_start) run the hold law
        "hold_samples": Attr("int", optional=True, minimum=1), "hold_start": Attr("float", optional=True),
        "hold_time": Attr("float", optional=True, minimum=0.0), "hold_time_units": Attr("str", optional=True),
        "diverged_runs": Attr("int", optional=True, minimum=0),
    },
}


def _fail(path: Any, what: str) -> ArtifactError:
    return ArtifactError(path, what)


def _check_attr(path: Any, name: str, value: Any, spec: Attr, dims: Mapping[str, int]) -> None:
    kind = spec.kind
    bad = lambda expected: _fail(path, f"attribute '{name}' is {_show(value)}, expected {expected}")  # noqa: E731
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise bad("an integer")
        if spec.minimum is not None and value < spec.minimum:
            raise bad(f"an integer >= {spec.minimum:g}")
    elif kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise bad("a number")
        if math.isnan(value) and not spec.finite:
            return
        if spec.finite and not math.isfinite(value):
            raise bad("a finite number")
        if spec.minimum is not None and value < spec.minimum:
            raise bad(f"a number >= {spec.minimum:g}")
    elif kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise bad("true or false")
    elif kind == "str":
        if not isinstance(value, str):
            raise bad("a string")
    elif kind.startswith("names:"):
        want = kind.split(":", 1)[1]
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise bad("a list of strings")
        if want != "*" and len(value) != dims[want]:
            raise bad(f"{dims[want]} strings ({want}={dims[want]} from attribute '{want}')")
    elif kind.split(":", 1)[0] == "floats":
        arr = np.asarray(value) if not isinstance(value, str) else None
        if arr is None or arr.dtype.kind not in "iuf" or arr.ndim != 1 or not np.isfinite(arr).all():
            raise bad("a list of finite numbers")
        want = kind.split(":", 1)[1] if ":" in kind else "*"
        if want != "*" and arr.size != dims[want]:
            raise bad(f"{dims[want]} numbers ({want}={dims[want]} from attribute '{want}')")
    elif kind == "toml":
        import tomllib

        if not isinstance(value, str):
            raise bad("the config as TOML text")
        try:
            tomllib.loads(value)
        except (tomllib.TOMLDecodeError, ValueError) as exc:
            raise _fail(path, f"attribute '{name}' is not valid TOML ({exc})") from None
    elif kind == "json":
        if not isinstance(value, (list, dict)):
            raise bad("a JSON list or table")


def _show(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape} and dtype {value.dtype}"
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _shape_text(shape: tuple[int, ...]) -> str:
    return "(" + ", ".join(map(str, shape)) + ")"


def _resolve(symbols: tuple[str, ...], dims: dict[str, int]) -> tuple[int, ...] | None:
    """The shape ``("N+1", "n")`` in numbers, or None while a symbol is unknown."""
    out = []
    for sym in symbols:
        name, _, offset = sym.partition("+")
        if name not in dims:
            return None
        out.append(dims[name] + int(offset or 0))
    return tuple(out)


# where each dimension symbol was read, so a shape error names both datasets
_ORIGIN = {"n": " from attribute 'n'", "m": " from attribute 'm'", "p": " from attribute 'p'",
           "N": " from 't_samples'", "s": " from attribute 'substeps'", "K": " from 't_samples' and 'substeps'",
           "G": " from attribute 'substeps'", "R": " from attributes 'runs' and 'diverged_runs'",
           "D": " from attribute 'diverged_runs'"}


def _check_data(path: Any, name: str, arr: np.ndarray, spec: Data, dims: dict[str, int],
                origin: dict[str, str]) -> None:
    if not isinstance(arr, np.ndarray) or arr.dtype.kind != ("i" if spec.integer else "f"):
        dtype = getattr(arr, "dtype", type(arr).__name__)
        expected = "integers" if spec.integer else "floating point"
        raise _fail(path, f"dataset '{name}' has dtype {dtype}, expected {expected}")
    want = _resolve(spec.shape, dims)
    if want is None:  # a free symbol (S, the stored runs): bind it from this dataset
        free = [i for i, sym in enumerate(spec.shape) if sym.isidentifier() and sym not in dims]
        if arr.ndim == len(spec.shape):
            for i in free:
                dims[spec.shape[i]] = arr.shape[i]
                origin.setdefault(spec.shape[i], f" from '{name}'")
        want = _resolve(spec.shape, dims) or ()
    if arr.shape != want:
        where = ", ".join(f"{k}={v}{origin.get(k, '')}" for k, v in dims.items() if any(k in sym for sym in spec.shape))
        raise _fail(path, f"dataset '{name}' has shape {_shape_text(arr.shape)}, expected "
                          f"({', '.join(spec.shape)}) = {_shape_text(want)} ({where})")
    if spec.finite:
        bad = ~np.isfinite(arr)
        if bad.any():
            idx = np.unravel_index(int(np.argmax(bad)), arr.shape)
            raise _fail(path, f"dataset '{name}' has {arr[idx]} at index {list(map(int, idx))}, expected finite numbers")
    if spec.increasing and arr.size > 1:
        flat = arr.ravel()
        step = np.diff(flat)
        if not (step > 0).all():
            i = int(np.argmax(~(step > 0)))
            raise _fail(path, f"dataset '{name}' is not increasing: entry {i + 1} ({flat[i + 1]:g}) follows "
                              f"{flat[i]:g}")


def validate(path: Any, stage: str, attrs: Mapping[str, Any], data: Mapping[str, np.ndarray],
             units: Mapping[str, list[str]] | None = None) -> None:
    """Check an artifact's attributes and datasets against the stage's schema.

    ``units`` are the datasets' ``units`` attributes (any dataset's, listed or
    not): each must hold one unit for every entry or one per column (entry
    of the last axis).

    Raises
    ------
    ArtifactError
        Naming the file and the dataset or attribute, and what was expected.
    """
    for name, unit in (units or {}).items():
        arr = data.get(name)
        cols = int(arr.shape[-1]) if isinstance(arr, np.ndarray) and arr.ndim else 1
        if not isinstance(unit, list) or not all(isinstance(u, str) for u in unit) or len(unit) not in (1, cols):
            raise _fail(path, f"dataset '{name}' has units {_show(unit)}, expected 1 unit or {cols} "
                              f"(one per column of its last axis)")
    attr_specs = ATTRIBUTES.get(stage, {})
    for key in ("n", "m", "p", "substeps", "runs", "diverged_runs"):  # the dimensions first: shapes need them
        if key in attr_specs and key in attrs:
            _check_attr(path, key, attrs[key], attr_specs[key], {})
    dims: dict[str, int] = {k: int(attrs[k]) for k in ("n", "m", "p") if k in attrs}
    if "n" in dims and "m" in dims:  # a delayed design's augmented state (dx_k, du_k-1) and cost variable
        dims["a"], dims["w"] = dims["n"] + dims["m"], dims["n"] + 2 * dims["m"]
    if "substeps" in attrs:
        dims["s"] = int(attrs["substeps"])
    if "jacobian_substeps" in attrs and "jacobian_substeps" in attr_specs:
        _check_attr(path, "jacobian_substeps", attrs["jacobian_substeps"], attr_specs["jacobian_substeps"], {})
        dims["j"] = int(attrs["jacobian_substeps"])
    if "runs" in attrs and stage == "simulate":
        # the per-run datasets hold the runs that stayed finite (the diverged are listed in diverged/)
        dims["R"] = int(attrs["runs"]) - int(attrs.get("diverged_runs", 0))
        if "diverged_runs" in attrs:
            dims["D"] = int(attrs["diverged_runs"])
    for name, spec in attr_specs.items():
        if name not in attrs:
            if spec.optional:
                continue
            raise _fail(path, f"missing attribute '{name}'")
        _check_attr(path, name, attrs[name], spec, dims)
    specs = DATASETS.get(stage, {})
    origin = dict(_ORIGIN)
    t = data.get("t_samples")
    if "t_samples" in specs:
        if t is None:
            raise _fail(path, "missing dataset 't_samples'")
        if not isinstance(t, np.ndarray) or t.ndim != 1 or t.size < 2:
            raise _fail(path, f"dataset 't_samples' has shape {_shape_text(np.shape(t))}, expected (N+1,) with N >= 1")
        dims["N"] = t.size - 1
        delayed = isinstance(attrs.get("delay"), (int, float)) and attrs.get("delay", 0) > 0
        dims["J"] = 2 * dims["N"] if delayed else dims["N"]
        origin["J"] = " from 't_samples' and attribute 'delay'"
        if "s" in dims:
            dims["K"], dims["G"] = dims["N"] * dims["s"] + 1, 2 * dims.get("j", dims["s"]) + 1
            origin["G"] = (" from attribute 'jacobian_substeps'" if "j" in dims else
                           " from attribute 'substeps', there being no 'jacobian_substeps'")
    for name, spec in specs.items():
        if name not in data:
            if spec.optional:
                continue
            raise _fail(path, f"missing dataset '{name}'")
        _check_data(path, name, data[name], spec, dims, origin)
    if "S" in dims and "R" in dims and dims["S"] > dims["R"]:
        raise _fail(path, f"stores {dims['S']} runs of {dims['R']}")
    if stage == "optimize" and "segments" in attrs and attrs["segments"] != dims.get("N"):
        raise _fail(path, f"attribute 'segments' is {attrs['segments']}, but t_samples has N={dims.get('N')} "
                          "intervals")


def check_finite_output(stage: str, data: Mapping[str, Any], attrs: Mapping[str, Any]) -> None:
    """Refuse to write NaN or inf where the stage's schema wants finite numbers.

    A stage whose numbers broke down must fail (exit 1) rather than hand the
    next stage an artifact it will refuse, or worse, use.

    Raises
    ------
    NumericalError
        Naming the stage and the dataset or attribute.
    """
    from .errors import NumericalError

    for name, spec in DATASETS.get(stage, {}).items():
        if not spec.finite or name not in data or data[name] is None:
            continue
        arr = np.asarray(data[name])
        if arr.dtype.kind in "fc" and not np.isfinite(arr).all():
            idx = np.unravel_index(int(np.argmax(~np.isfinite(arr))), arr.shape)
            raise NumericalError(f"{stage} produced {arr[idx]} in '{name}' at index {list(map(int, idx))}: "
                                 "the computation broke down (no artifact written)")
    for name, spec in ATTRIBUTES.get(stage, {}).items():
        value = attrs.get(name)
        if spec.kind == "float" and spec.finite and isinstance(value, (float, np.floating)) and not math.isfinite(value):
            raise NumericalError(f"{stage} produced {name} = {value}: the computation broke down "
                                 "(no artifact written)")


# --------------------------------------------------------------------------- dimensions
#: The dimension each shape symbol names in an artifact (HDF5 dimension scales, so
#: that netCDF readers such as ``xarray.open_dataset(path, engine="h5netcdf")`` see
#: named dimensions with coordinates). A symbol repeated in one shape, as in a square
#: matrix, names its second axis ``<dimension>_col``.
DIMENSIONS = {"N+1": "sample", "N": "interval", "K": "node", "G": "grid_point", "n": "state", "m": "input",
              "p": "output", "R": "run", "S": "stored_run", "P": "point", "M": "method",
              "W": "window", "J": "interval", "a": "augmented", "w": "cost_variable"}

#: Dimensions whose coordinate is one of the stage's own datasets.
COORDINATE_DATASETS = {"window": "analysis/t_start"}

#: Every dataset :func:`dimension_names` may add as a coordinate, and what it holds.
COORDINATES = {
    "sample": "the sampling instants t_0 .. t_N, s",
    "interval": "the start time t_k of each sampling interval [t_k, t_k+1), s",
    "subinterval": "the start time of each part [t_k, t_k + delay), [t_k + delay, t_k+1) of the sampling "
                   "intervals (the Jacobian grid of a computation delay), s",
    "node": "the RK4 integration nodes, s",
    "augmented": "the augmented state of a delayed design: the state deviation, then the input still held",
    "augmented_col": "the augmented state (a matrix's second axis)",
    "cost_variable": "the variables of an interval's cost form: the state deviation, the input still held, "
                     "the new input",
    "cost_variable_col": "the cost form's variables (a matrix's second axis)",
    "grid_point": "index of a point of an interval's Jacobian grid (nodes and midpoints)",
    "state": "state names", "state_col": "state names (a matrix's second axis)",
    "input": "input names", "input_col": "input names (a matrix's second axis)",
    "output": "output names", "output_col": "output names (a matrix's second axis)",
    "run": "Monte-Carlo run index", "stored_run": "index of a run whose signals are stored",
    "method": "design method",
    "window": "start time t_k of each window of the controllability analysis, s",
}

# datasets that are not validated on reading but are written with named dimensions
_OTHER_SHAPES = {
    "design": _design.OTHER_SHAPES,
    "sweep": {"point": ("P",), "segments": ("P",), "final_time": ("P",)},
}


def is_coordinate(name: str) -> bool:
    """Whether a root dataset of this name is a coordinate :func:`dimension_names` makes, not stage data."""
    return name in COORDINATES or re.fullmatch(r"[^/]+_dim\d+", name) is not None


def dimension_names(stage: str, name: str, shape: tuple[int, ...], delayed: bool = False) -> tuple[str, ...]:
    """The dimension of each axis of dataset ``name`` of a ``stage`` artifact.

    From the schema's shape symbols (:data:`DIMENSIONS`); an axis the schema does
    not describe is named ``<dataset>_dim<i>`` (unique, so never inconsistent).
    The sweep's ``(point, method)`` tables and its ``grid/<key>`` columns are named by
    their layout: points first, methods (or a vector value's components) second.
    ``delayed``: the artifact is for a computation delay (attribute ``delay`` > 0), whose
    Jacobian grid has the ``2N`` sub-intervals (symbol ``J``) instead of the intervals.
    """
    spec = DATASETS.get(stage, {}).get(name)
    symbols = spec.shape if spec is not None else _OTHER_SHAPES.get(stage, {}).get(name)
    if symbols is None and stage == "sweep":
        symbols = ("P", "M") if len(shape) == 2 and not name.startswith("grid/") else ("P",)
    symbols = tuple(symbols or ())[: len(shape)]
    out: list[str] = []
    for sym in symbols:
        dim = "subinterval" if delayed and sym == "J" else DIMENSIONS.get(sym, sym)
        out.append(f"{dim}_col" if dim in out else dim)
    base = name.replace("/", "_")
    return (*out, *(f"{base}_dim{i}" for i in range(len(out), len(shape))))
