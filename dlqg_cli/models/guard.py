"""User models, guarded: their exceptions reported as theirs, their Jacobians checked once.

A model loaded from ``package.module:factory`` is wrapped in
:class:`GuardedModel`: an exception raised by its code becomes a
:class:`~dlqg_cli.errors.ModelError` naming the model and the call (exit 1),
not a dlqg "internal error"; so does a NaN it returns for finite arguments
(naming the state and time), which would otherwise surface later
as a misleading "unreachable" (the Monte-Carlo instead records such a run as
diverged: :func:`nonfinite_tolerated`). At load, :func:`check_user_model` evaluates the
model once, vectorised, at a few points and compares its Jacobians with
central differences of ``f`` and ``g``: a model that casts to float gets zero
complex-step Jacobians, which would otherwise surface much later as a
misleading "unreachable".
"""

from __future__ import annotations

import contextvars
import warnings
from contextlib import contextmanager
from typing import Any, Iterator

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, DlqgError, ModelError

__all__ = ["GuardedModel", "check_user_model", "is_models_own", "nonfinite_tolerated"]

# Central differences with this relative step have truncation error ~h^2 and
# rounding error ~eps/h, both ~1e-11 relative: a tolerance of 1e-5 leaves room
# for curvature and cancellation and still sees a Jacobian that is wrong by
# more than a hundred-thousandth of its size (a cast to float gives 100 %).
_FD_STEP = 1e-6
_FD_TOL = 1e-5

_CALLS = {"f": "f(x, u, t)", "g": "g(x, t)", "dfdx": "dfdx(x, u, t)", "dfdu": "dfdu(x, u, t)", "dgdx": "dgdx(x, t)"}


def is_models_own(exc: BaseException) -> bool:
    """Whether *exc*, raised while a user model's code ran, is the model's error.

    Every exception is, ``SystemExit`` and other ``BaseException`` subclasses
    included (a model that calls ``sys.exit`` must not end dlqg with exit 0),
    except Ctrl-C (``KeyboardInterrupt``), a generator being closed
    (``GeneratorExit``), running out of memory, and dlqg's own exceptions
    (a signal handler's, or an error of dlqg code the model called).
    """
    if isinstance(exc, (KeyboardInterrupt, GeneratorExit, MemoryError, DlqgError)):
        return False
    return not type(exc).__module__.startswith("dlqg_cli.")


_tolerated: contextvars.ContextVar[list[str] | None] = contextvars.ContextVar("dlqg_tolerated", default=None)


@contextmanager
def nonfinite_tolerated() -> Iterator[list[str]]:
    """Within this block a guarded model may return NaN; the first time is noted.

    The Monte-Carlo simulation uses it: a run whose state takes the model
    where it returns NaN is that run's divergence (recorded, the others
    go on), not the end of the simulation. Yields the list of notes: empty,
    or one line naming the model, the call and the state. Outside such a
    block a NaN from finite arguments is a :class:`ModelError`.
    The setting belongs to the calling thread's context: enter the block in
    the thread that calls the model.
    """
    notes: list[str] = []
    token = _tolerated.set(notes)
    try:
        yield notes
    finally:
        _tolerated.reset(token)


# Arguments below this magnitude do not overflow a polynomial of low degree (1e150^2 < 1.8e308):
# NaN from them is the model's (a square root or logarithm outside its domain, 0/0), while an
# infinity, or NaN from huge arguments, is an overflow the numerics meet and handle (an
# optimiser start that runs away is retried).
_MODERATE = 1e150


