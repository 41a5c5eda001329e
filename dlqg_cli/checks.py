"""Validators shared by the config loader and the stages.

The rules of the ``[trajectory]`` keys (``check_*`` at the end) are the config's and
:meth:`~dlqg_cli.optimize.OptimizeProblem.validate`'s: one implementation, one message.

Each returns the checked value as a numpy array and raises
:class:`~dlqg_cli.errors.ConfigError` whose message says the key, what was
expected and what was found.
"""

from __future__ import annotations

import difflib
import math
import numbers
from typing import Any, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError

__all__ = [
    "frozen",
    "unknown_key",
    "as_float",
    "as_int",
    "as_vector",
    "as_matrix",
    "check_symmetric",
    "check_psd",
    "check_pd",
    "check_state_bounds",
    "check_whole_samples",
    "check_grid",
    "check_objective_keys",
    "describe",
]

# Symmetry and definiteness are judged relative to the matrix's size: entries
# typed in a TOML file are exact to ~1e-16 relative, so 1e-12 leaves room for
# values computed elsewhere without accepting a real asymmetry.
_REL_TOL = 1e-12

# TOML integers are 64-bit (tomllib returns bigger ones unchanged).
_INT64_MIN, _INT64_MAX = -(2**63), 2**63 - 1


def frozen(a: Any) -> NDArray:
    """A read-only, C-ordered float64 copy of ``a``: safe to share, never the caller's array frozen."""
    arr = np.array(a, dtype=float, order="C")
    arr.setflags(write=False)
    return arr


def describe(value: Any) -> str:
    """A short description of a TOML value for error messages."""
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, int) and not _INT64_MIN <= value <= _INT64_MAX:
        # TOML integers are 64-bit; tomllib accepts bigger ones, whose repr may
        # even exceed Python's int-to-str limit.
        return f"{'a negative' if value < 0 else 'an'} integer of {value.bit_length()} bits"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, list):
        try:
            shape = np.shape(np.array(value, dtype=float))
            return "array of shape " + "x".join(map(str, shape)) if shape else "array"
        except (ValueError, TypeError, OverflowError):
            return f"array of {len(value)} entries"
    if isinstance(value, dict):
        return "table"
    return type(value).__name__


def unknown_key(key: str, known: Sequence[str], prefix: str = "") -> ConfigError:
    """The error for an unknown key: it names the nearest known key, or lists them all."""
    close = difflib.get_close_matches(key, list(known), n=1, cutoff=0.5)
    hint = f" (did you mean '{close[0]}'?)" if close else f" (known: {', '.join(known)})"
    return ConfigError(f"unknown key '{key}'{hint}", key=f"{prefix}{key}" if prefix else key)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def as_float(
    value: Any, key: str, *, positive: bool = False, nonnegative: bool = False, finite: bool = True
) -> float:
    """A real number; optionally positive, non-negative and finite."""
    if not _is_number(value):
        raise ConfigError(f"expected a number, got {describe(value)}", key=key)
    try:
        x = float(value)
    except OverflowError:  # an integer beyond the float range
        raise ConfigError(f"must be finite, got {describe(value)}", key=key) from None
    if math.isnan(x) or (finite and math.isinf(x)):
        raise ConfigError(f"must be finite, got {x}", key=key)
    if positive and not x > 0:
        raise ConfigError(f"must be positive, got {value!r}", key=key)
    if nonnegative and not x >= 0:
        raise ConfigError(f"must be non-negative, got {value!r}", key=key)
    return x


def as_int(value: Any, key: str, *, minimum: int | None = None) -> int:
    """An integer (a float with an integer value is not accepted: it hides typos)."""
    if not isinstance(value, numbers.Integral) or isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"expected an integer, got {describe(value)}", key=key)
    if not _INT64_MIN <= value <= _INT64_MAX:
        raise ConfigError(f"must be a 64-bit integer, got {describe(value)}", key=key)
    if minimum is not None and value < minimum:
        raise ConfigError(f"must be at least {minimum}, got {value}", key=key)
    return int(value)


def _numeric_array(value: Any, key: str, what: str) -> NDArray:
    if not isinstance(value, list) or _contains_non_number(value):
        raise ConfigError(f"expected {what}, got {describe(value)}", key=key)
    try:
        return np.array(value, dtype=float)
    except (ValueError, TypeError, OverflowError):  # ragged nesting, an integer beyond the float range
        raise ConfigError(f"expected {what}, got {describe(value)}", key=key) from None


