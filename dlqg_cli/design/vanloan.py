"""Exact interval integrals of a time-invariant interval by block matrix exponentials (Van Loan 1978).

For constant ``A, B, Q0, R0, Xi`` on an interval of length ``T`` the
integrals of docs/mathematics.md 5.1 are blocks of matrix exponentials, as MATLAB's
``lqrd`` (regulator weights) and ``kalmd`` (process noise) compute them.
With ``Ab = [[A, B], [0, 0]]`` (``(n+m) x (n+m)``):

* ``expm(Ab T) = [[Phi, Gamma], [0, I]]``;
* ``expm([[-Ab', Qb], [0, Ab]] T) = [[., E12], [0, E22]]`` with
  ``Qb = blkdiag(Q0, R0)`` gives ``[[Q, M], [M', R]] = E22' E12``;
* ``expm([[-A, Xi], [0, A']] T) = [[., G12], [0, G22]]`` gives
  ``W = G22' G12 = int_0^T e^{A s} Xi e^{A' s} ds``;
* ``expm([[-A', I, 0], [0, -A', Q0], [0, 0, A]] T)``, top-right block ``H13``
  and bottom-right ``e^{A T}``, gives ``e^{A' T} H13 = int_0^T int_0^t
  e^{A' s} Q0 e^{A s} ds dt``, whose trace against ``Xi`` is
  ``V = int_0^T tr(Q0 W(t)) dt`` (Van Loan's Theorem 1, double integral).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import expm

from .results import IntervalIntegrals

__all__ = ["van_loan_integrals"]


def van_loan_integrals(
    A: ArrayLike, B: ArrayLike, Q0: ArrayLike, R0: ArrayLike, Xi: ArrayLike, T: ArrayLike
) -> IntervalIntegrals:
    """``Phi, Gamma, Q_k, M_k, R_k, W_k, V_k`` of time-invariant intervals, exact to round-off.

    Parameters
    ----------
    A : array_like, shape (n, n)
        ``df/dx``, constant on the interval.
    B : array_like, shape (n, m)
        ``df/du``, constant on the interval.
    Q0 : array_like, shape (n, n)
    R0 : array_like, shape (m, m)
    Xi : array_like, shape (n, n)
        Process-noise intensity.
    T : float or array_like, shape (K,)
        Interval length(s).

    Returns
    -------
    IntervalIntegrals
        One entry per interval length (``N = K``, or 1 for a scalar ``T``);
        ``Qk``, ``Rk``, ``Wk`` symmetric, ``error`` zero (exact), ``exact``
        all true.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = B.shape
    if A.shape != (n, n):
        raise ValueError(f"A must have shape ({n}, {n}), got {A.shape}")
    Q0 = np.asarray(Q0, dtype=float)
    R0 = np.asarray(R0, dtype=float)
    Xi = np.asarray(Xi, dtype=float)
    for name, X, k in (("Q0", Q0, n), ("R0", R0, m), ("Xi", Xi, n)):
        if X.shape != (k, k):
            raise ValueError(f"{name} must have shape ({k}, {k}), got {X.shape}")
    T = np.atleast_1d(np.asarray(T, dtype=float))
    if T.ndim != 1 or not np.all(T > 0):
        raise ValueError("T must be a positive number or a 1-d array of them")
    Tc = T[:, None, None]
    K, nm = T.size, n + m

    Ab = np.zeros((nm, nm))
    Ab[:n, :n], Ab[:n, n:] = A, B
    E = expm(Ab * Tc)  # (K, nm, nm)
    Phi, Gamma = E[:, :n, :n], E[:, :n, n:]

    Qb = np.zeros((nm, nm))
    Qb[:n, :n], Qb[n:, n:] = Q0, R0
    C1 = np.zeros((2 * nm, 2 * nm))
    C1[:nm, :nm], C1[:nm, nm:], C1[nm:, nm:] = -Ab.T, Qb, Ab
    E1 = expm(C1 * Tc)
    Om = (np.swapaxes(E1[:, nm:, nm:], 1, 2) @ E1[:, :nm, nm:])
    Om = 0.5 * (Om + np.swapaxes(Om, 1, 2))

    C2 = np.zeros((2 * n, 2 * n))
    C2[:n, :n], C2[:n, n:], C2[n:, n:] = -A, Xi, A.T
    E2 = expm(C2 * Tc)
    W = (np.swapaxes(E2[:, n:, n:], 1, 2) @ E2[:, :n, n:])
    W = 0.5 * (W + np.swapaxes(W, 1, 2))

    C3 = np.zeros((3 * n, 3 * n))
    C3[:n, :n], C3[:n, n:2 * n] = -A.T, np.eye(n)
    C3[n:2 * n, n:2 * n], C3[n:2 * n, 2 * n:], C3[2 * n:, 2 * n:] = -A.T, Q0, A
    E3 = expm(C3 * Tc)
    QQ = np.swapaxes(E3[:, 2 * n:, 2 * n:], 1, 2) @ E3[:, :n, 2 * n:]  # int int e^{A's} Q0 e^{As}
    V = np.einsum("ij,kji->k", Xi, QQ)

    out = IntervalIntegrals(
        Phi=np.ascontiguousarray(Phi), Gamma=np.ascontiguousarray(Gamma),
        Qk=np.ascontiguousarray(Om[:, :n, :n]), Mk=np.ascontiguousarray(Om[:, :n, n:]),
        Rk=np.ascontiguousarray(Om[:, n:, n:]), Wk=W, Vk=V,
        error=np.zeros(K), exact=np.ones(K, dtype=bool),
    )
    return out