def _nonfinite_from_finite(name: str, out: Any, args: tuple) -> str | None:
    """Where *out* of call *name* is NaN although its arguments are moderate numbers; ``None`` if nowhere.

    Returns e.g. ``"nan in f(x, u, t) at x = [1, 2.5], u = [0.5], t = 0.3"``
    for the first such point of the batch.
    """
    try:
        bad = np.isnan(out)
    except TypeError:  # not numbers: the load check reports the type
        return None
    if not bad.any():
        return None
    trailing = 1 if name in ("f", "g") else 2
    bad = bad.any(axis=tuple(range(-trailing, 0))) if bad.ndim >= trailing else np.asarray(bad.any())
    arrays = [np.asarray(a) for a in args]
    ok = np.ones(bad.shape, dtype=bool)
    for a in arrays:
        with np.errstate(invalid="ignore"):
            fin = np.abs(a) <= _MODERATE
        fin = fin.all(axis=-1) if a.ndim and a is not arrays[-1] else fin  # x, u: rows; t: per point
        try:
            ok &= np.broadcast_to(fin, bad.shape)
        except ValueError:
            return None
    hit = bad & ok
    if not hit.any():
        return None
    index = tuple(np.argwhere(hit)[0]) if hit.ndim else ()
    names = ("x", "u", "t") if name in ("f", "dfdx", "dfdu") else ("x", "t")
    at = []
    for label, a in zip(names, arrays):
        if label == "t":
            at.append(f"t = {float(np.broadcast_to(a, bad.shape)[index].real):.6g}")
        else:
            row = np.broadcast_to(a, bad.shape + a.shape[-1:])[index]
            at.append(f"{label} = [{', '.join(f'{v:.6g}' for v in np.real(row))}]")
    return f"nan in {_CALLS[name]} at {', '.join(at)}"


class GuardedModel:
    """A user model whose calls report the model's own exceptions as :class:`ModelError`.

    Every other attribute is the wrapped model's.
    """

    def __init__(self, model: Any, kind: str):
        self._model = model
        self._kind = kind

    @property
    def wrapped(self) -> Any:
        """The user's model object itself."""
        return self._model

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in ("_model", "_kind"):  # copy/pickle probe dunders; no recursion
            raise AttributeError(name)
        return getattr(self._model, name)

    def _call(self, name: str, *args: Any) -> Any:
        try:
            out = getattr(self._model, name)(*args)
        except BaseException as exc:  # noqa: BLE001 - the model's own code: say it is the model's
            if not is_models_own(exc):
                raise
            raise ModelError(self._kind, f"{_CALLS[name]} ({_shapes(args)})", exc) from exc
        where = _nonfinite_from_finite(name, out, args)
        if where is not None:
            event = f"the model {self._kind} returned {where}"
            notes = _tolerated.get()
            if notes is None:
                raise ModelError(self._kind, _CALLS[name], ArithmeticError(where), returned=True)
            if not notes:
                notes.append(event)
        return out

    def f(self, x: NDArray, u: NDArray, t: Any) -> NDArray:
        return self._call("f", x, u, t)

    def g(self, x: NDArray, t: Any) -> NDArray:
        return self._call("g", x, t)

    def dfdx(self, x: NDArray, u: NDArray, t: Any) -> NDArray:
        return self._call("dfdx", x, u, t)

    def dfdu(self, x: NDArray, u: NDArray, t: Any) -> NDArray:
        return self._call("dfdu", x, u, t)

    def dgdx(self, x: NDArray, t: Any) -> NDArray:
        return self._call("dgdx", x, t)


def _shapes(args: tuple) -> str:
    """The arguments of a call as shown in messages: arrays by shape, scalars by value."""
    return ", ".join(f"shape {np.shape(a)}" if np.ndim(a) else
                     f"{float(a):g}" if isinstance(a, (int, float, np.integer, np.floating)) else repr(a)
                     for a in args)


def _check_array(kind: str, name: str, value: Any, want: tuple[int, ...]) -> None:
    """A model's function must return a numeric numpy array (dlqg computes on it in place, with ``out=``)."""
    if isinstance(value, np.ndarray) and value.dtype.kind in "biufc":
        return
    what = (f"an array of dtype {value.dtype}" if isinstance(value, np.ndarray)
            else f"a {type(value).__name__}")
    raise ConfigError(f"{kind}: {_CALLS[name]} returned {what}: expected a numpy array of shape {want} "
                      "(float, or complex for complex-step Jacobians); wrap the result in np.asarray(...)",
                      key="model.kind")


def _central(fun, z: NDArray) -> NDArray:
    """Central-difference Jacobian of ``fun`` at the vector ``z``, shape (r, k)."""
    cols = []
    for j in range(z.size):
        h = _FD_STEP * max(1.0, abs(z[j]))
        e = np.zeros_like(z)
        e[j] = h
        cols.append((np.asarray(fun(z + e), dtype=float) - np.asarray(fun(z - e), dtype=float)) / (2 * h))
    return np.stack(cols, axis=-1)


def _point(n: int, scale: float) -> NDArray:
    # not 0 alone: many models have zero derivatives there (sin at 0 is fine, x^2 is not)
    return scale * (1.0 + np.arange(n)) / n


