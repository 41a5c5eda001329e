"""The two conventional designs dlqg compares against (SPEC 5.6): ``discrete`` and ``emulated``."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NumericalError
from .common import _check_grid, _not_pd, _pd_solve, _quiet, _square, _sym, expm_stack


def discrete_weights(
    t_samples: ArrayLike, Q0: ArrayLike, R0: ArrayLike
) -> tuple[NDArray, NDArray, NDArray]:
    """The sample-only weights of the ``discrete`` baseline (SPEC 5.6).

    Parameters
    ----------
    t_samples : array_like, shape (N+1,)
    Q0 : array_like, shape (n, n)
    R0 : array_like, shape (m, m)

    Returns
    -------
    Qd : ndarray, shape (N, n, n)
        ``Q0 T_k``.
    Md : ndarray, shape (N, n, m)
        Zero.
    Rd : ndarray, shape (N, m, m)
        ``R0 T_k``.
    """
    T = np.diff(np.asarray(t_samples, dtype=float))[:, None, None]
    Q0 = np.asarray(Q0, dtype=float)
    R0 = np.asarray(R0, dtype=float)
    return T * Q0, np.zeros((T.shape[0], Q0.shape[0], R0.shape[0])), T * R0


#: Largest 1-norm of a Hamiltonian exponent ``h H`` per step: keeps each step's
#: transition matrix within ``e^2`` of the identity, so forming ``K = Y X^-1``
#: after every step loses no accuracy (the modified Davison-Maki scheme).
_MAX_STEP_NORM = 2.0

# 4th-order Magnus with two Gauss points on [0, 1]
_GAUSS = (0.5 - np.sqrt(3.0) / 6.0, 0.5 + np.sqrt(3.0) / 6.0)


def _lagrange(c):
    """Weights of the quadratic through the node (0), midpoint (1/2) and node (1) at ``c``."""
    return (2 * c - 1) * (c - 1), 4 * c * (1 - c), c * (2 * c - 1)


def _hamiltonian(A: NDArray, S: NDArray, Q0: NDArray) -> NDArray:
    """``[[A, -S], [-Q0, -A']]`` over leading axes: the forward flow of ``[X; Y]`` with ``K = Y X^-1``."""
    n = A.shape[-1]
    H = np.empty(A.shape[:-2] + (2 * n, 2 * n))
    H[..., :n, :n] = A
    H[..., :n, n:] = -S
    H[..., n:, :n] = -Q0
    H[..., n:, n:] = -np.swapaxes(A, -1, -2)
    return H


@_quiet
def emulated_gains(
    t_samples: ArrayLike,
    t_grid: ArrayLike,
    A: ArrayLike,
    B: ArrayLike,
    Q0: ArrayLike,
    R0: ArrayLike,
    F0: ArrayLike,
    substeps: int,
) -> tuple[NDArray, NDArray]:
    """Athans' continuous-time LQR sampled at ``t_k``: the ``emulated`` baseline (SPEC 5.6).

    ``-dK/dt = K A0 + A0' K + Q0 - K S K``, ``S = B0 R0^-1 B0'``,
    ``K(t_f) = F0``, is solved backwards through its Hamiltonian: ``K = Y
    X^-1`` where ``d[X; Y]/dt = H [X; Y]``, ``H = [[A0, -S], [-Q0, -A0']]``.
    Each step maps ``[I; K(t_b)]`` to ``[X; Y]`` at ``t_a < t_b`` by the
    exponential of the step's 4th-order Magnus exponent (two Gauss points of
    the quadratic through ``H`` at the node, midpoint and node of the grid)
    and restarts from ``K(t_a) = Y X^-1``. A time-invariant interval (equal
    ``A0, B0`` over its grid) takes the exact exponential of ``H T`` instead.
    The exponential of a Hamiltonian is the exact flow of a Riccati equation
    near the true one, so ``K`` stays bounded wherever the continuous solution
    exists, however stiff (large ``F0``, small ``R0``): steps are only cut
    (into equal pieces) until ``|h H|_1 <= 2``, for accuracy of ``Y X^-1``.

    ``K`` is continuous across ``t_k`` while ``A0, B0`` jump there with the
    input: the value reached at the start of interval ``k`` is the initial
    value for interval ``k-1``. The applied gain is ``R0^-1 B0(t_k+)' K(t_k)``
    with ``B0(t_k+) = B[k, 0]``, the Jacobian under the input ``u_k`` the gain
    is applied with.

    Parameters
    ----------
    t_samples, t_grid, A, B, Q0, R0, substeps
        As for :func:`~dlqg_cli.design.interval_integrals`.
    F0 : array_like, shape (n, n)
        Terminal weight.

    Returns
    -------
    L : ndarray, shape (N, m, n)
        Gains at ``t_0 .. t_{N-1}``.
    K : ndarray, shape (N+1, n, n)
        ``K(t_k)``, symmetric.

    Raises
    ------
    NumericalError
        If ``R0`` is not positive definite or ``K`` becomes non-finite (a
        finite escape time: possible only for indefinite ``Q0`` or ``F0``).
    """
    from .integrals import time_invariant_intervals

    t, A, B, s = _check_grid(t_samples, t_grid, A, B, substeps)
    N, n, m = t.size - 1, A.shape[2], B.shape[3]
    Q0 = _sym(_square(Q0, n, "Q0"))
    R0 = _sym(_square(R0, m, "R0"))
    F0 = _square(F0, n, "F0")
    R0inv = _pd_solve(R0, np.eye(m))
    if R0inv is None:
        raise _not_pd("emulated", "R0", None, R0)
    RinvBt = R0inv @ np.swapaxes(B, -1, -2)  # (N, 2s+1, m, n)
    Ham = _hamiltonian(A, _sym(B @ RinvBt), Q0)  # (N, 2s+1, 2n, 2n)
    T = np.diff(t)
    ti = time_invariant_intervals(A, B)

    # Every step's exponent, in the backward order they are applied: interval k from N-1 down,
    # its substeps (or its single exact step) from the last down, each cut into r equal pieces.
    exponents: list[NDArray] = []
    owner: list[int] = []  # the interval each piece belongs to
    for k in range(N - 1, -1, -1):
        if ti[k]:
            H0 = Ham[k, 0]
            r = max(1, int(np.ceil(T[k] * np.abs(H0).sum(axis=0).max() / _MAX_STEP_NORM)))
            exponents += [(T[k] / r) * H0] * r
            owner += [k] * r
            continue
        h = T[k] / s
        for j in range(s - 1, -1, -1):
            Hs, Hm, He = Ham[k, 2 * j], Ham[k, 2 * j + 1], Ham[k, 2 * j + 2]
            nrm = h * max(np.abs(X).sum(axis=0).max() for X in (Hs, Hm, He))
            r = max(1, int(np.ceil(nrm / _MAX_STEP_NORM)))
            hp = h / r
            for i in range(r - 1, -1, -1):
                G = []
                for c in _GAUSS:
                    w0, wm, we = _lagrange((i + c) / r)
                    G.append(w0 * Hs + wm * Hm + we * He)
                comm = G[1] @ G[0] - G[0] @ G[1]
                exponents.append(0.5 * hp * (G[0] + G[1]) + (np.sqrt(3.0) / 12.0) * hp * hp * comm)
                owner.append(k)
    Psi = expm_stack(-np.array(exponents))  # backward transitions, t_b -> t_a

    K = np.empty((N + 1, n, n))
    Kc = _sym(F0)
    K[N] = Kc
    for idx, k in enumerate(owner):
        P = Psi[idx]
        X = P[:n, :n] + P[:n, n:] @ Kc
        Y = P[n:, :n] + P[n:, n:] @ Kc
        try:
            Kc = np.linalg.solve(X.T, Y.T).T
        except np.linalg.LinAlgError:
            Kc = np.full((n, n), np.nan)
        Kc = 0.5 * (Kc + Kc.T)
        if not np.all(np.isfinite(Kc)):
            raise NumericalError(
                f"emulated: the continuous Riccati solution K(t) has no finite value at k={k} "
                "(a finite escape time: Q0 or F0 indefinite)"
            )
        if idx + 1 == len(owner) or owner[idx + 1] != k:
            K[k] = Kc
    L = RinvBt[:, 0] @ K[:N]  # B at the start of interval k (input u_k), K continuous
    return L, K
