"""The expected continuous-time cost of the sampled-data loop (docs/mathematics.md 5.5)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NumericalError
from .common import _per_interval, _quiet, _readonly, _square, _sym
from .results import IntervalIntegrals, MomentResult

@_quiet
def cost_to_go(ii: IntervalIntegrals, L: ArrayLike, F0: ArrayLike) -> NDArray:
    """True deterministic cost-to-go of the sampled-data loop under state feedback ``du_k = -L_k dx_k``.

    ``X_N = F0``, ``X_k = [I; -L_k]' [[Q_k, M_k], [M_k', R_k]] [I; -L_k]
    + (Phi_k - Gamma_k L_k)' X_{k+1} (Phi_k - Gamma_k L_k)``: the cost (9)
    from ``dx(t_k)`` without noise is ``dx' X_k dx``.

    Parameters
    ----------
    ii : IntervalIntegrals
    L : array_like, shape (N, m, n)
    F0 : array_like, shape (n, n)

    Returns
    -------
    X : ndarray, shape (N+1, n, n)
        Symmetric. Equals the digital Riccati ``S`` when ``L`` is its gain.
    """
    L = np.asarray(L, dtype=float)
    N, n, m = ii.N, ii.n, ii.m
    if L.shape != (N, m, n):
        raise ValueError(f"L must have shape ({N}, {m}, {n}), got {L.shape}")
    Lt = np.swapaxes(L, 1, 2)
    Acl = ii.Phi - ii.Gamma @ L
    # stage weight [I; -L]' Omega [I; -L], vectorised over k
    MLt = ii.Mk @ L
    stage = ii.Qk - MLt - np.swapaxes(MLt, 1, 2) + Lt @ ii.Rk @ L
    X = np.empty((N + 1, n, n))
    Xk = _sym(_square(F0, n, "F0"))
    X[N] = Xk
    for k in range(N - 1, -1, -1):
        Xk = stage[k] + Acl[k].T @ Xk @ Acl[k]
        Xk = 0.5 * (Xk + Xk.T)
        X[k] = Xk
    if not np.all(np.isfinite(X)):
        raise NumericalError("design: the closed-loop cost-to-go recursion produced non-finite values")
    return X


@_quiet
def expected_cost_optimal(
    S: ArrayLike,
    L: ArrayLike,
    Lambda: ArrayLike,
    P: ArrayLike,
    Wk: ArrayLike,
    Vk: ArrayLike,
    Sigma0: ArrayLike,
    dx0_mean: ArrayLike,
) -> float:
    """Closed-form expected cost of the *digital* LQG design (docs/mathematics.md 5.5).

    ``E[J] = dxbar_0' S_0 dxbar_0 + tr(S_0 Sigma0)
    + sum_k [tr(S_{k+1} W_k) + tr(L_k' Lambda_k L_k P_k) + V_k]``.

    Valid only when ``L, S, Lambda`` come from :func:`digital_regulator` on the
    true interval integrals and ``P`` from :func:`one_step_predictor`.

    Parameters
    ----------
    S : array_like, shape (N+1, n, n)
    L : array_like, shape (N, m, n)
    Lambda : array_like, shape (N, m, m)
    P : array_like, shape (N+1, n, n)
    Wk : array_like, shape (N, n, n)
    Vk : array_like, shape (N,)
    Sigma0 : array_like, shape (n, n)
    dx0_mean : array_like, shape (n,)

    Returns
    -------
    float
    """
    S, L, Lam, P, Wk, Vk = (np.asarray(X, dtype=float) for X in (S, L, Lambda, P, Wk, Vk))
    Sigma0 = np.asarray(Sigma0, dtype=float)
    mu = np.asarray(dx0_mean, dtype=float)
    N = L.shape[0]
    total = mu @ S[0] @ mu + np.einsum("ij,ji->", S[0], Sigma0)
    total += np.einsum("kij,kji->", S[1:], Wk)
    LtLamL = np.swapaxes(L, 1, 2) @ Lam @ L
    total += np.einsum("kij,kji->", LtLamL, P[:N])
    total += Vk.sum()
    return float(total)


@_quiet
def expected_cost_moments(
    ii: IntervalIntegrals,
    L: ArrayLike,
    H: ArrayLike,
    C: ArrayLike,
    Theta: ArrayLike,
    Sigma0: ArrayLike,
    dx0_mean: ArrayLike,
    F0: ArrayLike,
    estimate_shift: tuple[int, ArrayLike] | None = None,
) -> MomentResult:
    """Expected cost (9) of the sampled-data LQG loop for *any* gains, by moment propagation.

    With ``z_k = (dx_k, e_k)``, ``e_k = dx_k - dxhat_k`` (docs/mathematics.md 5.5)::

        dx_{k+1} = (Phi_k - Gamma_k L_k) dx_k + Gamma_k L_k e_k + w_k
        e_{k+1}  = (Phi_k - H_k C_k) e_k + w_k - H_k v_k

    with ``cov w_k = W_k``, ``cov v_k = Theta_k``, ``E z_0 = (dx0_mean, 0)``
    and ``cov z_0 = [[Sigma0, Sigma0], [Sigma0, Sigma0]]`` (because
    ``dxhat_0 = dx0_mean``). The stage cost is
    ``E [dx; du]' [[Q_k, M_k], [M_k', R_k]] [dx; du] + V_k`` with
    ``du_k = -L_k (dx_k - e_k)``, plus the terminal ``E dx_N' F0 dx_N``.

    Parameters
    ----------
    ii : IntervalIntegrals
        The true interval integrals (docs/mathematics.md 5.1).
    L : array_like, shape (N, m, n)
        Regulator gains.
    H : array_like, shape (N, n, p)
        Predictor gains.
    C : array_like, shape (N, p, n)
    Theta : array_like, shape (p, p) or (N, p, p)
    Sigma0 : array_like, shape (n, n)
    dx0_mean : array_like, shape (n,)
    F0 : array_like, shape (n, n)
    estimate_shift : (int, array_like of shape (n,)), optional
        ``(k0, c)``: the nominal changes at ``t_{k0}`` (a hold law taking
        over) and both ``dx_{k0}`` and ``dxhat_{k0}`` gain ``c`` there
        (``e`` does not change); interval ``k0`` and the rest start from the
        shifted moments. The moments returned at ``k0`` are those before.

    Returns
    -------
    MomentResult
    """
    N, n, m = ii.N, ii.n, ii.m
    L = np.asarray(L, dtype=float)
    H = np.asarray(H, dtype=float)
    C = np.asarray(C, dtype=float)
    if L.shape != (N, m, n):
        raise ValueError(f"L must have shape ({N}, {m}, {n}), got {L.shape}")
    if C.ndim != 3 or C.shape[0] != N or C.shape[2] != n:
        raise ValueError(f"C must have shape ({N}, p, {n}), got {C.shape}")
    p = C.shape[1]
    if H.shape != (N, n, p):
        raise ValueError(f"H must have shape ({N}, {n}, {p}), got {H.shape}")
    Th = _per_interval(Theta, N, (p, p), "Theta")
    Sigma0 = _square(Sigma0, n, "Sigma0")
    F0 = _square(F0, n, "F0")
    mu0 = np.asarray(dx0_mean, dtype=float)
    if mu0.shape != (n,):
        raise ValueError(f"dx0_mean must have shape ({n},), got {mu0.shape}")

    n2 = 2 * n
    GL = ii.Gamma @ L
    F = np.zeros((N, n2, n2))
    F[:, :n, :n] = ii.Phi - GL
    F[:, :n, n:] = GL
    F[:, n:, n:] = ii.Phi - H @ C
    G = np.empty((N, n2, n2))
    W = ii.Wk
    G[:, :n, :n] = W
    G[:, :n, n:] = W
    G[:, n:, :n] = W
    G[:, n:, n:] = W + _sym(H @ Th @ np.swapaxes(H, 1, 2))
    Ft = np.swapaxes(F, 1, 2)

    X = np.empty((N + 1, n2, n2))
    mu = np.zeros((N + 1, n2))
    Sig0 = _sym(Sigma0)
    Xk = np.empty((n2, n2))
    Xk[:n, :n] = Sig0 + np.outer(mu0, mu0)
    Xk[:n, n:] = Sig0
    Xk[n:, :n] = Sig0
    Xk[n:, n:] = Sig0
    X[0] = Xk
    mu[0, :n] = mu0
    k0, shift = -1, None
    if estimate_shift is not None:
        k0, shift = int(estimate_shift[0]), np.zeros(n2)
        shift[:n] = np.asarray(estimate_shift[1], dtype=float)
        if not 0 <= k0 < N or not np.all(np.isfinite(shift)):
            raise ValueError(f"estimate_shift must be (k0, c) with 0 <= k0 < {N} and c finite, got {estimate_shift!r}")
    for k in range(N):  # the mean recursion (a matvec per step)
        mk = mu[k] + shift if k == k0 else mu[k]
        mu[k + 1] = F[k] @ mk
    Xs = X[:N].copy()  # the moments each interval starts from (shifted at k0)
    for k in range(N):
        if k == k0:  # E (z + c)(z + c)' with c = (shift, 0)
            Xk = Xk + np.outer(mu[k], shift) + np.outer(shift, mu[k]) + np.outer(shift, shift)
            Xs[k] = Xk
        Xk = F[k] @ Xk @ Ft[k] + G[k]
        Xk = 0.5 * (Xk + Xk.T)
        X[k + 1] = Xk
        if k + 1 < N:
            Xs[k + 1] = Xk
    mu_s = mu[:N].copy()
    if k0 >= 0:
        mu_s[k0] += shift

    # [dx; du] = T_k z_k,  T_k = [[I, 0], [-L_k, L_k]]
    T = np.zeros((N, n + m, n2))
    T[:, :n, :n] = np.eye(n)
    T[:, n:, :n] = -L
    T[:, n:, n:] = L
    Y = T @ Xs @ np.swapaxes(T, 1, 2)  # E [dx; du][dx; du]'
    Om = np.empty((N, n + m, n + m))
    Om[:, :n, :n] = ii.Qk
    Om[:, :n, n:] = ii.Mk
    Om[:, n:, :n] = np.swapaxes(ii.Mk, 1, 2)
    Om[:, n:, n:] = ii.Rk
    stage = np.einsum("kij,kji->k", Om, Y) + ii.Vk
    terminal = float(np.einsum("ij,ji->", F0, X[N, :n, :n]))
    if not (np.all(np.isfinite(stage)) and np.isfinite(terminal)):
        raise NumericalError("design: moment propagation produced non-finite values")
    du_mean = np.einsum("kij,kj->ki", T[:, n:, :], mu_s)
    res = MomentResult(
        cost=float(stage.sum() + terminal),
        stage_cost=stage,
        terminal_cost=terminal,
        dx_mean=np.ascontiguousarray(mu[:, :n]),
        dx_second_moment=np.ascontiguousarray(X[:, :n, :n]),
        error_second_moment=np.ascontiguousarray(X[:, n:, n:]),
        du_mean=du_mean,
        du_second_moment=np.ascontiguousarray(Y[:, n:, n:]),
    )
    _readonly(res.stage_cost, res.dx_mean, res.dx_second_moment, res.error_second_moment,
              res.du_mean, res.du_second_moment)
    return res
