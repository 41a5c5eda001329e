"""The controller computer's timing: computation delay, the current estimator, any sampling instants.

Semantics (docs/mathematics.md 5.8). The plant is sampled at ``t_0 < t_1 <
... < t_N`` (any spacing, ``T_k = t_{k+1} - t_k``). The input computed at
sample ``k`` reaches the plant at ``t_k + tau`` (``0 <= tau < min T_k``, the
computation time) and is held until ``t_{k+1} + tau``; on ``[t_0, t_0 +
tau)`` the deviation input is zero (``du_{-1} = 0``). On interval ``k`` the
plant therefore sees ``du_{k-1}`` on ``[t_k, t_k + tau)`` and ``du_k`` on
``[t_k + tau, t_{k+1})``::

    dx_{k+1} = Phi_k dx_k + Gamma1_k du_{k-1} + Gamma2_k du_k + w_k

and the continuous cost (9) over the interval is the quadratic form
``v' Omega_k v`` in ``v = (dx_k, du_{k-1}, du_k)`` plus ``V_k`` (the noise).
The regulator is the cross-term Riccati recursion of the augmented state
``z_k = (dx_k, du_{k-1})`` (:func:`delayed_regulator`), ``du_k = -Lx_k dxhat
- Lu_k du_{k-1}``, applied to

* ``"predictor"``: ``dxhat = dxhat_{k|k-1}``, from ``y_0 .. y_{k-1}``;
* ``"current"``: ``dxhat = dxhat_{k|k}``, from ``y_0 .. y_k`` (update with
  ``y_k``, compute ``u_k``, then predict).

Interval integrals for ``tau > 0`` come from the *switching grid*
``t_0, t_0 + tau, t_1, t_1 + tau, ..., t_{N-1} + tau, t_N``
(:func:`switching_instants`): ``2N`` sub-intervals, sub-interval ``2k`` is
``[t_k, t_k + tau]`` and ``2k+1`` is ``[t_k + tau, t_{k+1}]``. The nominal
input switches at ``t_k + tau``, so ``A0`` and ``B0`` jump there for a
nonlinear plant: their one-sided values are needed and no interpolation over
a sampling interval's grid can supply them. Time-varying Jacobians are
therefore given on the switching grid's per-sub-interval half-step grid
(:func:`switching_grid`, shape ``(2N, 2s+1)``; row ``2k`` with the nominal
input ``u0_{k-1}``, row ``2k+1`` with ``u0_k``), and each sub-interval is
one "interval" of :func:`~.integrals.interval_integrals`: exact by Van Loan
where time-invariant, else RK4 with the step-doubling error estimate. The
sub-interval integrals are then composed exactly (:func:`compose_split`).
Jacobians on the sampling intervals' grid (shape ``(N, 2s+1)``) are
accepted only where every interval is time-invariant (an LTI plant, a plant
at rest): then every sub-interval has the same constant Jacobians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NumericalError
from ..methods import ESTIMATORS  # the estimators a compensator can use (docs/mathematics.md 5.8)
from .common import _check_psd, _pd_solve, _per_interval, _quiet, _readonly, _square, _sym
from .integrals import interval_integrals, time_invariant_intervals
from .regulator import digital_regulator
from .results import IntervalIntegrals, MomentResult

__all__ = [
    "ESTIMATORS",
    "TimingIntegrals",
    "check_delay",
    "switching_instants",
    "switching_grid",
    "compose_split",
    "timing_integrals",
    "delayed_regulator",
    "current_filter",
    "expected_cost_timing",
    "expected_cost_timing_closed",
]



@dataclass(frozen=True, eq=False)
class TimingIntegrals:
    """The sampled-data problem of each interval for a computation delay ``tau`` (docs/mathematics.md 5.8).

    Attributes
    ----------
    delay : float
        ``tau``, seconds.
    Phi : ndarray, shape (N, n, n)
        ``Phi(t_{k+1}, t_k)`` (independent of ``tau``).
    Gamma1 : ndarray, shape (N, n, m)
        Response at ``t_{k+1}`` to a unit ``du_{k-1}`` held on ``[t_k, t_k + tau)``
        (zero for ``tau = 0``).
    Gamma2 : ndarray, shape (N, n, m)
        Response at ``t_{k+1}`` to a unit ``du_k`` held on ``[t_k + tau, t_{k+1})``.
    Omega : ndarray, shape (N, n + 2m, n + 2m)
        The cost (9) over interval ``k`` as ``v' Omega_k v``, ``v = (dx_k, du_{k-1},
        du_k)``, symmetric (``Q0`` on the state throughout, ``R0`` on the input applied).
    Wk : ndarray, shape (N, n, n)
        Discrete process-noise covariance (independent of ``tau``).
    Vk : ndarray, shape (N,)
        Expected cost of the noise within the interval (independent of ``tau``).
    error : ndarray, shape (N,)
        Estimated relative error of each interval's integrals: the larger of its
        sub-intervals' (:attr:`IntervalIntegrals.error`).
    exact : ndarray of bool, shape (N,)
        Both sub-intervals time-invariant (Van Loan, exact to round-off).
    sub : IntervalIntegrals or None
        The ``2N`` sub-interval integrals behind these (``None`` for ``tau = 0``,
        where the sampling intervals' integrals are used as they are).
    coarse : TimingIntegrals or None
        The same from RK4 with twice the step (step doubling); ``None`` when exact.
    """

    delay: float
    Phi: NDArray
    Gamma1: NDArray
    Gamma2: NDArray
    Omega: NDArray
    Wk: NDArray
    Vk: NDArray
    error: NDArray | None = None
    exact: NDArray | None = None
    sub: IntervalIntegrals | None = None
    coarse: "TimingIntegrals | None" = None

    @property
    def N(self) -> int:
        return self.Phi.shape[0]

    @property
    def n(self) -> int:
        return self.Phi.shape[1]

    @property
    def m(self) -> int:
        return self.Gamma2.shape[2]

    def augmented(self) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
        """The problem in the state ``z_k = (dx_k, du_{k-1})``: ``Abar, Bbar, Qz, Mz, Rz``.

        ``z_{k+1} = Abar_k z_k + Bbar_k du_k + (w_k, 0)`` with ``Abar_k = [[Phi_k,
        Gamma1_k], [0, 0]]``, ``Bbar_k = [[Gamma2_k], [I]]``; the stage cost is
        ``[z; du]' [[Qz, Mz], [Mz', Rz]] [z; du]`` (the blocks of ``Omega_k``).
        Shapes ``(N, n+m, n+m)``, ``(N, n+m, m)``, ``(N, n+m, n+m)``, ``(N, n+m, m)``,
        ``(N, m, m)``.
        """
        N, n, m = self.N, self.n, self.m
        nz = n + m
        Ab = np.zeros((N, nz, nz))
        Ab[:, :n, :n] = self.Phi
        Ab[:, :n, n:] = self.Gamma1
        Bb = np.zeros((N, nz, m))
        Bb[:, :n] = self.Gamma2
        Bb[:, n:] = np.eye(m)
        Om = self.Omega
        return Ab, Bb, Om[:, :nz, :nz], Om[:, :nz, nz:], Om[:, nz:, nz:]

    def whole(self) -> IntervalIntegrals:
        """The integrals of 5.1 for one input held over the whole interval (``du_{k-1} = du_k``).

        ``Gamma = Gamma1 + Gamma2`` and the blocks of ``Omega`` summed over both
        inputs: what the structure analysis and anything else that reads
        :attr:`Design.integrals` take as the sampled plant.
        """
        n, m = self.n, self.m
        Om = self.Omega
        x, u1, u2 = slice(0, n), slice(n, n + m), slice(n + m, n + 2 * m)
        R = Om[:, u1, u1] + Om[:, u2, u2] + Om[:, u1, u2] + Om[:, u2, u1]
        return IntervalIntegrals(
            Phi=self.Phi, Gamma=self.Gamma1 + self.Gamma2, Qk=Om[:, x, x],
            Mk=Om[:, x, u1] + Om[:, x, u2], Rk=_sym(R), Wk=self.Wk, Vk=self.Vk,
            error=self.error, exact=self.exact,
            coarse=None if self.coarse is None else self.coarse.whole(),
        )


# --------------------------------------------------------------------------- grids
def check_delay(t_samples: ArrayLike, delay: float) -> float:
    """``delay`` as a float, checked ``0 <= delay < min T_k``; ``ValueError`` naming ``delay`` otherwise."""
    try:
        tau = float(delay)
    except (TypeError, ValueError):
        raise ValueError(f"delay must be a number of seconds, got {delay!r}") from None
    T = np.diff(np.asarray(t_samples, dtype=float))
    if T.size == 0 or not np.all(T > 0):  # the instants' error, not the delay's
        raise ValueError("t_samples must be strictly increasing with at least two entries")
    Tmin = float(T.min())
    if not (np.isfinite(tau) and 0.0 <= tau < Tmin):
        raise ValueError(f"delay = {tau:g} s must satisfy 0 <= delay < the shortest sampling interval "
                         f"({Tmin:g} s)")
    return tau


def switching_instants(t_samples: ArrayLike, delay: float) -> NDArray:
    """``t_0, t_0 + tau, t_1, t_1 + tau, ..., t_{N-1} + tau, t_N``, shape (2N+1,), for ``tau > 0``.

    The ends of the ``2N`` sub-intervals: the plant's input switches at the odd entries.
    """
    t = np.asarray(t_samples, dtype=float)
    tau = check_delay(t, delay)
    if tau == 0.0:
        raise ValueError("delay = 0 has no switching grid: the input switches at the samples")
    out = np.empty(2 * t.size - 1)
    out[0::2] = t
    out[1::2] = t[:-1] + tau
    return out


def switching_grid(t_samples: ArrayLike, delay: float, substeps: int) -> NDArray:
    """The per-sub-interval half-step grid of the switching grid, shape (2N, 2*substeps + 1).

    Row ``j`` is ``t'_j + (t'_{j+1} - t'_j) * (0, 1/2, 1, ..., s) / s`` for the
    :func:`switching_instants` ``t'``: where the linearize stage evaluates the
    Jacobians for a delayed design (row ``2k`` with the nominal input ``u0_{k-1}``,
    row ``2k+1`` with ``u0_k``).
    """
    ts = switching_instants(t_samples, delay)
    s = int(substeps)
    frac = np.arange(2 * s + 1) / (2 * s)
    return ts[:-1, None] + np.diff(ts)[:, None] * frac


# --------------------------------------------------------------------------- integrals
def _from_whole(ii: IntervalIntegrals) -> TimingIntegrals:
    """``tau = 0``: ``Gamma1 = 0``, ``Gamma2 = Gamma`` and ``Omega`` without ``du_{k-1}``."""
    N, n, m = ii.N, ii.n, ii.m
    Om = np.zeros((N, n + 2 * m, n + 2 * m))
    x, u2 = slice(0, n), slice(n + m, n + 2 * m)
    Om[:, x, x] = ii.Qk
    Om[:, x, u2] = ii.Mk
    Om[:, u2, x] = np.swapaxes(ii.Mk, 1, 2)
    Om[:, u2, u2] = ii.Rk
    return TimingIntegrals(
        delay=0.0, Phi=ii.Phi, Gamma1=np.zeros((N, n, m)), Gamma2=ii.Gamma, Omega=Om,
        Wk=ii.Wk, Vk=ii.Vk, error=ii.error, exact=ii.exact, sub=None,
        coarse=None if ii.coarse is None else _from_whole(ii.coarse),
    )


def compose_split(sub: IntervalIntegrals, delay: float) -> TimingIntegrals:
    """Compose the ``2N`` sub-interval integrals into each interval's :class:`TimingIntegrals`.

    With ``a = 2k`` (``[t_k, t_k + tau]``, input ``du_{k-1}``) and ``b = 2k+1``
    (``[t_k + tau, t_{k+1}]``, input ``du_k``), and ``dx(t_k + tau) = Phi_a dx_k +
    Gamma_a du_{k-1}``::

        Phi_k    = Phi_b Phi_a,   Gamma1_k = Phi_b Gamma_a,   Gamma2_k = Gamma_b
        Omega_k  = Ea' [[Q_a, M_a], [M_a', R_a]] Ea + Eb' [[Q_b, M_b], [M_b', R_b]] Eb
                   Ea = [[I, 0, 0], [0, I, 0]],  Eb = [[Phi_a, Gamma_a, 0], [0, 0, I]]
        W_k      = Phi_b W_a Phi_b' + W_b
        V_k      = V_a + V_b + tr(Q_b W_a)

    (the last because on ``b`` the noise state is ``Phi_b(t) w_a + w_b(t)``, ``w_a``
    independent of ``w_b``). All exact: no error is added to the sub-intervals'.
    """
    Ns = sub.N
    if Ns % 2:
        raise ValueError(f"sub-interval integrals must come in pairs, got {Ns}")
    N, n, m = Ns // 2, sub.n, sub.m
    a, b = slice(0, None, 2), slice(1, None, 2)
    Pa, Ga, Pb, Gb = sub.Phi[a], sub.Gamma[a], sub.Phi[b], sub.Gamma[b]
    d = n + 2 * m
    Om = np.zeros((N, d, d))
    # sub-interval a in (dx_k, du_{k-1})
    Om[:, :n, :n] += sub.Qk[a]
    Om[:, :n, n:n + m] += sub.Mk[a]
    Om[:, n:n + m, :n] += np.swapaxes(sub.Mk[a], 1, 2)
    Om[:, n:n + m, n:n + m] += sub.Rk[a]
    # sub-interval b in (dx(t_k + tau), du_k), mapped by Eb
    Eb = np.zeros((N, n + m, d))
    Eb[:, :n, :n] = Pa
    Eb[:, :n, n:n + m] = Ga
    Eb[:, n:, n + m:] = np.eye(m)
    Omb = np.empty((N, n + m, n + m))
    Omb[:, :n, :n] = sub.Qk[b]
    Omb[:, :n, n:] = sub.Mk[b]
    Omb[:, n:, :n] = np.swapaxes(sub.Mk[b], 1, 2)
    Omb[:, n:, n:] = sub.Rk[b]
    Om += np.swapaxes(Eb, 1, 2) @ Omb @ Eb
    W = _sym(Pb @ sub.Wk[a] @ np.swapaxes(Pb, 1, 2) + sub.Wk[b])
    V = sub.Vk[a] + sub.Vk[b] + np.einsum("kij,kji->k", sub.Qk[b], sub.Wk[a])
    err = None if sub.error is None else np.maximum(sub.error[a], sub.error[b])
    exact = None if sub.exact is None else sub.exact[a] & sub.exact[b]
    out = TimingIntegrals(
        delay=float(delay), Phi=np.ascontiguousarray(Pb @ Pa), Gamma1=np.ascontiguousarray(Pb @ Ga),
        Gamma2=np.ascontiguousarray(Gb), Omega=_sym(Om), Wk=W, Vk=V, error=err, exact=exact, sub=sub,
        coarse=None if sub.coarse is None else compose_split(sub.coarse, delay),
    )
    for name in ("Phi", "Gamma1", "Gamma2", "Omega", "Wk", "Vk"):
        X = getattr(out, name)
        if not np.all(np.isfinite(X)):
            raise NumericalError(f"design: interval integral {name} has non-finite entries")
        X.setflags(write=False)
    return out


def timing_integrals(
    t_samples: ArrayLike,
    delay: float,
    t_grid: ArrayLike,
    A: ArrayLike,
    B: ArrayLike,
    Q0: ArrayLike,
    R0: ArrayLike,
    Xi: ArrayLike,
    substeps: int,
    *,
    integrals: IntervalIntegrals | None = None,
) -> TimingIntegrals:
    """The interval integrals for the computation delay ``delay`` (module docstring).

    Parameters
    ----------
    t_samples : array_like, shape (N+1,)
    delay : float
        ``0 <= delay < min T_k``.
    t_grid : array_like, shape (N, 2s+1) or, for ``delay > 0``, (2N, 2s+1)
        The sampling intervals' half-step grid, or the switching grid's
        (:func:`switching_grid`). The former only where every interval is
        time-invariant when ``delay > 0``.
    A, B, Xi : array_like
        On ``t_grid`` (shapes as for :func:`~.integrals.interval_integrals`);
        ``Xi`` may also be constant ``(n, n)``.
    Q0, R0, substeps
        As for :func:`~.integrals.interval_integrals`.
    integrals : IntervalIntegrals, optional
        Precomputed :func:`~.integrals.interval_integrals` of the same grid (``N``
        intervals for ``delay = 0``, the ``2N`` sub-intervals otherwise).

    Returns
    -------
    TimingIntegrals

    Raises
    ------
    ValueError
        ``delay`` out of range (the message names ``delay``), shapes inconsistent, or
        time-varying Jacobians given on the sampling intervals' grid with ``delay > 0``.
    """
    t = np.asarray(t_samples, dtype=float)
    tau = check_delay(t, delay)
    N = t.size - 1
    if tau == 0.0:
        ii = integrals if integrals is not None else interval_integrals(t, t_grid, A, B, Q0, R0, Xi, substeps)
        if ii.N != N:
            raise ValueError(f"integrals are for N={ii.N} intervals, t_samples has {N}")
        return _from_whole(ii)
    ts = switching_instants(t, tau)
    if integrals is not None:
        if integrals.N != 2 * N:
            raise ValueError(f"with delay > 0 the integrals must be of the {2 * N} sub-intervals of the "
                             f"switching grid, got {integrals.N}")
        return compose_split(integrals, tau)
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    Xi = np.asarray(Xi, dtype=float)
    tg = np.asarray(t_grid, dtype=float)
    if A.ndim == 4 and A.shape[0] == N and tg.shape[:1] == (N,):
        # the sampling intervals' grid: usable only where nothing varies within an interval
        xi_tv = Xi.ndim == 4
        if not (B.ndim == 4 and B.shape[:2] == A.shape[:2] and (not xi_tv or Xi.shape == A.shape)):
            raise ValueError(f"A, B and Xi must share the grid of shape {A.shape[:2]}")
        ti = time_invariant_intervals(A, B, Xi if xi_tv else None)
        if not np.all(ti):
            k = int(np.flatnonzero(~ti)[0])
            raise ValueError(
                f"delay = {tau:g} s with Jacobians that vary within interval k={k}: give them on the "
                "switching grid (dlqg_cli.design.timing.switching_grid, rows [t_k, t_k + delay] and "
                "[t_k + delay, t_{k+1}]), where the nominal input switches")
        G = A.shape[1]
        rep = lambda X: np.repeat(np.broadcast_to(X[:, :1], (N, G) + X.shape[2:]), 2, axis=0)  # noqa: E731
        A, B = rep(A), rep(B)
        if xi_tv:
            Xi = rep(Xi)
        tg = switching_grid(t, tau, (G - 1) // 2)
    sub = interval_integrals(ts, tg, A, B, Q0, R0, Xi, substeps)
    return compose_split(sub, tau)


# --------------------------------------------------------------------------- regulator
def delayed_regulator(
    ti: TimingIntegrals, F0: ArrayLike, weights: tuple[NDArray, NDArray, NDArray] | None = None
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """The regulator of the augmented state ``z_k = (dx_k, du_{k-1})``: ``du_k = -Lx_k dx_k - Lu_k du_{k-1}``.

    The cross-term Riccati recursion of docs/mathematics.md 5.2
    (:func:`~.regulator.digital_regulator`) on :meth:`TimingIntegrals.augmented`,
    from ``S_N = blkdiag(F0, 0)`` (the terminal weight is on ``dx_N`` only).

    Parameters
    ----------
    ti : TimingIntegrals
    F0 : array_like, shape (n, n)
    weights : tuple (Qz, Mz, Rz), optional
        Weights to use instead of ``Omega_k``'s (the ``discrete`` baseline).

    Returns
    -------
    Lx : ndarray, shape (N, m, n)
    Lu : ndarray, shape (N, m, m)
    S : ndarray, shape (N+1, n+m, n+m)
        ``z' S_k z`` is the optimal deterministic cost from ``z`` at ``t_k``.
    Lambda : ndarray, shape (N, m, m)
    """
    n, m = ti.n, ti.m
    Ab, Bb, Qz, Mz, Rz = ti.augmented()
    if weights is not None:
        Qz, Mz, Rz = weights
    SN = np.zeros((n + m, n + m))
    SN[:n, :n] = _square(F0, n, "F0")
    L, S, Lam = digital_regulator(Ab, Bb, Qz, Mz, Rz, SN)
    return np.ascontiguousarray(L[:, :, :n]), np.ascontiguousarray(L[:, :, n:]), S, Lam


def discrete_timing_weights(t_samples: ArrayLike, Q0: ArrayLike, R0: ArrayLike, m: int):
    """Sample-only weights for the augmented state: ``Qz = blkdiag(Q0 T_k, 0)``, ``Mz = 0``, ``Rz = R0 T_k``."""
    T = np.diff(np.asarray(t_samples, dtype=float))[:, None, None]
    Q0 = np.asarray(Q0, dtype=float)
    n = Q0.shape[0]
    Qz = np.zeros((T.shape[0], n + m, n + m))
    Qz[:, :n, :n] = T * Q0
    return Qz, np.zeros((T.shape[0], n + m, m)), T * np.asarray(R0, dtype=float)


# --------------------------------------------------------------------------- estimator
@_quiet
def current_filter(P: ArrayLike, C: ArrayLike, Theta: ArrayLike) -> tuple[NDArray, NDArray]:
    """The Kalman filter's measurement update on the predicted covariances ``P_k``.

    ``K_k = P_k C_k' (C_k P_k C_k' + Theta_k)^-1``, ``P_{k|k} = (I - K_k C_k) P_k
    (I - K_k C_k)' + K_k Theta_k K_k'`` (Joseph form). The predicted covariances are
    those of the one-step predictor (:func:`~.predictor.one_step_predictor`), whose
    gain is ``H_k = Phi_k K_k``.

    Parameters
    ----------
    P : array_like, shape (N+1, n, n) or (N, n, n)
        Predicted covariances ``P_k = cov[dx_k | y_0 .. y_{k-1}]``, ``P_0 = Sigma0``.
    C : array_like, shape (N, p, n)
    Theta : array_like, shape (p, p) or (N, p, p)

    Returns
    -------
    K : ndarray, shape (N, n, p)
    Pf : ndarray, shape (N, n, n)
        Filtered covariances ``cov[dx_k | y_0 .. y_k]``.
    """
    C = np.asarray(C, dtype=float)
    N, p, n = C.shape
    P = np.asarray(P, dtype=float)[:N]
    Th = _per_interval(Theta, N, (p, p), "Theta")
    K = np.empty((N, n, p))
    Pf = np.empty((N, n, n))
    eye = np.eye(n)
    for k in range(N):
        PC = P[k] @ C[k].T
        Sy = _sym(C[k] @ PC + Th[k])
        KT = _pd_solve(Sy, PC.T)
        if KT is None:  # the predictor ran on the same matrices and already checked them
            raise NumericalError(f"current estimator: innovation covariance at k={k} is not positive definite")
        K[k] = KT.T
        F = eye - K[k] @ C[k]
        Pf[k] = _sym(F @ P[k] @ F.T + K[k] @ Th[k] @ K[k].T)
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(Pf))):
        raise NumericalError("current estimator: the filter produced non-finite values")
    return K, Pf


# --------------------------------------------------------------------------- expected cost
@_quiet
def expected_cost_timing(
    ti: TimingIntegrals,
    Lx: ArrayLike,
    Lu: ArrayLike,
    estimator: str,
    G: ArrayLike,
    C: ArrayLike,
    Theta: ArrayLike,
    Sigma0: ArrayLike,
    dx0_mean: ArrayLike,
    F0: ArrayLike,
) -> MomentResult:
    """Expected cost (9) of the delayed loop for *any* gains, by moment propagation.

    The loop state is ``xi_k = (dx_k, dxhat_k, du_{k-1})``, ``dxhat_k`` the predicted
    estimate (from ``y_0 .. y_{k-1}``). With the estimate the input uses,
    ``dxu_k = dxhat_k + J_k (C_k dx_k + v_k - C_k dxhat_k)``::

        du_k        = -Lx_k dxu_k - Lu_k du_{k-1}
        dx_{k+1}    = Phi_k dx_k + Gamma1_k du_{k-1} + Gamma2_k du_k + w_k
        dxhat_{k+1} = Phi_k dxu_k + Gamma1_k du_{k-1} + Gamma2_k du_k + H_k (C_k dx_k + v_k - C_k dxhat_k)

    ``(J, H) = (0, G)`` for ``"predictor"`` and ``(G, 0)`` for ``"current"``;
    ``cov w_k = W_k``, ``cov v_k = Theta_k``; ``dx_0 ~ N(dx0_mean, Sigma0)``,
    ``dxhat_0 = dx0_mean``, ``du_{-1} = 0``. Stage ``k`` costs ``E v' Omega_k v +
    V_k`` with ``v = (dx_k, du_{k-1}, du_k)`` (``du_k`` includes the measurement
    noise ``v_k`` for ``"current"``); plus ``E dx_N' F0 dx_N``.

    Parameters
    ----------
    ti : TimingIntegrals
    Lx : array_like, shape (N, m, n)
    Lu : array_like, shape (N, m, m)
    estimator : {"predictor", "current"}
    G : array_like, shape (N, n, p)
        The predictor gain ``H_k`` or the filter gain ``K_k``.
    C : array_like, shape (N, p, n)
    Theta : array_like, shape (p, p) or (N, p, p)
    Sigma0 : array_like, shape (n, n)
    dx0_mean : array_like, shape (n,)
    F0 : array_like, shape (n, n)

    Returns
    -------
    MomentResult
        ``error_second_moment`` is ``E (dx_k - dxhat_k)(...)'`` of the predicted
        estimate (the predictor's ``P_k`` for Kalman gains).
    """
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; expected one of {', '.join(ESTIMATORS)}")
    N, n, m = ti.N, ti.n, ti.m
    Lx = np.asarray(Lx, dtype=float)
    Lu = np.asarray(Lu, dtype=float)
    G = np.asarray(G, dtype=float)
    C = np.asarray(C, dtype=float)
    if Lx.shape != (N, m, n) or Lu.shape != (N, m, m):
        raise ValueError(f"Lx, Lu must have shapes ({N}, {m}, {n}), ({N}, {m}, {m}), got {Lx.shape}, {Lu.shape}")
    if C.ndim != 3 or C.shape[0] != N or C.shape[2] != n:
        raise ValueError(f"C must have shape ({N}, p, {n}), got {C.shape}")
    p = C.shape[1]
    if G.shape != (N, n, p):
        raise ValueError(f"the estimator gain must have shape ({N}, {n}, {p}), got {G.shape}")
    Th = _per_interval(Theta, N, (p, p), "Theta")
    Sigma0 = _sym(_square(Sigma0, n, "Sigma0"))
    F0 = _square(F0, n, "F0")
    mu0 = np.asarray(dx0_mean, dtype=float)
    if mu0.shape != (n,):
        raise ValueError(f"dx0_mean must have shape ({n},), got {mu0.shape}")
    current = estimator == "current"
    zero_g = np.zeros((n, p))

    d = 2 * n + m
    ix, ih, iu = slice(0, n), slice(n, 2 * n), slice(2 * n, d)
    eye = np.eye(n)
    X = np.zeros((d, d))
    X[ix, ix] = Sigma0 + np.outer(mu0, mu0)
    X[ix, ih] = X[ih, ix] = X[ih, ih] = np.outer(mu0, mu0)
    mu = np.zeros(d)
    mu[ix] = mu0
    Xs = np.empty((N + 1, d, d))
    mus = np.empty((N + 1, d))
    Xs[0], mus[0] = X, mu
    stage = np.empty(N)
    du_mean = np.empty((N, m))
    du_mom = np.empty((N, m, m))
    for k in range(N):
        Jk, Hk = (G[k], zero_g) if current else (zero_g, G[k])
        JC, HC = Jk @ C[k], Hk @ C[k]
        U = np.zeros((n, d))  # dxu = U xi + Jk v
        U[:, ix], U[:, ih] = JC, eye - JC
        D = -Lx[k] @ U  # du = D xi + Dv v
        D[:, iu] -= Lu[k]
        Dv = -Lx[k] @ Jk
        F = np.zeros((d, d))
        Fv = np.zeros((d, p))
        F[ix, ix] = ti.Phi[k]
        F[ix, iu] = ti.Gamma1[k]
        F[ix] += ti.Gamma2[k] @ D
        Fv[ix] = ti.Gamma2[k] @ Dv
        F[ih] = ti.Phi[k] @ U + ti.Gamma2[k] @ D
        F[ih, ix] += HC
        F[ih, ih] -= HC
        F[ih, iu] += ti.Gamma1[k]
        Fv[ih] = ti.Phi[k] @ Jk + Hk + ti.Gamma2[k] @ Dv
        F[iu] = D
        Fv[iu] = Dv
        # the stage vector (dx_k, du_{k-1}, du_k) = T xi + Tv v
        T = np.zeros((n + 2 * m, d))
        T[:n, ix] = eye
        T[n:n + m, iu] = np.eye(m)
        T[n + m:] = D
        Tv = np.zeros((n + 2 * m, p))
        Tv[n + m:] = Dv
        Y = T @ X @ T.T + Tv @ Th[k] @ Tv.T
        stage[k] = float(np.einsum("ij,ji->", ti.Omega[k], Y)) + ti.Vk[k]
        du_mean[k] = D @ mu
        du_mom[k] = _sym(Y[n + m:, n + m:])
        X = F @ X @ F.T + Fv @ Th[k] @ Fv.T
        X[ix, ix] += ti.Wk[k]
        X = _sym(X)
        mu = F @ mu
        Xs[k + 1], mus[k + 1] = X, mu
    terminal = float(np.einsum("ij,ji->", F0, Xs[N, ix, ix]))
    if not (np.all(np.isfinite(stage)) and np.isfinite(terminal)):
        raise NumericalError("design: moment propagation produced non-finite values")
    E = np.zeros((n, d))
    E[:, ix], E[:, ih] = eye, -eye
    res = MomentResult(
        cost=float(stage.sum() + terminal),
        stage_cost=stage,
        terminal_cost=terminal,
        dx_mean=np.ascontiguousarray(mus[:, ix]),
        dx_second_moment=np.ascontiguousarray(Xs[:, ix, ix]),
        error_second_moment=_sym(E @ Xs @ E.T),
        du_mean=du_mean,
        du_second_moment=du_mom,
    )
    _readonly(res.stage_cost, res.dx_mean, res.dx_second_moment, res.error_second_moment,
              res.du_mean, res.du_second_moment)
    return res


def expected_cost_timing_closed(
    S: ArrayLike, Lx: ArrayLike, Lambda: ArrayLike, P_used: ArrayLike, Wk: ArrayLike, Vk: ArrayLike,
    Sigma0: ArrayLike, dx0_mean: ArrayLike,
) -> float:
    """Closed-form expected cost of the optimal delayed design (docs/mathematics.md 5.8).

    ``E[J] = dxbar_0' S_0^xx dxbar_0 + tr(S_0^xx Sigma0) + sum_k [tr(S_{k+1}^xx W_k)
    + tr(Lx_k' Lambda_k Lx_k P_k^used) + V_k]`` where ``S^xx`` is the ``dx`` block of the
    augmented Riccati solution and ``P^used`` the covariance of the error of the estimate
    the input uses (predicted for ``"predictor"``, filtered for ``"current"``). Valid
    only for the gains of :func:`delayed_regulator` on the true integrals and Kalman
    estimator gains.

    Parameters
    ----------
    S : array_like, shape (N+1, n+m, n+m)
    Lx : array_like, shape (N, m, n)
    Lambda : array_like, shape (N, m, m)
    P_used : array_like, shape (N, n, n) or (N+1, n, n)
    Wk : array_like, shape (N, n, n)
    Vk : array_like, shape (N,)
    Sigma0 : array_like, shape (n, n)
    dx0_mean : array_like, shape (n,)
    """
    S, Lx, Lam, Wk, Vk = (np.asarray(X, dtype=float) for X in (S, Lx, Lambda, Wk, Vk))
    N, m, n = Lx.shape
    Pu = np.asarray(P_used, dtype=float)[:N]
    Sx = S[:, :n, :n]
    mu = np.asarray(dx0_mean, dtype=float)
    total = mu @ Sx[0] @ mu + np.einsum("ij,ji->", Sx[0], np.asarray(Sigma0, dtype=float))
    total += np.einsum("kij,kji->", Sx[1:], Wk)
    total += np.einsum("kij,kji->", np.swapaxes(Lx, 1, 2) @ Lam @ Lx, Pu)
    total += Vk.sum()
    return float(total)


# --------------------------------------------------------------------------- the design

def timing_design(
    t_samples: ArrayLike,
    t_grid: ArrayLike,
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    Q0: ArrayLike,
    R0: ArrayLike,
    F0: ArrayLike,
    Xi: ArrayLike,
    Sigma0: ArrayLike,
    Theta: ArrayLike,
    dx0_mean: ArrayLike,
    substeps: int,
    method: str,
    estimator: str,
    delay: float,
    integrals: IntervalIntegrals | None = None,
):
    """:func:`dlqg_cli.design.design` for a computation delay or the current estimator (docs/mathematics.md 5.8).

    Parameters and the ``Design`` returned as for :func:`~dlqg_cli.design.design`;
    ``t_grid``, ``A``, ``B`` (and a time-varying ``Xi``) as for :func:`timing_integrals`.
    """
    from ..methods import METHODS
    from .baselines import emulated_gains, emulated_stride
    from .predictor import one_step_predictor
    from .results import Design

    if method not in METHODS:
        raise ValueError(f"unknown design method {method!r}; expected one of {', '.join(METHODS)}")
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; expected one of {', '.join(ESTIMATORS)}")
    t = np.array(t_samples, dtype=float)
    if t.ndim != 1 or t.size < 2 or not np.all(np.diff(t) > 0):
        raise ValueError("t_samples must be strictly increasing with at least two entries")
    tau = check_delay(t, delay)
    if method == "emulated" and tau > 0.0:
        raise ValueError(
            f"design method 'emulated' has no form for delay = {tau:g} s: the continuous-time law has no "
            "state for the input still being held, and where to sample it (t_k or t_k + delay) is a "
            "choice the method does not make; use method 'digital' or 'discrete', or delay = 0")
    ti = timing_integrals(t, tau, t_grid, A, B, Q0, R0, Xi, substeps, integrals=integrals)
    N, n, m = ti.N, ti.n, ti.m
    if t.shape != (N + 1,):
        raise ValueError(f"integrals are for N={N} intervals, t_samples has {t.size - 1}")
    F0 = _square(F0, n, "F0")
    mu0 = np.array(dx0_mean, dtype=float)
    s_ = int(substeps)
    stride = emulated_stride(s_)  # the emulated Riccati on a thinned grid
    wd = discrete_timing_weights(t, Q0, R0, m) if method == "discrete" else None

    def gains(ti: TimingIntegrals, grid_step: int = 1):
        """``Lx, Lu, S_aug, Lambda, S`` of the method (``S`` as :attr:`Design.S`)."""
        if method in ("digital", "discrete"):
            try:
                Lx, Lu, Sz, Lam = delayed_regulator(ti, F0, wd)
            except NumericalError as exc:
                if method == "discrete":
                    raise NumericalError(f"discrete design: {exc}") from exc
                raise
            return Lx, Lu, Sz, Lam, np.ascontiguousarray(Sz[:, :n, :n])
        q = grid_step * stride  # emulated, delay 0: the sampling intervals' grid
        g = slice(None, None, q)
        Lx, K = emulated_gains(t, np.asarray(t_grid)[:, g], np.asarray(A)[:, g], np.asarray(B)[:, g],
                               Q0, R0, F0, s_ // q)
        return Lx, np.zeros((N, m, m)), None, None, K

    def estimate(ti: TimingIntegrals):
        H, P = one_step_predictor(ti.Phi, C, ti.Wk, Theta, Sigma0)
        if estimator == "predictor":
            return H, P, None, None, H
        K, Pf = current_filter(P, C, Theta)
        return H, P, K, Pf, K

    Lx, Lu, Sz, Lam, S = gains(ti)
    _check_psd(f"{method} design", "S_k", Sz if Sz is not None else S, backward=True)
    H, P, K, Pf, Gest = estimate(ti)
    _check_psd("predictor", "P_k", P)
    if Pf is not None:
        _check_psd("current estimator", "P_k|k", Pf)
    mom = expected_cost_timing(ti, Lx, Lu, estimator, Gest, C, Theta, Sigma0, mu0, F0)
    closed = None
    if method == "digital":
        closed = expected_cost_timing_closed(Sz, Lx, Lam, P if Pf is None else Pf, ti.Wk, ti.Vk, Sigma0, mu0)
    X = _cost_to_go_aug(ti, Lx, Lu, F0)

    unc = _timing_uncertainty(ti, gains, estimate, method, s_ // stride, Lx, Lu, Gest, mom.cost, estimator, C, Theta,
                              Sigma0, mu0, F0)
    weights = None
    if wd is not None:
        weights = tuple(np.ascontiguousarray(w) for w in wd)
        _readonly(*weights)
    _readonly(t, Lx, Lu, Sz, S, Lam, X, H, P, K, Pf, mu0)
    return Design(
        method=method, t_samples=t, integrals=ti.whole(), L=Lx, S=S, Lambda=Lam,
        cost_to_go=np.ascontiguousarray(X[:, :n, :n]), H=H, P=P, expected_cost=mom.cost,
        expected_cost_closed=closed, moments=mom, dx0_mean=mu0, uncertainty=unc, regulator_weights=weights,
        estimator=estimator, delay=tau, timing=ti, Lu=Lu, S_aug=Sz, cost_to_go_aug=X, K=K, P_filtered=Pf,
    )


def _cost_to_go_aug(ti: TimingIntegrals, Lx: NDArray, Lu: NDArray, F0: NDArray) -> NDArray:
    """``X_k`` with ``z' X_k z`` the noise-free cost (9) from ``z_k = (dx_k, du_{k-1})`` under exact state feedback.

    ``X_N = blkdiag(F0, 0)``, ``X_k = [I; -L_k]' Omega_k [I; -L_k] + Acl_k' X_{k+1} Acl_k``
    with ``L_k = [Lx_k, Lu_k]`` and ``Acl_k = Abar_k - Bbar_k L_k``. Shape (N+1, n+m, n+m).
    """
    Ab, Bb, *_ = ti.augmented()
    N, n, m = ti.N, ti.n, ti.m
    L = np.concatenate([Lx, Lu], axis=2)
    Tm = np.concatenate([np.broadcast_to(np.eye(n + m), (N, n + m, n + m)), -L], axis=1)
    stage = np.swapaxes(Tm, 1, 2) @ ti.Omega @ Tm
    Acl = Ab - Bb @ L
    X = np.zeros((N + 1, n + m, n + m))
    X[N, :n, :n] = F0
    for k in range(N - 1, -1, -1):
        X[k] = _sym(stage[k] + Acl[k].T @ X[k + 1] @ Acl[k])
    if not np.all(np.isfinite(X)):
        raise NumericalError("design: the closed-loop cost-to-go recursion produced non-finite values")
    return X


def _relmax(a: NDArray, b: NDArray) -> float:
    size = float(np.abs(a).max(initial=0.0))
    d = float(np.abs(a - b).max(initial=0.0))
    return d / size if size > 0 else d


def _timing_uncertainty(ti, gains, estimate, method, substeps, Lx, Lu, Gest, cost, estimator, C, Theta, Sigma0, mu0,
                        F0) -> dict[str, float]:
    """Step doubling as for the design at the samples: the design repeated on :attr:`TimingIntegrals.coarse`.

    ``"H"`` is the error of the estimator gain the compensator uses (``H_k`` or ``K_k``).
    """
    nan = float("nan")
    if ti.exact is not None and np.all(ti.exact):
        return {"expected_cost": 0.0, "L": 0.0, "H": 0.0}
    if ti.coarse is None:
        return {"expected_cost": nan, "L": nan, "H": nan}
    tc = ti.coarse
    try:
        if method == "emulated" and substeps % 2:  # no coarse emulated gain: the estimate covers the rest
            Lc, Luc, Lerr = Lx, Lu, nan
        else:
            Lc, Luc = gains(tc, 2)[:2] if method == "emulated" else gains(tc)[:2]
            Lerr = _relmax(np.concatenate([Lx, Lu], axis=2), np.concatenate([Lc, Luc], axis=2)) / 15.0
        Gc = estimate(tc)[4]
        costc = expected_cost_timing(tc, Lc, Luc, estimator, Gc, C, Theta, Sigma0, mu0, F0).cost
    except NumericalError:
        return {"expected_cost": nan, "L": nan, "H": nan}
    return {"expected_cost": abs(cost - costc) / 15.0 / abs(cost) if cost else abs(cost - costc) / 15.0,
            "L": Lerr, "H": _relmax(Gest, Gc) / 15.0}