def check_user_model(model: Any, kind: str, before_jacobians: Any = None) -> None:
    """Evaluate a user model once and stop with a clear message if it is unusable.

    Checks, at x = 0, u = 0 and at a point off zero: that ``f``, ``g`` and
    the Jacobians return numeric numpy arrays; finite values of ``f``
    and ``g``; the batch shape (a ``(3, n)`` batch of states gives ``(3, n)``
    derivatives); the Jacobians against central differences.

    Raises
    ------
    ConfigError
        Key ``model.kind``, naming the call and what is wrong.
    ModelError
        The model raised.

    ``before_jacobians``, if given, is called once ``f`` and ``g`` passed
    (the protocol's own shape check, which needs vectorised functions).
    """
    n, m, p = model.n, model.m, model.p
    for i, (x, u) in enumerate( ((np.zeros(n), np.zeros(m)), (_point(n, 0.1), _point(m, 0.1)))):
        with warnings.catch_warnings():
            # a cast to float of a complex array warns: that is the defect the comparison reports
            warnings.simplefilter("ignore", np.exceptions.ComplexWarning if hasattr(np, "exceptions")
                                  else np.ComplexWarning)
            with np.errstate(all="ignore"):
                values = {"f": model.f(x, u, 0.0), "g": model.g(x, 0.0)}
                for name, value in values.items():
                    want = (n,) if name == "f" else (p,)
                    _check_array(kind, name, value, want)
                    if np.shape(value) != want:
                        raise ConfigError(f"{kind}: {name} returned shape {np.shape(value)}, expected {want}",
                                          key="model.kind")
                    if not np.isfinite(np.asarray(value, dtype=float)).all():
                        raise ConfigError(f"{kind}: {_CALLS[name]} returned {np.asarray(value).tolist()} at "
                                          f"x = {x.tolist()}, u = {u.tolist()}: expected finite numbers",
                                          key="model.kind")
                X, U = np.stack([x, x, x]), np.stack([u, u, u])
                for name, value, want in (("f", model.f(X, U, 0.0), (3, n)), ("g", model.g(X, 0.0), (3, p))):
                    _check_array(kind, name, value, want)
                    if np.shape(value) != want:
                        raise ConfigError(f"{kind}: {_CALLS[name]} is not vectorised: for a batch of 3 states it "
                                          f"returned shape {np.shape(value)}, expected {want}", key="model.kind")
                if i == 0 and before_jacobians is not None:
                    before_jacobians()
                for name, value, want in (("dfdx", model.dfdx(X, U, 0.0), (3, n, n)),
                                          ("dfdu", model.dfdu(X, U, 0.0), (3, n, m)),
                                          ("dgdx", model.dgdx(X, 0.0), (3, p, n))):
                    _check_array(kind, name, value, want)
                    if np.shape(value) != want:
                        raise ConfigError(f"{kind}: {_CALLS[name]} is not vectorised: for a batch of 3 states it "
                                          f"returned shape {np.shape(value)}, expected {want}", key="model.kind")
                exact = {"dfdx": model.dfdx(x, u, 0.0), "dfdu": model.dfdu(x, u, 0.0), "dgdx": model.dgdx(x, 0.0)}
                fd = {"dfdx": _central(lambda z: model.f(z, u, 0.0), x),
                      "dfdu": _central(lambda z: model.f(x, z, 0.0), u),
                      "dgdx": _central(lambda z: model.g(z, 0.0), x)}
        for name in exact:
            J, D = np.asarray(exact[name], dtype=float), fd[name]
            scale = 1.0 + float(np.abs(D).max(initial=0.0))
            diff = np.abs(J - D)
            if not np.isfinite(J).all() or diff.max(initial=0.0) > _FD_TOL * scale:
                i = np.unravel_index(int(np.nanargmax(np.where(np.isfinite(diff), diff, np.inf))), diff.shape)
                of = "f" if name != "dgdx" else "g"
                hint = (" (its complex-step Jacobian is zero: does the model cast to float, e.g. np.asarray(x, "
                        "float)? keep f complex-safe or define " + name + ")") if not np.any(J) and np.any(D) else ""
                raise ConfigError(
                    f"{kind}: {name} at x = {x.tolist()}, u = {u.tolist()} disagrees with central differences of "
                    f"{of}: entry {list(map(int, i))} is {J[i]:.6g}, differences give {D[i]:.6g}{hint}",
                    key="model.kind")
