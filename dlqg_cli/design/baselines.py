"""The two conventional designs dlqg compares against (docs/mathematics.md 5.6): ``discrete`` and ``emulated``."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NumericalError
from .common import _check_grid, _not_pd, _pd_solve, _quiet, _square, _sym, expm_stack


def discrete_weights(
    t_samples: ArrayLike, Q0: ArrayLike, R0: ArrayLike
) -> tuple[NDArray, NDArray, NDArray]:
    """The sample-only weights of the ``discrete`` baseline (docs/mathematics.md 5.6).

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


def _norm1(X: NDArray) -> NDArray:
    return np.abs(X).sum(axis=-2).max(axis=-1)


def _magnus(Hs: NDArray, Hm: NDArray, He: NDArray, h: NDArray, lo: float = 0.0, hi: float = 1.0) -> NDArray:
    """4th-order Magnus exponent over the part ``[lo, hi]`` of steps of length ``h`` (leading axes)."""
    hp = ((hi - lo) * h)[..., None, None]
    G = []
    for c in _GAUSS:
        w0, wm, we = _lagrange(lo + (hi - lo) * c)
        G.append(w0 * Hs + wm * Hm + we * He)
    comm = G[1] @ G[0] - G[0] @ G[1]
    return 0.5 * hp * (G[0] + G[1]) + (np.sqrt(3.0) / 12.0) * hp * hp * comm


def _backward_transitions(Ham: NDArray, T: NDArray, s: int, ti: NDArray) -> list[NDArray]:
    """Per interval, the backward transition matrices of its steps in the order they apply.

    A time-invariant interval takes ``expm(-H T / r)`` ``r`` times; a time-varying one the
    Magnus exponentials of its substeps (a substep with ``|h H| > 2`` cut into pieces). Where
    the whole interval's exponent is small (``sum |h H| <= 2``) its substeps are multiplied
    into one matrix, so the sequential restarts run once per interval.
    """
    N = T.size
    steps: list[NDArray] = [np.empty(0)] * N
    ti_idx = np.flatnonzero(ti)
    if ti_idx.size:
        H0 = Ham[ti_idx, 0]
        r = np.maximum(1, np.ceil(T[ti_idx] * _norm1(H0) / _MAX_STEP_NORM)).astype(int)
        Psi = expm_stack(-(T[ti_idx] / r)[:, None, None] * H0)
        for i, k in enumerate(ti_idx):
            steps[k] = np.broadcast_to(Psi[i], (r[i],) + Psi.shape[1:])
    tv = np.flatnonzero(~ti)
    if tv.size:
        h = T[tv] / s
        Hs, Hm, He = Ham[tv, 0:-1:2], Ham[tv, 1::2], Ham[tv, 2::2]  # (K, s, 2n, 2n)
        nu = h[:, None] * np.maximum(np.maximum(_norm1(Hs), _norm1(Hm)), _norm1(He))  # (K, s)
        hh = np.broadcast_to(h[:, None], nu.shape)
        Psi = expm_stack(-_magnus(Hs, Hm, He, hh).reshape((-1,) + Hs.shape[2:])).reshape(Hs.shape)
        whole = nu.sum(axis=1) <= _MAX_STEP_NORM
        if np.any(whole):
            C = Psi[whole, -1]
            for j in range(s - 2, -1, -1):
                C = Psi[whole, j] @ C
            for i, k in enumerate(tv[whole]):
                steps[k] = C[i:i + 1]
        for i in np.flatnonzero(~whole):
            seq = []
            for j in range(s - 1, -1, -1):
                r = max(1, int(np.ceil(nu[i, j] / _MAX_STEP_NORM)))
                if r == 1:
                    seq.append(Psi[i, j])
                    continue
                pieces = [_magnus(Hs[i, j], Hm[i, j], He[i, j], h[i], q / r, (q + 1) / r) for q in range(r - 1, -1, -1)]
                seq.extend(expm_stack(-np.array(pieces)))
            steps[tv[i]] = np.array(seq)
    return steps


#: Magnus steps per interval the emulated Riccati aims at on a fine Jacobian grid.
EMULATED_STEPS = 10


def emulated_stride(substeps: int) -> int:
    """Every how many points of the Jacobian grid the emulated Riccati steps (``grid_step``).

    The Magnus exponentials of the emulated Riccati are far more accurate per step than RK4
    (1e-9 at 10 steps on the paper's case): a grid of ``substeps`` finer than twice
    :data:`EMULATED_STEPS` per interval is thinned to about that many steps, where the stride
    divides ``substeps`` (the sequential backward pass costs per step); else every point.
    """
    s = int(substeps)
    return s // EMULATED_STEPS if s >= 2 * EMULATED_STEPS and s % (s // EMULATED_STEPS) == 0 else 1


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
    """Athans' continuous-time LQR sampled at ``t_k``: the ``emulated`` baseline (docs/mathematics.md 5.6).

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

    steps = _backward_transitions(Ham, T, s, ti)

    # one restart K = Y X^-1 per step (modified Davison-Maki)
    K = np.empty((N + 1, n, n))
    Kc = _sym(F0)
    K[N] = Kc
    for k in range(N - 1, -1, -1):
        for P in steps[k]:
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
        K[k] = Kc
    L = RinvBt[:, 0] @ K[:N]  # B at the start of interval k (input u_k), K continuous
    return L, K
