"""The Kalman one-step-ahead predictor (docs/mathematics.md 5.3)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NumericalError
from .common import _first_ill, _not_pd, _pd_solve, _per_interval, _quiet, _square, _sym

@_quiet
def one_step_predictor(
    Phi: ArrayLike,
    C: ArrayLike,
    Wk: ArrayLike,
    Theta: ArrayLike,
    Sigma0: ArrayLike,
) -> tuple[NDArray, NDArray]:
    """The Kalman one-step-ahead predictor of docs/mathematics.md 5.3 (Joseph form).

    With ``P_0 = Sigma0``, for ``k = 0 .. N-1``::

        H_k     = Phi_k P_k C_k' (C_k P_k C_k' + Theta_k)^-1
        P_{k+1} = (Phi_k - H_k C_k) P_k (Phi_k - H_k C_k)' + H_k Theta_k H_k' + W_k

    Parameters
    ----------
    Phi : array_like, shape (N, n, n)
    C : array_like, shape (N, p, n)
        ``dg/dx`` at ``t_0 .. t_{N-1}``.
    Wk : array_like, shape (N, n, n)
        Discrete process-noise covariances.
    Theta : array_like, shape (p, p) or (N, p, p)
        Covariance of each sampled measurement error.
    Sigma0 : array_like, shape (n, n)
        Covariance of ``x(t_0)``.

    Returns
    -------
    H : ndarray, shape (N, n, p)
    P : ndarray, shape (N+1, n, n)
        Symmetrised each step; ``P_k = cov[dx_k - dxhat_k]``.

    Raises
    ------
    NumericalError
        If some innovation covariance ``C_k P_k C_k' + Theta_k`` is not
        positive definite (or has condition number above :data:`MAX_COND`);
        the message names ``k`` and the condition number.
    """
    Phi = np.asarray(Phi, dtype=float)
    N, n, _ = Phi.shape
    C = np.asarray(C, dtype=float)
    if C.ndim != 3 or C.shape[0] != N or C.shape[2] != n:
        raise ValueError(f"C must have shape ({N}, p, {n}), got {C.shape}")
    p = C.shape[1]
    Wk = _per_interval(Wk, N, (n, n), "Wk")
    Th = _per_interval(Theta, N, (p, p), "Theta")
    Sigma0 = _square(Sigma0, n, "Sigma0")

    H = np.empty((N, n, p))
    P = np.empty((N + 1, n, n))
    Sy_all = np.empty((N, p, p))
    Pk = _sym(Sigma0)
    P[0] = Pk
    for k in range(N):
        Ck, Ph = C[k], Phi[k]
        PC = Pk @ Ck.T
        Sy = Ck @ PC + Th[k]
        Sy = 0.5 * (Sy + Sy.T)
        Sy_all[k] = Sy
        HkT = _pd_solve(Sy, (Ph @ PC).T)  # H_k' = Sy^-1 C_k P_k Phi_k'
        if HkT is None:
            bad = _first_ill(Sy_all, np.arange(k + 1))
            kk = k if bad is None else bad
            raise _not_pd("predictor", "innovation covariance C_k P_k C_k' + Theta_k", kk, Sy_all[kk])
        Hk = HkT.T
        F = Ph - Hk @ Ck
        Pk = F @ Pk @ F.T + Hk @ Th[k] @ Hk.T + Wk[k]
        Pk = 0.5 * (Pk + Pk.T)
        H[k] = Hk
        P[k + 1] = Pk
    bad = _first_ill(Sy_all, np.arange(N))
    if bad is not None:
        raise _not_pd("predictor", "innovation covariance C_k P_k C_k' + Theta_k", bad, Sy_all[bad])
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(H))):
        raise NumericalError("predictor: the Riccati recursion produced non-finite values")
    return H, P