def _contains_non_number(value: Any) -> bool:
    if isinstance(value, list):
        return any(_contains_non_number(v) for v in value)
    return not _is_number(value)


def as_vector(
    value: Any, key: str, length: int, *, allow_inf: bool = False, positive: bool = False
) -> NDArray:
    """A flat array of ``length`` numbers (``inf`` allowed where bounds may be absent)."""
    what = f"an array of {length} numbers"
    if not isinstance(value, list):
        raise ConfigError(f"expected {what}, got {describe(value)}", key=key)
    arr = _numeric_array(value, key, what)
    if arr.ndim != 1 or arr.size != length:
        raise ConfigError(f"expected {what}, got {describe(value)}", key=key)
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        raise ConfigError(f"entry {int(np.argmax(bad))} must be finite, got {arr[bad][0]}", key=key)
    if positive and not (arr > 0).all():
        i = int(np.argmax(~(arr > 0)))
        raise ConfigError(f"every entry must be positive, entry {i} is {value[i]!r}", key=key)
    arr.setflags(write=False)
    return arr


def as_matrix(value: Any, key: str, rows: int, cols: int | None = None) -> NDArray:
    """A matrix from nested arrays, or from a flat array of its diagonal (square only)."""
    cols = rows if cols is None else cols
    square = rows == cols
    what = f"a {rows}x{cols} matrix (nested arrays)" + (
        f" or a flat array of {rows} numbers (its diagonal)" if square else ""
    )
    if not isinstance(value, list):
        raise ConfigError(f"expected {what}, got {describe(value)}", key=key)
    arr = _numeric_array(value, key, what)
    if arr.ndim == 1 and square and arr.size == rows and not any(isinstance(v, list) for v in value):
        arr = np.diag(arr)
    if arr.shape != (rows, cols):
        raise ConfigError(f"expected {what}, got {describe(value)}", key=key)
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = np.unravel_index(int(np.argmax(bad)), arr.shape)
        raise ConfigError(f"every entry must be finite, entry [{i}, {j}] is {arr[i, j]}", key=key)
    arr.setflags(write=False)
    return arr


def check_symmetric(M: NDArray, key: str) -> NDArray:
    """Raise unless ``M`` is symmetric to relative round-off."""
    scale = max(1.0, float(np.abs(M).max(initial=0.0)))
    with np.errstate(over="ignore"):  # entries near the float limit: inf is still "asymmetric"
        asym = np.abs(M - M.T)
    if asym.max(initial=0.0) > _REL_TOL * scale:
        i, j = np.unravel_index(int(np.argmax(asym)), M.shape)
        raise ConfigError(
            f"must be symmetric, but entry [{i}, {j}] is {M[i, j]:g} and [{j}, {i}] is {M[j, i]:g}",
            key=key,
        )
    return M


def _smallest_eigenvalue(M: NDArray) -> tuple[float, float]:
    eig = np.linalg.eigvalsh(0.5 * M + 0.5 * M.T)  # not 0.5 (M + M.T): that overflows near 1.8e308
    return float(eig[0]), max(1.0, float(np.abs(eig).max(initial=0.0)))


def check_psd(M: NDArray, key: str) -> NDArray:
    """Raise unless ``M`` is symmetric positive semi-definite."""
    check_symmetric(M, key)
    lam, scale = _smallest_eigenvalue(M)
    if lam < -_REL_TOL * scale:
        raise ConfigError(
            f"must be positive semi-definite (smallest eigenvalue {lam:.3g})", key=key
        )
    return M


def check_pd(M: NDArray, key: str) -> NDArray:
    """Raise unless ``M`` is symmetric positive definite."""
    check_symmetric(M, key)
    lam, scale = _smallest_eigenvalue(M)
    if lam <= _REL_TOL * scale:
        floor = _REL_TOL * scale
        why = "" if lam <= 0 else f", not above {floor:.3g} (1e-12 times the larger of 1 and the largest)"
        raise ConfigError(f"must be positive definite (smallest eigenvalue {lam:.3g}{why})", key=key)
    return M


def _key(section: str, name: str) -> str:
    """``section.name``, or ``name`` alone without a section."""
    return f"{section}.{name}" if section else name


