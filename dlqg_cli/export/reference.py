"""The exported controller's arithmetic in numpy, operation for operation as the generated C does it.

:func:`run_controller` evaluates the on-line law of
:mod:`dlqg_cli.export.tables` on a batch of measurement records in a
chosen precision, with every sum in the order the C code (:mod:`.c99`)
forms it and each operation rounded to that precision. For IEEE single and
double without contraction of ``a*b + c`` into a fused multiply-add (C99 in
ISO mode with ``-std=c99``, the default of gcc and clang), the compiled C
gives the same bits, which the tests check; :func:`float_deviation` uses it
to say, without a compiler, how far the float tables move the inputs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .tables import ControllerTables

__all__ = ["run_controller", "float_deviation"]


def _rowsum(M: NDArray, x: NDArray) -> NDArray:
    """``M @ x`` for a batch ``x`` (R, c), summed ``M[i,0] x_0 + M[i,1] x_1 + ...`` left to right."""
    out = M[:, 0] * x[:, :1]
    for j in range(1, M.shape[1]):
        out = out + M[:, j] * x[:, j : j + 1]
    return out


def run_controller(tables: ControllerTables, y: ArrayLike, dtype=np.float64) -> tuple[NDArray, NDArray]:
    """Inputs and predicted deviations of the exported controller fed measurement records ``y``.

    Parameters
    ----------
    tables : ControllerTables
    y : array_like, shape (R, K, p)
        Measurements ``y_0 .. y_{K-1}`` of ``R`` runs; ``K <= N`` unless the
        tables have a hold law.
    dtype : numpy float type
        ``np.float64`` (``--precision double``) or ``np.float32`` (``float``).

    Returns
    -------
    u : ndarray, shape (R, K, m)
        ``u_k``, computed before ``y_k`` is used.
    xhat : ndarray, shape (R, K+1, n)
        ``xhat_0 .. xhat_K`` (deviations from the nominal).
    """
    dt = np.dtype(dtype).type
    y = np.asarray(y, dtype=float).astype(dt)
    R, K, p = y.shape
    N, n, m = tables.N, tables.n, tables.m
    if K > N and tables.hold is None:
        raise ValueError(f"{K} measurements but the controller ends after N={N} samples (no hold law)")
    cast = {k: np.asarray(v).astype(dt) for k, v in tables.online_tables().items()}
    if tables.timed:
        return _run_timed(tables, cast, y, dt)
    lim = cast.get("u_limit")
    xh = np.tile(cast["dxhat0"], (R, 1))
    u_out = np.empty((R, K, m), dtype=dt)
    x_out = np.empty((R, K + 1, n), dtype=dt)
    x_out[:, 0] = xh
    for k in range(K):
        if k < N:
            u0, y0, L, H = cast["u0"][k], cast["y0"][k], cast["L"][k], cast["H"][k]
            A, G, F = ((cast["Phi_minus_HC"][k], cast["Gamma"][k], None) if lim is not None
                       else (None, None, cast["F"][k]))
        else:
            u0, y0, L, H = cast["hold_u0"], cast["hold_y0"], cast["hold_L"], cast["hold_H"]
            A, G, F = ((cast["hold_Phi_minus_HC"], cast["hold_Gamma"], None) if lim is not None
                       else (None, None, cast["hold_F"]))
        u = u0 - _rowsum(L, xh)
        if lim is not None:
            u = np.where(u > lim, lim, np.where(u < -lim, -lim, u))
        u_out[:, k] = u
        dy = y[:, k] - y0
        if lim is None:
            xh = _rowsum(F, xh) + _rowsum(H, dy)
        else:
            du = u - u0
            xh = (_rowsum(A, xh) + _rowsum(G, du)) + _rowsum(H, dy)
        if k == N - 1 and tables.hold is not None:  # from t_N on, xhat is about x_eq
            xh = xh + cast["hold_shift"]
        x_out[:, k + 1] = xh
    return u_out, x_out


def _run_timed(tables: ControllerTables, cast: dict, y: NDArray, dt) -> tuple[NDArray, NDArray]:
    """:func:`run_controller` for the timed law (:mod:`.tables`), as the C's input and update form it."""
    R, K, p = y.shape
    N, n, m = tables.N, tables.n, tables.m
    if K > N:
        raise ValueError(f"{K} measurements but the controller ends after N={N} samples")
    lim = cast.get("u_limit")
    xh = np.tile(cast["dxhat0"], (R, 1))
    dup = np.zeros((R, m), dtype=dt)
    u_out = np.empty((R, K, m), dtype=dt)
    x_out = np.empty((R, K + 1, n), dtype=dt)
    x_out[:, 0] = xh
    for k in range(K):
        u0 = cast["u0"][k]
        dy = y[:, k] - cast["y0"][k]
        xu = xh
        if tables.current:
            xu = _rowsum(cast["K"][k], dy - _rowsum(cast["C"][k], xh)) + xh
        u = u0 - (_rowsum(cast["L"][k], xu) + _rowsum(cast["Lu"][k], dup))
        if lim is not None:
            u = np.where(u > lim, lim, np.where(u < -lim, -lim, u))
        u_out[:, k] = u
        du = u - u0
        xh = ((_rowsum(cast["Phi_minus_HC"][k], xh) + _rowsum(cast["Gamma1"][k], dup))
              + _rowsum(cast["Gamma2"][k], du)) + _rowsum(cast["H"][k], dy)
        dup = du
        x_out[:, k + 1] = xh
    return u_out, x_out


def float_deviation(tables: ControllerTables, y: ArrayLike) -> dict[str, float]:
    """How far the float controller's inputs are from the double one's on records ``y``.

    Returns
    -------
    dict
        ``max_abs`` (largest ``|u_float - u_double|`` over runs, samples and
        inputs), ``max_rel`` (that divided by the largest ``|u_double|`` of
        the same input) and ``samples`` (the number of records times their length).
    """
    u64, _ = run_controller(tables, y, np.float64)
    u32, _ = run_controller(tables, y, np.float32)
    diff = np.abs(u32.astype(float) - u64)
    scale = np.max(np.abs(u64), axis=(0, 1))
    scale = np.where(scale > 0, scale, 1.0)
    return {"max_abs": float(diff.max()), "max_rel": float(np.max(diff.max(axis=(0, 1)) / scale)),
            "samples": int(u64.shape[0] * u64.shape[1])}
