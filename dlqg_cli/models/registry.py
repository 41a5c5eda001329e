"""Turn a ``[model]`` table into a model object: built-ins by name, user models by import path."""

from __future__ import annotations

import difflib
import importlib
import sys
from dataclasses import fields
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..checks import as_float, as_matrix, as_vector, describe, unknown_key
from ..errors import ConfigError
from .base import Model, check_model
from .guard import GuardedModel, check_user_model, is_models_own
from .lti import LTI
from .two_link import TwoLink, TwoLinkParams

__all__ = ["BUILTIN_KINDS", "model_parameters", "resolve_model_params", "build_model"]

BUILTIN_KINDS = ("two_link", "lti", "urdf")


def model_parameters(kind: str) -> tuple[str, ...] | None:
    """Names of the parameters a model kind accepts (``None``: any, for user models)."""
    if kind == "two_link":
        return TwoLinkParams.names()
    if kind == "lti":
        return ("A", "B", "C", *LTI_LABELS)
    if kind == "urdf":  # a robot from its URDF (models/urdf.py; imports Pinocchio only when built)
        from .urdf import PARAMETERS

        return PARAMETERS
    return None


def resolve_model_params(kind: str, raw: Mapping[str, Any], prefix: str = "model") -> dict[str, Any]:
    """Validate the parameters of a built-in model and fill in its defaults.

    Returns plain TOML-writable values (floats, lists); user-model parameters
    are passed through for the factory to judge.
    """
    known = model_parameters(kind)
    if known is None:
        return dict(raw)
    for key in raw:
        if key not in known:
            raise unknown_key(key, sorted(known), f"{prefix}.")
    if kind == "urdf":
        from .urdf import resolve_params

        return resolve_params(raw, prefix)
    if kind == "two_link":
        out: dict[str, Any] = {}
        defaults = TwoLinkParams()
        for f in fields(TwoLinkParams):
            if not f.init:
                continue
            value = raw.get(f.name, getattr(defaults, f.name))
            key = f"{prefix}.{f.name}"
            if isinstance(getattr(defaults, f.name), tuple):
                out[f.name] = as_vector(list(value) if isinstance(value, tuple) else value, key, 2).tolist()
                if any(v < 0 for v in out[f.name]):
                    raise ConfigError(f"entries must be non-negative, got {out[f.name]}", key=key)
            elif f.name in ("m1_lc1", "gravity"):
                out[f.name] = as_float(value, key, nonnegative=f.name == "m1_lc1")
            else:
                out[f.name] = as_float(value, key, positive=True)
        return out
    # lti
    for key in ("A", "B"):
        if key not in raw:
            raise ConfigError("missing (the lti model needs A and B)", key=f"{prefix}.{key}")
    A_raw = raw["A"]
    if not isinstance(A_raw, list) or not A_raw:
        raise ConfigError(f"expected a square matrix (nested arrays), got {describe(A_raw)}", key=f"{prefix}.A")
    n = len(A_raw)
    A = as_matrix(A_raw, f"{prefix}.A", n)
    B_raw = raw["B"]
    if not isinstance(B_raw, list) or len(B_raw) != n or not all(isinstance(r, list) and r for r in B_raw):
        raise ConfigError(f"expected a {n}xm matrix (nested arrays), got {describe(B_raw)}", key=f"{prefix}.B")
    B = as_matrix(B_raw, f"{prefix}.B", n, len(B_raw[0]))
    out = {"A": A.tolist(), "B": B.tolist()}
    if "C" in raw:
        C_raw = raw["C"]
        if not isinstance(C_raw, list) or not C_raw or not all(isinstance(r, list) for r in C_raw):
            raise ConfigError(f"expected a px{n} matrix (nested arrays), got {describe(C_raw)}", key=f"{prefix}.C")
        out["C"] = as_matrix(C_raw, f"{prefix}.C", len(C_raw), n).tolist()
    dims = {"state": n, "input": len(out["B"][0]), "output": len(out["C"]) if "C" in out else n}
    for key in LTI_LABELS:
        if key in raw:
            out[key] = _labels(raw[key], f"{prefix}.{key}", dims[key.split("_")[0]], unique=key.endswith("names"))
    return out


