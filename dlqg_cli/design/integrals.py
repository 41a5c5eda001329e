"""The interval integrals of the sampled-data problem (docs/mathematics.md 5.1): exact where possible, else with an error estimate.

Each interval is one of two kinds, decided from the data, not from the model:

* **time-invariant**: ``A0``, ``B0`` (and ``Xi``) equal at every point of the
  interval's grid (every LTI plant; any model held at rest). Its integrals
  are Van Loan's block exponentials (:mod:`.vanloan`), exact to round-off
  whatever the substeps; intervals with the same data and length share one
  exponential.
* **time-varying**: the coupled matrix ODEs are integrated by classical RK4
  on the interval's half-step grid, and once more with twice the step (the
  grid's nodes as midpoints). RK4's error is ``O(h^4)``, so the difference
  divided by ``2^4 - 1 = 15`` estimates the error of the fine result (step
  doubling, Richardson); times a safety factor of 2
  (:data:`~dlqg_cli.design.common.DOUBLING_SAFETY`: the doubling does not see
  the nominal's own integration error) it is stored per interval as
  :attr:`IntervalIntegrals.error`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NumericalError
from .common import _EPS, DOUBLING_FACTOR, _check_grid, _quiet, _square, _sym
from .results import INTEGRAL_NAMES, IntervalIntegrals
from .vanloan import van_loan_integrals

__all__ = ["interval_integrals", "time_invariant_intervals"]

#: Jacobians that differ by no more than this many ulps of their largest entry
#: count as equal: treating them as constant changes the integrals by as
#: little as the round-off already in them.
_TI_ULPS = 8.0


def time_invariant_intervals(A: NDArray, B: NDArray, Xi: NDArray | None = None) -> NDArray:
    """Which intervals have the same ``A``, ``B`` (and ``Xi``) at every grid point.

    Parameters
    ----------
    A : ndarray, shape (N, G, n, n)
    B : ndarray, shape (N, G, n, m)
    Xi : ndarray, shape (N, G, n, n), optional
        A time-varying intensity (a constant one needs no check).

    Returns
    -------
    ndarray of bool, shape (N,)
    """
    mats = (A, B) if Xi is None else (A, B, Xi)

    def equal(X, cols):
        dev = np.abs(X[:, cols] - X[:, :1]).max(axis=(1, 2, 3))
        return dev <= _TI_ULPS * _EPS * np.abs(X[:, cols]).max(axis=(1, 2, 3))

    # a cheap look at the middle and the end first; the full grid only where those agree
    G = A.shape[1]
    ti = np.ones(A.shape[0], dtype=bool)
    for X in mats:
        ti &= equal(X, [G // 2, G - 1])
    idx = np.flatnonzero(ti)
    if idx.size:
        full = np.ones(idx.size, dtype=bool)
        for X in mats:
            full &= equal(X[idx], slice(None))
        ti[idx] = full
    return ti


def _rk4(A, B, Xi, xi_tv, Q0, T, steps):
    """RK4 of the coupled ODEs of docs/mathematics.md 5.1 over the intervals of ``A`` (all at once).

    ``steps`` lists ``(start, mid, end, fraction)``: grid columns of one RK4
    step and its length as a fraction of the interval length ``T``.
    Returns ``Z = [Phi Gam]``, ``Om = [[Q M], [M' R]]`` without the ``R0``
    part, ``W`` and ``V``.
    """
    N, _, n, _ = A.shape
    m = B.shape[3]
    nm = n + m
    Q0t = np.ascontiguousarray(Q0.T)
    Z = np.zeros((N, n, nm))
    Z[:, :, :n] = np.eye(n)
    W = np.zeros((N, n, n))
    Om = np.zeros((N, nm, nm))
    V = np.zeros(N)

    def rhs(Z, W, Ai, Bi, Xii):
        dZ = Ai @ Z
        dZ[:, :, n:] += Bi
        dOm = np.swapaxes(Z, 1, 2) @ (Q0 @ Z)
        AW = Ai @ W
        dW = AW + np.swapaxes(AW, 1, 2) + Xii
        dV = np.einsum("ij,kij->k", Q0t, W)  # tr(Q0 W)
        return dZ, dOm, dW, dV

    for c0, c1, c2, frac in steps:
        h = (T * frac)[:, None, None]
        h2, h6 = 0.5 * h, h / 6.0
        h6v = h6[:, 0, 0]
        X0, X1, X2 = (Xi[:, c0], Xi[:, c1], Xi[:, c2]) if xi_tv else (Xi, Xi, Xi)
        z1, o1, w1, v1 = rhs(Z, W, A[:, c0], B[:, c0], X0)
        z2, o2, w2, v2 = rhs(Z + h2 * z1, W + h2 * w1, A[:, c1], B[:, c1], X1)
        z3, o3, w3, v3 = rhs(Z + h2 * z2, W + h2 * w2, A[:, c1], B[:, c1], X1)
        z4, o4, w4, v4 = rhs(Z + h * z3, W + h * w3, A[:, c2], B[:, c2], X2)
        Z = Z + h6 * (z1 + 2.0 * (z2 + z3) + z4)
        W = W + h6 * (w1 + 2.0 * (w2 + w3) + w4)
        Om = Om + h6 * (o1 + 2.0 * (o2 + o3) + o4)
        V = V + h6v * (v1 + 2.0 * (v2 + v3) + v4)
    return Z, Om, W, V


def _coarse_steps(s: int) -> list[tuple[int, int, int, float]]:
    """RK4 steps of twice the length on the same grid (the last one single if ``s`` is odd)."""
    steps = [(4 * i, 4 * i + 2, 4 * i + 4, 2.0 / s) for i in range(s // 2)]
    if s % 2:
        steps.append((2 * s - 2, 2 * s - 1, 2 * s, 1.0 / s))
    return steps


def _assemble(Z, Om, W, V, T, R0, n) -> dict[str, NDArray]:
    Om = _sym(Om)
    Om[:, n:, n:] += T[:, None, None] * R0  # the R0 part of dR/dt is constant: exact
    return {"Phi": Z[:, :, :n], "Gamma": Z[:, :, n:], "Qk": Om[:, :n, :n], "Mk": Om[:, :n, n:],
            "Rk": Om[:, n:, n:], "Wk": _sym(W), "Vk": V}


def _relative_error(fine: dict[str, NDArray], coarse: dict[str, NDArray]) -> NDArray:
    """Per interval, ``max`` over the integrals of ``DOUBLING_FACTOR max |fine - coarse| / max |fine|``."""
    err = np.zeros(fine["Phi"].shape[0])
    for name in INTEGRAL_NAMES:
        a, b = fine[name], coarse[name]
        axes = tuple(range(1, a.ndim))
        d = np.abs(a - b).max(axis=axes) if axes else np.abs(a - b)
        size = np.abs(a).max(axis=axes) if axes else np.abs(a)
        err = np.maximum(err, np.where(size > 0, d / np.where(size > 0, size, 1.0), d) * DOUBLING_FACTOR)
    return err


@_quiet
def interval_integrals(
    t_samples: ArrayLike,
    t_grid: ArrayLike,
    A: ArrayLike,
    B: ArrayLike,
    Q0: ArrayLike,
    R0: ArrayLike,
    Xi: ArrayLike,
    substeps: int,
) -> IntervalIntegrals:
    """The interval integrals of docs/mathematics.md 5.1: Van Loan where time-invariant, else RK4 with an error estimate.

    On every interval ``[t_k, t_{k+1}]`` the coupled matrix ODEs

    ``d[Phi Gam]/dt = A0 [Phi Gam] + [0 B0]``,
    ``d/dt [[Q, M], [M', R]] = [Phi Gam]' Q0 [Phi Gam] + blkdiag(0, R0)``,
    ``dW/dt = A0 W + W A0' + Xi``, ``dV/dt = tr(Q0 W)``

    are solved from ``Phi = I`` and zero otherwise. Where ``A0, B0, Xi`` are
    the same at every point of the interval's grid (:func:`time_invariant_intervals`)
    the solution is Van Loan's (:func:`~.vanloan.van_loan_integrals`), exact.
    Elsewhere they are integrated as one system by ``substeps`` classical RK4
    steps; step ``j`` of interval ``k`` uses ``A0, B0, Xi`` at ``[k, 2j]``
    (node), ``[k, 2j+1]`` (midpoint) and ``[k, 2j+2]`` (next node), so the
    Jacobians may jump at the sampling instants (where the input does)
    without costing accuracy: fourth order in ``h`` also for a
    piecewise-constant nominal input. A second RK4 pass with steps ``2h``
    (nodes ``2j, 2j+2, 2j+4``) gives the error estimate by step doubling.

    Parameters
    ----------
    t_samples : array_like, shape (N+1,)
        Increasing sampling instants (need not be equidistant).
    t_grid : array_like, shape (N, 2*substeps + 1)
        The per-interval half-step grid (see the package docstring); only
        checked for consistency with ``t_samples``.
    A : array_like, shape (N, 2*substeps + 1, n, n)
        ``df/dx`` along the nominal at ``t_grid``, row ``k`` with the input
        held on interval ``k``.
    B : array_like, shape (N, 2*substeps + 1, n, m)
        ``df/du`` along the nominal at ``t_grid``.
    Q0 : array_like, shape (n, n)
        State weight of the cost (9).
    R0 : array_like, shape (m, m)
        Input weight of the cost (9).
    Xi : array_like, shape (n, n) or (N, 2*substeps + 1, n, n)
        Process-noise intensity, constant or on ``t_grid``.
    substeps : int
        RK4 steps per sampling interval.

    Returns
    -------
    IntervalIntegrals
        ``Qk``, ``Rk`` and ``Wk`` symmetrised; ``error``, ``exact`` and (if
        some interval is time-varying) ``coarse`` filled in.
    """
    t, A, B, s = _check_grid(t_samples, t_grid, A, B, substeps)
    N, n, m = t.size - 1, A.shape[2], B.shape[3]
    Q0 = _square(Q0, n, "Q0")
    R0 = _square(R0, m, "R0")
    Xi = np.asarray(Xi, dtype=float)
    if Xi.shape == (n, n):
        xi_tv = False
    elif Xi.shape == A.shape:
        xi_tv = True
    else:
        raise ValueError(f"Xi must have shape ({n}, {n}) or {A.shape}, got {Xi.shape}")
    T = np.diff(t)
    exact = time_invariant_intervals(A, B, Xi if xi_tv else None)

    fine = {name: np.empty((N,) + shape) for name, shape in (
        ("Phi", (n, n)), ("Gamma", (n, m)), ("Qk", (n, n)), ("Mk", (n, m)), ("Rk", (m, m)),
        ("Wk", (n, n)), ("Vk", ()))}
    error = np.zeros(N)
    coarse_out = None
    ti = np.flatnonzero(exact)
    if ti.size:
        # one exponential per distinct (A, B, Xi, T): a plant at rest or an LTI plant needs one
        xi_k = Xi[ti, 0] if xi_tv else np.broadcast_to(Xi, (ti.size, n, n))
        keys = np.concatenate([A[ti, 0].reshape(ti.size, -1), B[ti, 0].reshape(ti.size, -1),
                               xi_k.reshape(ti.size, -1), T[ti, None]], axis=1)
        uniq, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.ravel()
        for u_idx, k0 in enumerate(first):
            k = ti[k0]
            vl = van_loan_integrals(A[k, 0], B[k, 0], Q0, R0, xi_k[k0], T[k])
            members = ti[inverse == u_idx]
            for name in INTEGRAL_NAMES:
                fine[name][members] = getattr(vl, name)[0]
    tv = np.flatnonzero(~exact)
    if tv.size:
        At, Bt, Xt = A[tv], B[tv], (Xi[tv] if xi_tv else Xi)
        steps = [(2 * j, 2 * j + 1, 2 * j + 2, 1.0 / s) for j in range(s)]
        f = _assemble(*_rk4(At, Bt, Xt, xi_tv, Q0, T[tv], steps), T[tv], R0, n)
        for name in INTEGRAL_NAMES:
            fine[name][tv] = f[name]
        if s >= 2:
            c = _assemble(*_rk4(At, Bt, Xt, xi_tv, Q0, T[tv], _coarse_steps(s)), T[tv], R0, n)
            error[tv] = _relative_error(f, c)
            coarse = {name: fine[name].copy() for name in INTEGRAL_NAMES}
            for name in INTEGRAL_NAMES:
                coarse[name][tv] = c[name]
            coarse_out = IntervalIntegrals(**{k: np.ascontiguousarray(v) for k, v in coarse.items()})
        else:
            error[tv] = np.nan  # one RK4 step per interval: nothing to compare with

    ii = IntervalIntegrals(**{k: np.ascontiguousarray(v) for k, v in fine.items()},
                           error=error, exact=exact, coarse=coarse_out)
    for name in INTEGRAL_NAMES:
        X = getattr(ii, name)
        if not np.all(np.isfinite(X)):
            raise NumericalError(f"design: interval integral {name} has non-finite entries")
        X.setflags(write=False)
    error.setflags(write=False)
    exact.setflags(write=False)
    return ii
