"""Compiled (numba) kernels of the plant models, and how a model advertises them.

A model that has compiled kernels defines ``compiled_kernels()`` returning a
:class:`ModelKernels`: four numba functions of *one* state, compiled for the
fixed signatures below, and the parameter vectors they read. Compiled loops
(the Monte-Carlo simulation, the optimiser's RK4 with sensitivities) take
them as first-class function arguments, so one compiled loop serves every
model and is cached on disk once (``cache=True``), not once per model::

    f(x, u, t, f_params, out)       x (n,), u (m,), t float, out (n,)    dx/dt
    g(x, t, g_params, out)          out (p,)                             output
    dfdx(x, u, t, f_params, out)    out (n, n)
    dfdu(x, u, t, f_params, out)    out (n, m)

All arrays are C-contiguous float64. The kernels must be pure (no state
between calls) and thread-safe; compile them with ``nogil=True`` so that
threads can run loops over them on several cores.

A model without ``compiled_kernels`` (any user model) is simulated by the
numpy path; nothing changes for it. The built-in models have kernels:
:class:`~dlqg_cli.models.two_link.TwoLink` (compiling the very functions its
numpy methods evaluate, :func:`~dlqg_cli.models.two_link.accelerations` and
:func:`~dlqg_cli.models.two_link.jacobian_rows`: one implementation),
:class:`~dlqg_cli.models.lti.LTI`, and :class:`~dlqg_cli.models.base.LinearOutput`
around a model that has them. :func:`kernels_of` finds them.

Importing this module imports numba (about 0.3 s) and loads the cached
kernels (about 0.4 s the first time in a process; the first compilation
after a change of this file or two_link.py takes some seconds): import it
lazily, only where a compiled loop will run.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numba import njit, types
from numba.extending import register_jitable
from numpy.typing import NDArray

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
F_SIG = types.void(_vec, _vec, types.float64, _vec, _vec)
"""``f(x, u, t, f_params, out)``."""
G_SIG = types.void(_vec, types.float64, _vec, _vec)
"""``g(x, t, g_params, out)``."""
JAC_SIG = types.void(_vec, _vec, types.float64, _vec, _mat)
"""``dfdx(x, u, t, f_params, out)`` and ``dfdu(...)``."""
F_TYPE, G_TYPE, JAC_TYPE = types.FunctionType(F_SIG), types.FunctionType(G_SIG), types.FunctionType(JAC_SIG)
"""Argument types for compiled loops that take the kernels (``njit(...(F_TYPE, ...))``)."""

_KERNEL = {"cache": True, "nogil": True}


@dataclass(frozen=True, eq=False)
class ModelKernels:
    """The compiled kernels of one model instance.

    Attributes
    ----------
    n, m, p : int
        Dimensions of state, input and output.
    f, g, dfdx, dfdu : numba dispatchers
        Compiled for :data:`F_SIG`, :data:`G_SIG`, :data:`JAC_SIG`, :data:`JAC_SIG`.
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
    """The compiled kernels of *model*, or ``None`` if it has none (numpy path)."""
    if isinstance(model, LinearOutput):
        inner = kernels_of(model.plant)
        if inner is None:
            return None
        return replace(inner, p=model.p, g=linear_g, g_params=_params(model.C))
    if isinstance(model, LTI):
        return ModelKernels(model.n, model.m, model.p, lti_f, linear_g, lti_dfdx, lti_dfdu,
                            _params(model.A, model.B), _params(model.C))
    get = getattr(model, "compiled_kernels", None)
    return get() if callable(get) else None


def _params(*arrays: NDArray) -> NDArray:
    """Arrays flattened (C order) into one contiguous float vector (never empty)."""
    # a writable copy: numba's signatures take writable arrays, models freeze theirs
    v = np.concatenate([np.array(a, dtype=float).ravel() for a in arrays] + [np.zeros(0)])
    return v if v.size else np.zeros(1)


# --------------------------------------------------------------------------- outputs
@njit(G_SIG, **_KERNEL)
def identity_g(x, t, params, out):
    """``y = x``."""
    for i in range(x.size):
        out[i] = x[i]


@njit(G_SIG, **_KERNEL)
def linear_g(x, t, params, out):
    """``y = C x``, ``params = C.ravel()``; summed in increasing column order."""
    n = x.size
    for i in range(out.size):
        acc = 0.0
        for j in range(n):
            acc += params[i * n + j] * x[j]
        out[i] = acc


# --------------------------------------------------------------------------- LTI
@njit(F_SIG, **_KERNEL)
def lti_f(x, u, t, params, out):
    """``A x + B u``, ``params = (A.ravel(), B.ravel())``."""
    n, m = x.size, u.size
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += params[i * n + j] * x[j]
        for j in range(m):
            acc += params[n * n + i * m + j] * u[j]
        out[i] = acc


@njit(JAC_SIG, **_KERNEL)
def lti_dfdx(x, u, t, params, out):
    n = x.size
    for i in range(n):
        for j in range(n):
            out[i, j] = params[i * n + j]


@njit(JAC_SIG, **_KERNEL)
def lti_dfdu(x, u, t, params, out):
    n, m = x.size, u.size
    for i in range(n):
        for j in range(m):
            out[i, j] = params[n * n + i * m + j]


# --------------------------------------------------------------------------- two-link arm
# The helpers the elementwise dynamics call, compiled where numba code calls them.
register_jitable(two_link.mass_matrix)
register_jitable(two_link.inverse_mass_matrix)
_accelerations = njit(**_KERNEL)(two_link.accelerations)
_jacobian_rows = njit(**_KERNEL)(two_link.jacobian_rows)


@njit(F_SIG, **_KERNEL)
def two_link_f(x, u, t, params, out):
    q1, q2, _ = _accelerations(params, x[0], x[1], x[2], x[3], u[0], u[1])
    out[0] = x[2]
    out[1] = x[3]
    out[2] = q1
    out[3] = q2


@njit(JAC_SIG, **_KERNEL)
def two_link_dfdx(x, u, t, params, out):
    q1, q2, pieces = _accelerations(params, x[0], x[1], x[2], x[3], u[0], u[1])
    rows = _jacobian_rows(params, x[0], x[1], x[2], x[3], q1, q2, pieces)
    out[:] = 0.0
    out[0, 2] = 1.0
    out[1, 3] = 1.0
    for col in range(4):
        out[2, col] = rows[col]
        out[3, col] = rows[4 + col]


@njit(JAC_SIG, **_KERNEL)
def two_link_dfdu(x, u, t, params, out):
    _, _, pieces = _accelerations(params, x[0], x[1], x[2], x[3], u[0], u[1])
    a, b, c = pieces[0], pieces[1], pieces[2]
    out[:] = 0.0
    out[2, 0] = a
    out[2, 1] = b
    out[3, 0] = b
    out[3, 1] = c


def two_link_kernels(param_vector: NDArray) -> ModelKernels:
    """Kernels of :class:`~dlqg_cli.models.two_link.TwoLink` with these parameters."""
    return ModelKernels(4, 2, 4, two_link_f, identity_g, two_link_dfdx, two_link_dfdu,
                        np.array(param_vector, dtype=float), np.zeros(1))
