"""The digital regulator: the cross-term Riccati recursion (docs/mathematics.md 5.2)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NumericalError
from .common import _first_ill, _not_pd, _pd_solve, _per_interval, _quiet, _square, _sym

@_quiet
def digital_regulator(
    Phi: ArrayLike,
    Gamma: ArrayLike,
    Qk: ArrayLike,
    Mk: ArrayLike,
    Rk: ArrayLike,
    F0: ArrayLike,
) -> tuple[NDArray, NDArray, NDArray]:
    """The digital (sampled-data) regulator: the cross-term Riccati recursion of docs/mathematics.md 5.2.

    With ``S_N = F0``, for ``k = N-1 .. 0``::

        Lambda_k = R_k + Gamma_k' S_{k+1} Gamma_k
        L_k      = Lambda_k^-1 (Gamma_k' S_{k+1} Phi_k + M_k')
        S_k      = Q_k + Phi_k' S_{k+1} Phi_k - (Phi_k' S_{k+1} Gamma_k + M_k) L_k

    ``Lambda_k`` is factored by Cholesky and ``L_k`` obtained by a solve;
    ``S_k`` is symmetrised each step. Also used for the ``discrete`` baseline
    with the weights of :func:`discrete_weights`.

    Parameters
    ----------
    Phi : array_like, shape (N, n, n)
    Gamma : array_like, shape (N, n, m)
    Qk : array_like, shape (N, n, n)
    Mk : array_like, shape (N, n, m)
    Rk : array_like, shape (N, m, m)
    F0 : array_like, shape (n, n)
        Terminal weight.

    Returns
    -------
    L : ndarray, shape (N, m, n)
        Applied gains, ``du_k = -L_k dx_k``.
    S : ndarray, shape (N+1, n, n)
        Riccati solution; ``dx' S_0 dx`` is the optimal deterministic cost.
    Lambda : ndarray, shape (N, m, m)

    Raises
    ------
    NumericalError
        If some ``Lambda_k`` is not positive definite or has condition number
        above :data:`MAX_COND`; the message names ``k`` and the condition number.
    """
    Phi = np.asarray(Phi, dtype=float)
    Gamma = np.asarray(Gamma, dtype=float)
    N, n, _ = Phi.shape
    m = Gamma.shape[2]
    Qk = _per_interval(Qk, N, (n, n), "Qk")
    Mk = _per_interval(Mk, N, (n, m), "Mk")
    Rk = _per_interval(Rk, N, (m, m), "Rk")
    F0 = _square(F0, n, "F0")

    L = np.empty((N, m, n))
    S = np.empty((N + 1, n, n))
    Lam = np.empty((N, m, m))
    Sk = _sym(F0)
    S[N] = Sk
    for k in range(N - 1, -1, -1):
        Ph, G = Phi[k], Gamma[k]
        SG = Sk @ G
        SPh = Sk @ Ph
        Lk = Rk[k] + G.T @ SG
        Lk = 0.5 * (Lk + Lk.T)
        Lam[k] = Lk
        rhs = G.T @ SPh + Mk[k].T  # (m, n) = (Phi' S Gamma + M)'
        Gk = _pd_solve(Lk, rhs)
        if Gk is None:
            bad = _first_ill(Lam, np.arange(N - 1, k - 1, -1))
            kk = k if bad is None else bad
            raise _not_pd("regulator", "Lambda_k", kk, Lam[kk])
        Sk = Qk[k] + Ph.T @ SPh - rhs.T @ Gk
        Sk = 0.5 * (Sk + Sk.T)
        L[k] = Gk
        S[k] = Sk
    bad = _first_ill(Lam, np.arange(N - 1, -1, -1))
    if bad is not None:
        raise _not_pd("regulator", "Lambda_k", bad, Lam[bad])
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(L))):
        raise NumericalError("regulator: the Riccati recursion produced non-finite values")
    return L, S, Lam
