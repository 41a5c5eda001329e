"""Compiled (numba) kernels of the plant models, and how a model advertises them.

:func:`kernels_of` returns a model's :class:`ModelKernels`: the built-in
models' are known here, any other model may define ``compiled_kernels()``
returning them. They are four numba functions over a *batch of rows* (states of
``R`` runs or nodes), compiled for the fixed signatures below, and the
parameter vectors they read. Compiled loops (the Monte-Carlo simulation) take
them as first-class function arguments, so one compiled loop serves every model
and is cached on disk once, not once per model::

    f(x, u, t, f_params, out)       x (R, n), u (R, m), t float, out (R, n)    dx/dt
    g(x, t, g_params, out)          out (R, p)                                 output
    dfdx(x, u, t, f_params, out)    out (R, n, n)
    dfdu(x, u, t, f_params, out)    out (R, n, m)

All arrays are C-contiguous float64; ``R = 1`` evaluates one state. (A call
through a function argument is not inlined and costs some 30 ns: over a
batch it is paid once per batch, not once per run.) The kernels must be pure
(no state between calls), thread-safe and allocate nothing; compile them with
``nogil=True`` (threads run loops over them on several cores) and
``_nrt=False`` (no reference counting of the arguments: 2x faster calls).

A model without ``compiled_kernels`` (any user model) is simulated by the
numpy path; nothing changes for it. The built-in models have kernels:
:class:`~dlqg_cli.models.two_link.TwoLink` (compiling the very functions its
numpy methods evaluate, :func:`~dlqg_cli.models.two_link.accelerations` and
:func:`~dlqg_cli.models.two_link.jacobian_rows`: one implementation),
:class:`~dlqg_cli.models.lti.LTI`, and :class:`~dlqg_cli.models.base.LinearOutput`
around a model that has them. :func:`kernels_of` finds them.

Importing this module imports numba (about 0.3 s) and compiles nothing: each
kernel is compiled, or loaded from numba's on-disk cache, when first needed
(:func:`kernels_of` does it for the model's ``f`` and ``g``; the first
compilation after a change of this file or two_link.py takes some seconds).
Import it lazily, only where a compiled loop will run. Where the cache goes
on a read-only install: :mod:`dlqg_cli.jitcache`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numba import njit, types
from numba.extending import register_jitable
from numpy.typing import NDArray

from ..jitcache import cache_option
from . import two_link
from .base import LinearOutput
from .lti import LTI

__all__ = [
    "F_SIG",
    "G_SIG",
    "JAC_SIG",
    "F_TYPE",
    "G_TYPE",
    "JAC_TYPE",
    "ModelKernels",
    "kernels_of",
    "two_link_kernels",
]

_vec = types.float64[::1]
_mat = types.float64[:, ::1]
_t3 = types.float64[:, :, ::1]
F_SIG = types.void(_mat, _mat, types.float64, _vec, _mat)
"""``f(x, u, t, f_params, out)``."""
G_SIG = types.void(_mat, types.float64, _vec, _mat)
"""``g(x, t, g_params, out)``."""
JAC_SIG = types.void(_mat, _mat, types.float64, _vec, _t3)
"""``dfdx(x, u, t, f_params, out)`` and ``dfdu(...)``."""
F_TYPE, G_TYPE, JAC_TYPE = types.FunctionType(F_SIG), types.FunctionType(G_SIG), types.FunctionType(JAC_SIG)
"""Argument types for compiled loops that take the kernels (``njit(...(F_TYPE, ...))``)."""


def _here() -> None:
    """Names this file for :func:`~dlqg_cli.jitcache.cache_option`."""


# Kernels neither allocate nor keep references: compiled without numba's reference
# counting (_nrt=False) a call costs 30 ns instead of 70 (measured on the two-link f;
# the counts are atomic operations on every array argument). They are compiled when
# first needed (no signature here): a run compiles only its model's f and g; the
# Jacobian kernels, and the other models' kernels, cost nothing until called.
_KERNEL = {"cache": cache_option(_here), "nogil": True, "_nrt": False}


@dataclass(frozen=True, eq=False)
class ModelKernels:
    """The compiled kernels of one model instance.

    Attributes
    ----------
    n, m, p : int
        Dimensions of state, input and output.
    f, g, dfdx, dfdu : numba dispatchers
        For :data:`F_SIG`, :data:`G_SIG`, :data:`JAC_SIG`, :data:`JAC_SIG`
        (compiled when first called, or by :func:`kernels_of` for ``f`` and ``g``).
    f_params : ndarray, shape (k,)
        Parameters that ``f``, ``dfdx`` and ``dfdu`` read.
    g_params : ndarray, shape (l,)
        Parameters that ``g`` reads (at least one entry).
    """

    n: int
    m: int
    p: int
    f: object
    g: object
    dfdx: object
    dfdu: object
    f_params: NDArray
    g_params: NDArray


def kernels_of(model: object) -> ModelKernels | None:
    """The compiled kernels of *model*, or ``None`` if it has none (numpy path).

    Its ``f`` and ``g`` are compiled (or loaded from numba's cache) for
    :data:`F_SIG` and :data:`G_SIG` here; the Jacobian kernels when first called.
    """
    kernels = _kernels_of(model)
    if kernels is not None:
        for kernel, sig in ((kernels.f, F_SIG), (kernels.g, G_SIG)):
            if hasattr(kernel, "compile") and sig.args not in getattr(kernel, "overloads", {sig.args: None}):
                kernel.compile(sig)
    return kernels


def _kernels_of(model: object) -> ModelKernels | None:
    if isinstance(model, LinearOutput):
        inner = _kernels_of(model.plant)
        if inner is None:
            return None
        return replace(inner, p=model.p, g=linear_g, g_params=_params(model.C))
    if isinstance(model, LTI):
        return ModelKernels(model.n, model.m, model.p, lti_f, linear_g, lti_dfdx, lti_dfdu,
                            _params(model.A, model.B), _params(model.C))
    if isinstance(model, two_link.TwoLink):
        return two_link_kernels(model.param_vector)
    get = getattr(model, "compiled_kernels", None)
    return get() if callable(get) else None


def _params(*arrays: NDArray) -> NDArray:
    """Arrays flattened (C order) into one contiguous float vector (never empty)."""
    # a writable copy: numba's signatures take writable arrays, models freeze theirs
    v = np.concatenate([np.array(a, dtype=float).ravel() for a in arrays] + [np.zeros(0)])
    return v if v.size else np.zeros(1)


# --------------------------------------------------------------------------- outputs
@njit(**_KERNEL)
def identity_g(x, t, params, out):
    """``y = x``."""
    for r in range(x.shape[0]):
        for i in range(x.shape[1]):
            out[r, i] = x[r, i]


@njit(**_KERNEL)
def linear_g(x, t, params, out):
    """``y = C x``, ``params = C.ravel()``; summed in increasing column order."""
    n = x.shape[1]
    for r in range(x.shape[0]):
        for i in range(out.shape[1]):
            acc = params[i * n] * x[r, 0]
            for j in range(1, n):
                acc += params[i * n + j] * x[r, j]
            out[r, i] = acc


# --------------------------------------------------------------------------- LTI
@njit(**_KERNEL)
def lti_f(x, u, t, params, out):
    """``A x + B u``, ``params = (A.ravel(), B.ravel())``."""
    n, m = x.shape[1], u.shape[1]
    for r in range(x.shape[0]):
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += params[i * n + j] * x[r, j]
            for j in range(m):
                acc += params[n * n + i * m + j] * u[r, j]
            out[r, i] = acc


@njit(**_KERNEL)
def lti_dfdx(x, u, t, params, out):
    n = x.shape[1]
    for r in range(x.shape[0]):
        for i in range(n):
            for j in range(n):
                out[r, i, j] = params[i * n + j]


@njit(**_KERNEL)
def lti_dfdu(x, u, t, params, out):
    n, m = x.shape[1], u.shape[1]
    for r in range(x.shape[0]):
        for i in range(n):
            for j in range(m):
                out[r, i, j] = params[n * n + i * m + j]


# --------------------------------------------------------------------------- two-link arm
# The helpers the elementwise dynamics call, compiled where numba code calls them.
# Inlined where called (numba's inline="always"): a call per run costs as much as the
# arithmetic of these small functions.
register_jitable(inline="always")(two_link.mass_matrix)
register_jitable(inline="always")(two_link.inverse_mass_matrix)
_accelerations = njit(inline="always", **_KERNEL)(two_link.accelerations)
_jacobian_rows = njit(inline="always", **_KERNEL)(two_link.jacobian_rows)


@njit(**_KERNEL)
def two_link_f(x, u, t, params, out):
    for r in range(x.shape[0]):
        q1, q2, _ = _accelerations(params, x[r, 0], x[r, 1], x[r, 2], x[r, 3], u[r, 0], u[r, 1])
        out[r, 0] = x[r, 2]
        out[r, 1] = x[r, 3]
        out[r, 2] = q1
        out[r, 3] = q2


@njit(**_KERNEL)
def two_link_dfdx(x, u, t, params, out):
    for r in range(x.shape[0]):
        q1, q2, pieces = _accelerations(params, x[r, 0], x[r, 1], x[r, 2], x[r, 3], u[r, 0], u[r, 1])
        rows = _jacobian_rows(params, x[r, 0], x[r, 1], x[r, 2], x[r, 3], q1, q2, pieces)
        for i in range(2):
            for j in range(4):
                out[r, i, j] = 0.0
        out[r, 0, 2] = 1.0
        out[r, 1, 3] = 1.0
        for col in range(4):
            out[r, 2, col] = rows[col]
            out[r, 3, col] = rows[4 + col]


@njit(**_KERNEL)
def two_link_dfdu(x, u, t, params, out):
    for r in range(x.shape[0]):
        _, _, pieces = _accelerations(params, x[r, 0], x[r, 1], x[r, 2], x[r, 3], u[r, 0], u[r, 1])
        for i in range(2):
            for j in range(2):
                out[r, i, j] = 0.0
        out[r, 2, 0] = pieces[0]
        out[r, 2, 1] = pieces[1]
        out[r, 3, 0] = pieces[1]
        out[r, 3, 1] = pieces[2]


def two_link_kernels(param_vector: NDArray) -> ModelKernels:
    """Kernels of :class:`~dlqg_cli.models.two_link.TwoLink` with these parameters."""
    return ModelKernels(4, 2, 4, two_link_f, identity_g, two_link_dfdx, two_link_dfdu,
                        np.array(param_vector, dtype=float), np.zeros(1))


# --------------------------------------------------------------------------- RK4
@njit(**_KERNEL)
def rk4_step_kernel(f, f_params, x, u, t, h, c, k1, k2, k3, k4, tmp, out):
    """One classical RK4 step of ``dx/dt = f(x, u, t) + c`` (``c`` held) for a batch of rows.

    The compiled counterpart of :func:`dlqg_cli.integrate.rk4_stages`: the
    same stages and the same operations in the same order per component (a
    test checks they agree to round-off). All arrays have shape (R, n)
    except ``u`` (R, m); ``k1 .. k4, tmp`` are work arrays; *out* may be *x*.
    """
    R, n = x.shape
    half = 0.5 * h
    t_mid = t + half
    f(x, u, t, f_params, k1)
    for r in range(R):
        for i in range(n):
            k1[r, i] = k1[r, i] + c[r, i]
            tmp[r, i] = x[r, i] + half * k1[r, i]
    f(tmp, u, t_mid, f_params, k2)
    for r in range(R):
        for i in range(n):
            k2[r, i] = k2[r, i] + c[r, i]
            tmp[r, i] = x[r, i] + half * k2[r, i]
    f(tmp, u, t_mid, f_params, k3)
    for r in range(R):
        for i in range(n):
            k3[r, i] = k3[r, i] + c[r, i]
            tmp[r, i] = x[r, i] + h * k3[r, i]
    f(tmp, u, t + h, f_params, k4)
    h6 = h / 6.0
    for r in range(R):
        for i in range(n):
            out[r, i] = x[r, i] + h6 * (k1[r, i] + 2.0 * (k2[r, i] + k3[r, i]) + (k4[r, i] + c[r, i]))