def check_state_bounds(x_initial: NDArray, x_final: NDArray | None, x_min: NDArray | None,
                       x_max: NDArray | None, section: str = "trajectory") -> None:
    """The state bounds: ordered, not NaN, and holding ``x_initial`` and ``x_final`` (``lo == hi`` pins a state)."""
    n = len(x_initial)
    lo = np.full(n, -np.inf) if x_min is None else np.asarray(x_min, dtype=float)
    hi = np.full(n, np.inf) if x_max is None else np.asarray(x_max, dtype=float)
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
        raise ConfigError("state bounds must not be NaN", key=_key(section, "x_min"))
    if (lo > hi).any():
        i = int(np.argmax(lo > hi))
        raise ConfigError(f"entry {i} ({lo[i]}) is above x_max ({hi[i]})", key=_key(section, "x_min"))
    for name, x, why in (("x_initial", x_initial, ""), ("x_final", x_final, ": the target can never be reached")):
        out = np.zeros(n, dtype=bool) if x is None else (x < lo) | (x > hi)
        if out.any():
            i = int(np.argmax(out))
            raise ConfigError(f"entry {i} ({x[i]}) violates the state bounds x_min/x_max ([{lo[i]}, {hi[i]}]){why}",
                              key=_key(section, name))


def check_whole_samples(final_time: float, sample_time: float, section: str = "trajectory") -> None:
    """``final_time`` must be a whole number (at least one) of ``sample_time``."""
    ratio = final_time / sample_time
    if not np.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
        raise ConfigError(f"final_time {final_time} is not a whole number of sample times {sample_time} "
                          f"(ratio {ratio:.6g})", key=_key(section, "sample_time"))


def check_grid(grid: NDArray, key: str, fractions: bool) -> None:
    """Sampling instants from 0, strictly increasing (and, as ``fractions`` of t_f, ending at 1)."""
    steps = np.diff(grid)
    if not (steps > 0).all():
        i = int(np.argmax(~(steps > 0)))
        raise ConfigError(f"expected strictly increasing instants, entry {i + 1} ({grid[i + 1]!r}) is not above "
                          f"entry {i} ({grid[i]!r})", key=key)
    if grid[0] != 0.0:
        raise ConfigError(f"expected the first instant to be t_0 = 0, got {grid[0]!r}", key=key)
    if fractions and grid[-1] != 1.0:
        raise ConfigError(f"expected the last fraction to be 1 (t_f itself), got {grid[-1]!r}", key=key)


def check_objective_keys(t: Mapping[str, Any], section: str = "trajectory") -> None:
    """The rules of the keys that depend on ``t["objective"]`` ('time', 'quadratic' or 'hold'): which
    it needs and which it must not get, a final time of whole sample times, then the state bounds."""

    def bad(k: str, msg: str) -> ConfigError:
        return ConfigError(msg, key=_key(section, k))

    objective, weights = t["objective"], ("Qx", "Ru", "Fx", "x_ref", "u_ref")
    if objective == "hold":
        for k in ("segments", "sample_time"):
            if t[k] is None:
                raise bad(k, "missing (objective = 'hold' holds x_initial over segments samples of sample_time)")
        for k in ("x_final", "final_time") + weights:
            if t[k] is not None:
                raise bad(k, "not used by objective = 'hold' (the nominal is the plant at rest at x_initial)")
        if t["terminal_constraint"]:
            raise bad("terminal_constraint", "not used by objective = 'hold'")
    else:
        # a quadratic horizon of segments samples of sample_time: t_f = segments * sample_time
        spans = objective == "quadratic" and t["final_time"] is None and t["segments"] is not None \
            and t["sample_time"] is not None
        if objective == "time" and t["x_final"] is None:
            raise bad("x_final", "missing (required by objective = 'time')")
        if objective == "quadratic" and t["final_time"] is None and not spans:
            raise bad("final_time", "missing (required by objective = 'quadratic', unless segments and "
                                    "sample_time are both given)")
        if not spans and (t["segments"] is None) == (t["sample_time"] is None):
            both = " (to give sample_time instead, add --set trajectory.segments=none)" if objective == "time" else ""
            raise bad("segments", f"objective = {objective!r} needs exactly one of segments or sample_time, "
                      + (f"both are set{both}" if t["segments"] is not None else "neither is set"))
        if objective == "time":
            if t["final_time"] is not None:
                raise bad("final_time", "not used by objective = 'time' (the final time is optimised)")
            for k in weights:
                if t[k] is not None:
                    raise bad(k, "only used by objective = 'quadratic'")
        else:
            if t["terminal_constraint"] and t["x_final"] is None:
                raise bad("x_final", "missing (required by terminal_constraint = true)")
            if not spans and t["sample_time"] is not None:
                check_whole_samples(t["final_time"], t["sample_time"], section)
    check_state_bounds(t["x_initial"], t["x_final"], t["x_min"], t["x_max"], section)
