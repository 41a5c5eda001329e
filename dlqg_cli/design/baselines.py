"""The two conventional designs dlqg compares against (SPEC 5.6): ``discrete`` and ``emulated``."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NumericalError
from .common import _check_grid, _not_pd, _pd_solve, _quiet, _square, _sym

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

    ``-dK/dt = K A0 + A0' K + Q0 - K B0 R0^-1 B0' K``, ``K(t_f) = F0``, is
    integrated backwards by classical RK4 on the same per-interval half-step
    grid as :func:`interval_integrals` (``A0, B0`` at the node, midpoint and
    node of interval ``k``'s row). ``K`` is continuous across ``t_k`` while
    ``A0, B0`` jump there with the input: the value reached at the start of
    interval ``k`` is the initial value for interval ``k-1``. The applied
    gain is ``R0^-1 B0(t_k+)' K(t_k)`` with ``B0(t_k+) = B[k, 0]``, the
    Jacobian under the input ``u_k`` the gain is applied with.

    Parameters
    ----------
    t_samples, t_grid, A, B, Q0, R0, substeps
        As for :func:`interval_integrals`.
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
        If ``R0`` is not positive definite or ``K`` becomes non-finite
        (finite escape time).
    """
    t, A, B, s = _check_grid(t_samples, t_grid, A, B, substeps)
    N, n, m = t.size - 1, A.shape[2], B.shape[3]
    Q0 = _square(Q0, n, "Q0")
    R0 = _sym(_square(R0, m, "R0"))
    F0 = _square(F0, n, "F0")
    R0inv = _pd_solve(R0, np.eye(m))
    if R0inv is None:
        raise _not_pd("emulated", "R0", None, R0)
    RinvBt = R0inv @ np.swapaxes(B, -1, -2)  # (N, 2s+1, m, n)
    # A - (1/2) B R0^-1 B' K is what the Riccati right-hand side needs; keep
    # A and half of B R0^-1 B' contiguous per grid point.
    hBRB = 0.5 * (B @ RinvBt)  # (N, 2s+1, n, n)
    Q0 = np.ascontiguousarray(Q0)
    dot = np.dot

    def r(K, Ai, hSi):
        # dK/dtau (tau = -t) = K A + A'K + Q0 - K S K = T + T' + Q0 with
        # T = K (A - S K / 2), S = B R0^-1 B' (K is symmetric).
        T = dot(K, Ai - dot(hSi, K))
        return T + T.T + Q0

    K = np.empty((N + 1, n, n))
    Kc = _sym(F0)
    K[N] = Kc
    hs = np.diff(t) / s
    for k in range(N - 1, -1, -1):
        h = hs[k]
        h2, h6 = 0.5 * h, h / 6.0
        Ak, hSk = A[k], hBRB[k]  # interval k's own row: the one-sided values at t_k and t_{k+1}
        for j in range(s - 1, -1, -1):
            # substep j of interval k, integrated from its end node 2j+2 down to its start 2j
            Ae, Am, As_ = Ak[2 * j + 2], Ak[2 * j + 1], Ak[2 * j]
            Se, Sm, Ss = hSk[2 * j + 2], hSk[2 * j + 1], hSk[2 * j]
            k1 = r(Kc, Ae, Se)
            k2 = r(Kc + h2 * k1, Am, Sm)
            k3 = r(Kc + h2 * k2, Am, Sm)
            k4 = r(Kc + h * k3, As_, Ss)
            Kc = Kc + h6 * (k1 + 2.0 * (k2 + k3) + k4)
        # every stage is symmetric in exact arithmetic; remove the round-off
        Kc = 0.5 * (Kc + Kc.T)
        if not np.all(np.isfinite(Kc)):
            raise NumericalError(
                f"emulated: the continuous Riccati solution K(t) blew up at k={k}: RK4 with "
                f"substeps={s} is unstable for this stiff equation (large F0, small R0), or Q0 "
                "or F0 is indefinite; increase substeps"
            )
        K[k] = Kc
    L = RinvBt[:, 0] @ K[:N]  # B at the start of interval k (input u_k), K continuous
    return L, K