#: Optional names and units of an LTI plant's states, inputs and outputs.
LTI_LABELS = ("state_names", "input_names", "output_names", "state_units", "input_units", "output_units")


def _labels(value: Any, key: str, length: int, unique: bool) -> list[str]:
    what = f"an array of {length} strings"
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"expected {what}, got {describe(value)}", key=key)
    if len(value) != length:
        raise ConfigError(f"expected {what}, got {len(value)}", key=key)
    if unique:
        dup = [v for i, v in enumerate(value) if v in value[:i]]
        if dup or any(not v for v in value):
            raise ConfigError(f"names must be distinct and non-empty, got {value}", key=key)
    return list(value)


def _load_factory(kind: str, search_dir: Path | None):
    module_name, sep, attr = kind.partition(":")
    if not sep or not module_name or not attr:
        close = difflib.get_close_matches(kind, BUILTIN_KINDS, n=1, cutoff=0.5)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(
            f"unknown model kind {kind!r}: expected one of {', '.join(BUILTIN_KINDS)} "
            f"or 'package.module:factory'{hint}",
            key="model.kind",
        )
    added = search_dir is not None and str(search_dir) not in sys.path
    if added:
        sys.path.insert(0, str(search_dir))
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ConfigError(f"cannot import module {module_name!r} for {kind!r}: {exc}", key="model.kind") from None
    except BaseException as exc:  # noqa: BLE001 - the module's own code failed (SyntaxError, sys.exit, ...)
        if not is_models_own(exc):
            raise
        raise ConfigError(
            f"cannot import module {module_name!r} for {kind!r}: {type(exc).__name__}: {exc}", key="model.kind"
        ) from exc
    finally:
        if added:
            sys.path.remove(str(search_dir))
    try:
        return getattr(module, attr)
    except AttributeError:
        raise ConfigError(f"module {module_name!r} has no attribute {attr!r}", key="model.kind") from None


def build_model(kind: str, params: Mapping[str, Any], search_dir: Path | None = None) -> Model:
    """Construct the model of ``kind`` from resolved ``params``.

    Parameters
    ----------
    kind : str
        ``"two_link"``, ``"lti"``, ``"urdf"`` or ``"package.module:factory"``;
        a user module is looked up on ``sys.path`` and then in ``search_dir``
        (the directory of the config file), as is a URDF file.
    params : mapping
        Output of :func:`resolve_model_params`.
    """
    if kind == "two_link":
        p = dict(params)
        p["coulomb"], p["viscous"] = tuple(p["coulomb"]), tuple(p["viscous"])
        return TwoLink(TwoLinkParams(**p))
    if kind == "lti":
        return LTI(np.array(params["A"]), np.array(params["B"]), None if "C" not in params else np.array(params["C"]),
                   **{k: params[k] for k in LTI_LABELS if k in params})
    if kind == "urdf":
        from .urdf import build

        return build(params, search_dir)
    factory = _load_factory(kind, search_dir)
    try:
        model = factory(**params)
    except TypeError as exc:
        raise ConfigError(f"factory {kind!r} rejected its parameters: {exc}", key="model") from None
    except (ValueError, ArithmeticError) as exc:
        raise ConfigError(f"factory {kind!r} failed: {exc}", key="model") from None
    except BaseException as exc:  # noqa: BLE001 - user code: any failure is the config's model, in one line
        if not is_models_own(exc):
            raise
        raise ConfigError(f"factory {kind!r} failed: {type(exc).__name__}: {exc}", key="model") from exc
    try:
        check_model(model, kind, evaluate=False)
        check_user_model(model, kind, before_jacobians=lambda: check_model(model, kind))
        return GuardedModel(model, kind)  # type: ignore[return-value]
    except ConfigError:
        raise
    except TypeError as exc:
        # check_model's own messages name the kind; a TypeError from the model's code does not
        message = str(exc) if str(exc).startswith(kind) else f"{kind} does not meet the model protocol: {exc}"
        raise ConfigError(message, key="model.kind") from None
    except BaseException as exc:  # noqa: BLE001 - f, g or a Jacobian raised when evaluated at x = 0, u = 0
        if not is_models_own(exc):
            raise
        raise ConfigError(
            f"{kind}: evaluating the model at x = 0, u = 0 failed: {type(exc).__name__}: {exc}", key="model.kind"
        ) from exc
