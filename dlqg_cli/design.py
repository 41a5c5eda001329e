"""The numerical core of the design stage (SPEC section 5).

Given the perturbation model ``A0(t), B0(t), C0(t_k)`` about the nominal
response (from the linearize stage) this module computes

* the interval integrals ``Phi_k, Gamma_k, Q_k, M_k, R_k, W_k, V_k`` of the
  sampled-data problem (SPEC 5.1), by classical RK4 on the per-interval
  half-step grid the linearize stage evaluated the Jacobians on, all
  intervals at once;
* the digital regulator (SPEC 5.2) and the Kalman one-step-ahead predictor
  (SPEC 5.3);
* the two conventional designs it is compared against (SPEC 5.6): the
  ``discrete`` LQR with weights only at the samples and the ``emulated``
  continuous-time LQR of Athans;
* the expected continuous-time cost (9) of the sampled-data loop (SPEC 5.5),
  by the closed formula of the optimal design and, for any gains, by
  propagating the second moment of ``z_k = (dx_k, e_k)``.

Everything here is pure numpy: no I/O, no printing. A breakdown (a Riccati
step whose matrix to invert is not positive definite, a result that is not
positive semidefinite, a non-finite number) raises
:class:`~dlqg_cli.errors.NumericalError`; inconsistent array shapes are a
programming error and raise :class:`ValueError`.

Grid convention (the input contract)
------------------------------------
``t_samples`` has ``N+1`` increasing entries; interval ``k`` is cut into
``s = substeps`` RK4 steps of length ``h_k = (t_{k+1} - t_k) / s``. The
half-step grid is given *per interval*: ``t_grid`` has shape ``(N, 2s+1)``
and row ``k`` is interval ``k``'s grid ``t_k + h_k * (0, 1/2, 1, ..., s)``;
even columns are RK4 nodes, odd columns the RK4 midpoints,
``t_grid[k, 0] == t_k`` and ``t_grid[k, -1] == t_{k+1}``. ``A`` (shape
``(N, 2s+1, n, n)``), ``B`` (``(N, 2s+1, n, m)``) and a time-varying ``Xi``
(``(N, 2s+1, n, n)``) are given on that grid, as
:func:`dlqg_cli.linearize.linearize` produces them.

The sampling instant ``t_k`` (``k = 1 .. N-1``) therefore appears twice, as
``[k-1, -1]`` (with the input ``u_{k-1}``) and as ``[k, 0]`` (with ``u_k``):
the input jumps there, and ``A = df/dx`` depends on ``u`` for a nonlinear
plant (the two-link arm: through ``M^-1 (u - T)``), so ``A`` (and in general
``B``) is discontinuous at the samples. Each interval's RK4 steps see only that
interval's row, i.e. the one-sided limits; a shared grid point at ``t_k``
would feed one interval the other's Jacobian and drop the method to first
order on a bang-bang trajectory.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Callable, Literal, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack

from .errors import NumericalError

__all__ = [
    "IntervalIntegrals",
    "MomentResult",
    "Design",
    "METHODS",
    "PSD_RTOL",
    "MAX_COND",
    "interval_integrals",
    "digital_regulator",
    "one_step_predictor",
    "discrete_weights",
    "emulated_gains",
    "cost_to_go",
    "expected_cost_optimal",
    "expected_cost_moments",
    "design",
]

Method = Literal["digital", "discrete", "emulated"]
from .methods import METHODS  # noqa: E402  (re-exported)

_EPS = float(np.finfo(float).eps)

#: A symmetric matrix that has to be inverted (``Lambda_k``, the innovation
#: covariance, ``R0``) counts as not positive definite when its 2-norm
#: condition number exceeds this: a solve with it would keep fewer than about
#: two significant digits (``1 / (64 eps)`` is about 7e13).
MAX_COND: float = 1.0 / (64.0 * _EPS)

#: ``S_k`` and ``P_k`` count as positive semidefinite when their smallest
#: eigenvalue is at least ``-PSD_RTOL`` times their largest eigenvalue
#: magnitude: round-off in a well-posed Riccati recursion stays orders of
#: magnitude below this, a real loss of definiteness does not.
PSD_RTOL: float = 1e-9


# --------------------------------------------------------------------------- results
@dataclass(frozen=True, eq=False)
class IntervalIntegrals:
    """The matrices of the sampled-data problem on each sampling interval (SPEC 5.1).

    Attributes
    ----------
    Phi : ndarray, shape (N, n, n)
        State transition matrix ``Phi(t_{k+1}, t_k)``.
    Gamma : ndarray, shape (N, n, m)
        Response at ``t_{k+1}`` to a unit input held on the interval.
    Qk : ndarray, shape (N, n, n)
        ``int Phi' Q0 Phi dt``, symmetric.
    Mk : ndarray, shape (N, n, m)
        ``int Phi' Q0 Gamma dt``.
    Rk : ndarray, shape (N, m, m)
        ``int (R0 + Gamma' Q0 Gamma) dt``, symmetric.
    Wk : ndarray, shape (N, n, n)
        Discrete process-noise covariance, symmetric.
    Vk : ndarray, shape (N,)
        ``int tr(Q0 W(t)) dt``: the expected cost of the intra-sample noise.
    """

    Phi: NDArray
    Gamma: NDArray
    Qk: NDArray
    Mk: NDArray
    Rk: NDArray
    Wk: NDArray
    Vk: NDArray

    @property
    def N(self) -> int:
        """Number of sampling intervals."""
        return self.Phi.shape[0]

    @property
    def n(self) -> int:
        """State dimension."""
        return self.Phi.shape[1]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.Gamma.shape[2]


@dataclass(frozen=True, eq=False)
class MomentResult:
    """First and second moments of the sampled-data loop and its expected cost (SPEC 5.5).

    Attributes
    ----------
    cost : float
        Expected continuous-time cost (9): ``sum(stage_cost) + terminal_cost``.
    stage_cost : ndarray, shape (N,)
        Expected cost of each interval, intra-sample noise ``V_k`` included.
    terminal_cost : float
        ``E[dx_N' F0 dx_N]``.
    dx_mean : ndarray, shape (N+1, n)
        ``E[dx_k]``.
    dx_second_moment : ndarray, shape (N+1, n, n)
        ``E[dx_k dx_k']`` (a second moment, not a covariance; see
        :attr:`dx_cov`).
    error_second_moment : ndarray, shape (N+1, n, n)
        ``E[e_k e_k']`` with ``e_k = dx_k - dxhat_k`` (its mean is zero); equals
        the predictor's ``P_k`` when ``H`` is the Kalman predictor gain.
    du_mean : ndarray, shape (N, m)
        ``E[du_k]``.
    du_second_moment : ndarray, shape (N, m, m)
        ``E[du_k du_k']``.
    """

    cost: float
    stage_cost: NDArray
    terminal_cost: float
    dx_mean: NDArray
    dx_second_moment: NDArray
    error_second_moment: NDArray
    du_mean: NDArray
    du_second_moment: NDArray

    @property
    def dx_cov(self) -> NDArray:
        """``cov[dx_k]``, shape (N+1, n, n): what a Monte-Carlo sample covariance estimates."""
        mu = self.dx_mean
        return self.dx_second_moment - mu[:, :, None] * mu[:, None, :]


@dataclass(frozen=True, eq=False)
class Design:
    """A sampled-data LQG compensator and its predicted performance.

    All arrays are read-only. The compensator is SPEC 5.4:
    ``du_k = -L_k dxhat_k``, ``dxhat_{k+1} = Phi_k dxhat_k + Gamma_k du_k +
    H_k (dy_k - C_k dxhat_k)``, ``dxhat_0 = dx0_mean``.

    Attributes
    ----------
    method : {"digital", "discrete", "emulated"}
    t_samples : ndarray, shape (N+1,)
    integrals : IntervalIntegrals
        The *true* interval integrals of SPEC 5.1 (every method is judged by
        them; ``Phi``, ``Gamma``, ... are also available as attributes).
    L : ndarray, shape (N, m, n)
        Applied regulator gains.
    S : ndarray, shape (N+1, n, n)
        The matrix of the design's *own* backward recursion: for ``digital``
        the digital Riccati solution (``dx' S_0 dx`` is the optimal
        deterministic cost); for ``discrete`` the discrete Riccati solution
        with the sample-only weights ``Q0 T_k, 0, R0 T_k`` (not a cost of the
        true problem); for ``emulated`` the continuous Riccati solution
        ``K(t_k)`` at the samples.
    Lambda : ndarray, shape (N, m, m), or None
        ``R_k + Gamma_k' S_{k+1} Gamma_k`` of the design's recursion
        (``digital``, ``discrete``); ``None`` for ``emulated``.
    cost_to_go : ndarray, shape (N+1, n, n)
        True deterministic cost-to-go of the loop under ``L`` with exact state
        feedback: cost (9) from ``dx(t_k)`` is ``dx' cost_to_go[k] dx``. Equals
        ``S`` for ``digital``.
    H : ndarray, shape (N, n, p)
        One-step-ahead predictor gains (the same for every method).
    P : ndarray, shape (N+1, n, n)
        Prediction-error covariances, ``P_0 = Sigma0``.
    expected_cost : float
        True expected cost (9) of the sampled-data loop under these gains, by
        moment propagation (SPEC 5.5).
    expected_cost_closed : float or None
        The closed formula of SPEC 5.5 (``digital`` only; equals
        ``expected_cost`` to round-off).
    moments : MomentResult
        Per-sample moments behind ``expected_cost``.
    dx0_mean : ndarray, shape (n,)
        ``xbar_0 - x0(t_0)``, the initial estimate ``dxhat_0``.
    """

    method: str
    t_samples: NDArray
    integrals: IntervalIntegrals
    L: NDArray
    S: NDArray
    Lambda: NDArray | None
    cost_to_go: NDArray
    H: NDArray
    P: NDArray
    expected_cost: float
    expected_cost_closed: float | None
    moments: MomentResult
    dx0_mean: NDArray

    Phi = property(lambda self: self.integrals.Phi, doc="``Phi_k``, shape (N, n, n).")
    Gamma = property(lambda self: self.integrals.Gamma, doc="``Gamma_k``, shape (N, n, m).")
    Qk = property(lambda self: self.integrals.Qk, doc="``Q_k``, shape (N, n, n).")
    Mk = property(lambda self: self.integrals.Mk, doc="``M_k``, shape (N, n, m).")
    Rk = property(lambda self: self.integrals.Rk, doc="``R_k``, shape (N, m, m).")
    Wk = property(lambda self: self.integrals.Wk, doc="``W_k``, shape (N, n, n).")
    Vk = property(lambda self: self.integrals.Vk, doc="``V_k``, shape (N,).")


# --------------------------------------------------------------------------- helpers
_F = TypeVar("_F", bound=Callable)


def _quiet(fn: _F) -> _F:
    """Run *fn* without numpy floating-point warnings.

    Every public routine checks its results for non-finite values and raises
    :class:`NumericalError` instead, so an overflow warning on stderr would
    only duplicate (and precede) that message.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
            return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def _sym(X: NDArray) -> NDArray:
    """Symmetric part over the last two axes."""
    return 0.5 * (X + np.swapaxes(X, -1, -2))


def _readonly(*arrays: NDArray | None) -> None:
    for a in arrays:
        if a is not None:
            a.setflags(write=False)


def _cond(M: NDArray) -> float:
    """2-norm condition number, ``inf`` for a singular or non-finite matrix."""
    if not np.all(np.isfinite(M)):
        return float("inf")
    try:
        return float(np.linalg.cond(M))
    except np.linalg.LinAlgError:  # pragma: no cover - SVD failure
        return float("inf")


def _not_pd(where: str, what: str, k: int | None, M: NDArray) -> NumericalError:
    at = f" at k={k}" if k is not None else ""
    if not np.all(np.isfinite(M)):
        return NumericalError(f"{where}: {what}{at} has non-finite entries")
    return NumericalError(
        f"{where}: {what}{at} is not positive definite (condition number {_cond(M):.1e})"
    )


def _pd_solve(M: NDArray, b: NDArray) -> NDArray | None:
    """Solve ``M x = b`` for symmetric ``M`` by Cholesky (LAPACK ``dposv``).

    Returns ``None`` when the factorisation fails or its pivots reveal
    ``cond(M) > MAX_COND``: ``cond(M) >= (max l_ii / min l_ii)^2`` for
    ``M = l l'``, so a large pivot ratio proves ill-conditioning (the exact
    test is :func:`_first_ill`, run on the whole stack afterwards).
    ``dposv`` is called directly because the recursions call it once per
    sample on tiny matrices, where ``numpy.linalg``'s overhead dominates.
    """
    c, x, info = lapack.dposv(M, b, lower=1)
    if info != 0:
        return None
    d = np.diagonal(c).tolist()  # python floats: min/max on a list is far cheaper here
    dmin, dmax = min(d), max(d)
    if not (dmin > 0.0 and sum(d) < np.inf and (dmax / dmin) ** 2 <= MAX_COND):  # NaN fails
        return None
    return x


def _first_ill(stack: NDArray, order: NDArray) -> int | None:
    """First index in *order* whose symmetric matrix is not PD or has ``cond > MAX_COND``."""
    if stack.shape[0] == 0:
        return None
    sub = stack[order]
    finite = np.all(np.isfinite(sub), axis=(-1, -2))
    bad = ~finite
    if np.any(finite):
        lam = np.linalg.eigvalsh(np.where(finite[:, None, None], sub, 1.0 * np.eye(sub.shape[-1])))
        lo, hi = lam[:, 0], lam[:, -1]
        bad |= ~(lo > 0.0) | (hi > MAX_COND * np.where(lo > 0.0, lo, 1.0))
    idx = np.flatnonzero(bad)
    return int(order[idx[0]]) if idx.size else None


def _check_psd(where: str, name: str, stack: NDArray, backward: bool = False) -> None:
    """Raise unless every matrix of *stack* is PSD within :data:`PSD_RTOL`.

    The error names the first offending ``k`` in the order the recursion
    computed them (descending when *backward*).
    """
    pick = -1 if backward else 0
    if not np.all(np.isfinite(stack)):
        k = int(np.flatnonzero(~np.all(np.isfinite(stack), axis=(-1, -2)))[pick])
        raise NumericalError(f"{where}: {name} at k={k} has non-finite entries")
    lam = np.linalg.eigvalsh(_sym(stack))
    scale = np.max(np.abs(lam), axis=-1)
    bad = lam[:, 0] < -PSD_RTOL * scale
    if np.any(bad):
        k = int(np.flatnonzero(bad)[pick])
        raise NumericalError(
            f"{where}: {name} at k={k} is not positive semidefinite (smallest eigenvalue "
            f"{lam[k, 0]:.3e}, largest {lam[k, -1]:.3e}; tolerance {PSD_RTOL:g} relative)"
        )


def _per_interval(X: ArrayLike, N: int, shape: tuple[int, ...], name: str) -> NDArray:
    """A constant ``shape`` matrix broadcast to ``(N,) + shape``, or a stack checked to be so."""
    X = np.asarray(X, dtype=float)
    if X.shape == shape:
        return np.broadcast_to(X, (N,) + shape)
    if X.shape == (N,) + shape:
        return X
    raise ValueError(f"{name} must have shape {shape} or {(N,) + shape}, got {X.shape}")


def _square(X: ArrayLike, k: int, name: str) -> NDArray:
    X = np.asarray(X, dtype=float)
    if X.shape != (k, k):
        raise ValueError(f"{name} must have shape ({k}, {k}), got {X.shape}")
    return X


def _check_grid(
    t_samples: ArrayLike, t_grid: ArrayLike, A: ArrayLike, B: ArrayLike, substeps: int
) -> tuple[NDArray, NDArray, NDArray, int]:
    """Validate the per-interval half-step grid contract; return ``t, A, B, s``.

    ``t_grid`` must have shape ``(N, 2s+1)`` and equal
    ``t_k + (t_{k+1} - t_k) * j / (2s)`` to ``1e-9`` of the horizon (so its
    first and last columns are ``t_samples[:-1]`` and ``t_samples[1:]``);
    ``A`` must have shape ``(N, 2s+1, n, n)`` and ``B`` ``(N, 2s+1, n, m)``.
    """
    t = np.asarray(t_samples, dtype=float)
    tg = np.asarray(t_grid, dtype=float)
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    s = int(substeps)
    if s < 1 or s != substeps:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"t_samples must have shape (N+1,) with N >= 1, got {t.shape}")
    if not np.all(np.diff(t) > 0):
        raise ValueError("t_samples must be strictly increasing")
    N = t.size - 1
    G = 2 * s + 1
    if tg.shape != (N, G):
        raise ValueError(
            f"t_grid must have shape ({N}, {G}) (one half-step grid per interval) for N={N}, "
            f"substeps={s}, got {tg.shape}"
        )
    atol = 1e-9 * (t[-1] - t[0])
    if not (np.allclose(tg[:, 0], t[:-1], rtol=0.0, atol=atol)
            and np.allclose(tg[:, -1], t[1:], rtol=0.0, atol=atol)):
        raise ValueError("t_grid[k, 0] and t_grid[k, -1] must match t_samples[k] and t_samples[k+1]")
    frac = np.arange(G) / (2 * s)
    if not np.allclose(tg, t[:-1, None] + np.diff(t)[:, None] * frac, rtol=0.0, atol=atol):
        raise ValueError(
            f"t_grid rows must be the half-step grids of their intervals (substeps={s} equal RK4 "
            "steps, midpoints in the odd columns)"
        )
    if A.ndim != 4 or A.shape[:2] != (N, G) or A.shape[2] != A.shape[3]:
        raise ValueError(f"A must have shape ({N}, {G}, n, n), got {A.shape}")
    if B.ndim != 4 or B.shape[:3] != (N, G, A.shape[2]):
        raise ValueError(f"B must have shape ({N}, {G}, {A.shape[2]}, m), got {B.shape}")
    for name, X in (("A", A), ("B", B)):
        if not np.all(np.isfinite(X)):
            raise NumericalError(f"design: the linearisation {name} has non-finite entries")
    return t, A, B, s


# --------------------------------------------------------------------------- 5.1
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
    """The interval integrals of SPEC 5.1 by classical RK4 on the per-interval half-step grid.

    On every interval ``[t_k, t_{k+1}]`` the coupled matrix ODEs

    ``d[Phi Gam]/dt = A0 [Phi Gam] + [0 B0]``,
    ``d/dt [[Q, M], [M', R]] = [Phi Gam]' Q0 [Phi Gam] + blkdiag(0, R0)``,
    ``dW/dt = A0 W + W A0' + Xi``, ``dV/dt = tr(Q0 W)``

    are integrated from ``Phi = I`` and zero otherwise, as one system, by
    ``substeps`` classical RK4 steps; step ``j`` of interval ``k`` uses
    ``A0, B0, Xi`` at ``[k, 2j]`` (node), ``[k, 2j+1]`` (midpoint) and
    ``[k, 2j+2]`` (next node), so the Jacobians may jump at the sampling
    instants (where the input does) without costing accuracy: fourth order
    in ``h`` also for a piecewise-constant nominal input. All ``N``
    intervals are integrated at once (vectorised over ``k``); the loop runs
    over the substeps only.

    Parameters
    ----------
    t_samples : array_like, shape (N+1,)
        Increasing sampling instants (need not be equidistant).
    t_grid : array_like, shape (N, 2*substeps + 1)
        The per-interval half-step grid (see the module docstring); only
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
        ``Qk``, ``Rk`` and ``Wk`` symmetrised.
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

    h = (np.diff(t) / s)[:, None, None]  # (N, 1, 1)
    h2, h6 = 0.5 * h, h / 6.0
    h6v = h6[:, 0, 0]
    nm = n + m
    Rblk = np.zeros((nm, nm))
    Rblk[n:, n:] = R0
    Q0t = np.ascontiguousarray(Q0.T)

    Z = np.zeros((N, n, nm))  # [Phi Gam]
    Z[:, :, :n] = np.eye(n)
    W = np.zeros((N, n, n))
    Om = np.zeros((N, nm, nm))  # [[Q M], [M' R]]
    V = np.zeros(N)

    def rhs(Z, W, Ai, Bi, Xii):
        dZ = Ai @ Z
        dZ[:, :, n:] += Bi
        dOm = np.swapaxes(Z, 1, 2) @ (Q0 @ Z)
        AW = Ai @ W
        dW = AW + np.swapaxes(AW, 1, 2) + Xii
        dV = np.einsum("ij,kij->k", Q0t, W)  # tr(Q0 W)
        return dZ, dOm, dW, dV

    for j in range(s):
        # step j of every interval: its start node, midpoint and end node (row k = interval k)
        A0, A1, A2 = A[:, 2 * j], A[:, 2 * j + 1], A[:, 2 * j + 2]
        B0, B1, B2 = B[:, 2 * j], B[:, 2 * j + 1], B[:, 2 * j + 2]
        X0, X1, X2 = (Xi[:, 2 * j], Xi[:, 2 * j + 1], Xi[:, 2 * j + 2]) if xi_tv else (Xi, Xi, Xi)
        z1, o1, w1, v1 = rhs(Z, W, A0, B0, X0)
        z2, o2, w2, v2 = rhs(Z + h2 * z1, W + h2 * w1, A1, B1, X1)
        z3, o3, w3, v3 = rhs(Z + h2 * z2, W + h2 * w2, A1, B1, X1)
        z4, o4, w4, v4 = rhs(Z + h * z3, W + h * w3, A2, B2, X2)
        Z = Z + h6 * (z1 + 2.0 * (z2 + z3) + z4)
        W = W + h6 * (w1 + 2.0 * (w2 + w3) + w4)
        Om = Om + h6 * (o1 + 2.0 * (o2 + o3) + o4)
        V = V + h6v * (v1 + 2.0 * (v2 + v3) + v4)
    # The R0 part of dR/dt is constant: its integral is exact.
    Om = _sym(Om) + (np.diff(t)[:, None, None]) * Rblk

    ii = IntervalIntegrals(
        Phi=np.ascontiguousarray(Z[:, :, :n]),
        Gamma=np.ascontiguousarray(Z[:, :, n:]),
        Qk=np.ascontiguousarray(Om[:, :n, :n]),
        Mk=np.ascontiguousarray(Om[:, :n, n:]),
        Rk=np.ascontiguousarray(Om[:, n:, n:]),
        Wk=_sym(W),
        Vk=V,
    )
    for name in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk"):
        X = getattr(ii, name)
        if not np.all(np.isfinite(X)):
            raise NumericalError(f"design: interval integral {name} has non-finite entries")
        X.setflags(write=False)
    return ii


# --------------------------------------------------------------------------- 5.2
@_quiet
def digital_regulator(
    Phi: ArrayLike,
    Gamma: ArrayLike,
    Qk: ArrayLike,
    Mk: ArrayLike,
    Rk: ArrayLike,
    F0: ArrayLike,
) -> tuple[NDArray, NDArray, NDArray]:
    """The digital (sampled-data) regulator: the cross-term Riccati recursion of SPEC 5.2.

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


# --------------------------------------------------------------------------- 5.3
@_quiet
def one_step_predictor(
    Phi: ArrayLike,
    C: ArrayLike,
    Wk: ArrayLike,
    Theta: ArrayLike,
    Sigma0: ArrayLike,
) -> tuple[NDArray, NDArray]:
    """The Kalman one-step-ahead predictor of SPEC 5.3 (Joseph form).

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


# --------------------------------------------------------------------------- 5.6 baselines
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


# --------------------------------------------------------------------------- 5.5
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
    """Closed-form expected cost of the *digital* LQG design (SPEC 5.5).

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
) -> MomentResult:
    """Expected cost (9) of the sampled-data LQG loop for *any* gains, by moment propagation.

    With ``z_k = (dx_k, e_k)``, ``e_k = dx_k - dxhat_k`` (SPEC 5.5)::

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
        The true interval integrals (SPEC 5.1).
    L : array_like, shape (N, m, n)
        Regulator gains.
    H : array_like, shape (N, n, p)
        Predictor gains.
    C : array_like, shape (N, p, n)
    Theta : array_like, shape (p, p) or (N, p, p)
    Sigma0 : array_like, shape (n, n)
    dx0_mean : array_like, shape (n,)
    F0 : array_like, shape (n, n)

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
    for k in range(N):
        Xk = F[k] @ Xk @ Ft[k] + G[k]
        Xk = 0.5 * (Xk + Xk.T)
        X[k + 1] = Xk
    for k in range(N):  # the mean recursion (kept separate: a matvec per step)
        mu[k + 1] = F[k] @ mu[k]

    # [dx; du] = T_k z_k,  T_k = [[I, 0], [-L_k, L_k]]
    T = np.zeros((N, n + m, n2))
    T[:, :n, :n] = np.eye(n)
    T[:, n:, :n] = -L
    T[:, n:, n:] = L
    Y = T @ X[:N] @ np.swapaxes(T, 1, 2)  # E [dx; du][dx; du]'
    Om = np.empty((N, n + m, n + m))
    Om[:, :n, :n] = ii.Qk
    Om[:, :n, n:] = ii.Mk
    Om[:, n:, :n] = np.swapaxes(ii.Mk, 1, 2)
    Om[:, n:, n:] = ii.Rk
    stage = np.einsum("kij,kji->k", Om, Y) + ii.Vk
    terminal = float(np.einsum("ij,ji->", F0, X[N, :n, :n]))
    if not (np.all(np.isfinite(stage)) and np.isfinite(terminal)):
        raise NumericalError("design: moment propagation produced non-finite values")
    du_mean = np.einsum("kij,kj->ki", T[:, n:, :], mu[:N])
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


# --------------------------------------------------------------------------- 5.6 all together
def design(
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
    method: Method = "digital",
    *,
    integrals: IntervalIntegrals | None = None,
) -> Design:
    """Design a sampled-data LQG compensator and predict its true expected cost.

    Parameters
    ----------
    t_samples : array_like, shape (N+1,)
    t_grid : array_like, shape (N, 2*substeps + 1)
        The per-interval half-step grid (module docstring).
    A : array_like, shape (N, 2*substeps + 1, n, n)
        ``df/dx`` on ``t_grid``, row ``k`` with interval ``k``'s input
        (:attr:`dlqg_cli.linearize.Linearization.A`).
    B : array_like, shape (N, 2*substeps + 1, n, m)
        ``df/du`` on ``t_grid``.
    C : array_like, shape (N, p, n)
        ``dg/dx`` at ``t_0 .. t_{N-1}``.
    Q0 : array_like, shape (n, n)
    R0 : array_like, shape (m, m)
    F0 : array_like, shape (n, n)
    Xi : array_like, shape (n, n) or (N, 2*substeps + 1, n, n)
        Process-noise intensity, constant or on ``t_grid``.
    Sigma0 : array_like, shape (n, n)
    Theta : array_like, shape (p, p) or (N, p, p)
    dx0_mean : array_like, shape (n,)
        ``xbar_0 - x0(t_0)``.
    substeps : int
    method : {"digital", "discrete", "emulated"}
        Which regulator (SPEC 5.6); the predictor is the same for all.
    integrals : IntervalIntegrals, optional
        Precomputed :func:`interval_integrals` of exactly these inputs, to
        share them between the three methods.

    Returns
    -------
    Design
        Every method is judged by the true interval integrals:
        ``expected_cost`` is the cost (9) of the sampled-data loop under the
        design's gains by moment propagation.

    Raises
    ------
    ValueError
        Unknown ``method`` or inconsistent shapes.
    NumericalError
        A Riccati breakdown, or ``S_k``/``P_k`` not positive semidefinite
        within :data:`PSD_RTOL`.
    """
    if method not in METHODS:
        raise ValueError(f"unknown design method {method!r}; expected one of {', '.join(METHODS)}")
    t = np.array(t_samples, dtype=float)
    ii = integrals if integrals is not None else interval_integrals(
        t, t_grid, A, B, Q0, R0, Xi, substeps
    )
    N, n = ii.N, ii.n
    if t.shape != (N + 1,):
        raise ValueError(f"integrals are for N={N} intervals, t_samples has {t.size - 1}")
    F0 = _square(F0, n, "F0")
    mu0 = np.array(dx0_mean, dtype=float)

    Lam: NDArray | None
    if method == "digital":
        L, S, Lam = digital_regulator(ii.Phi, ii.Gamma, ii.Qk, ii.Mk, ii.Rk, F0)
    elif method == "discrete":
        Qd, Md, Rd = discrete_weights(t, Q0, R0)
        try:
            L, S, Lam = digital_regulator(ii.Phi, ii.Gamma, Qd, Md, Rd, F0)
        except NumericalError as exc:
            raise NumericalError(f"discrete design: {exc}") from exc
    else:
        L, S = emulated_gains(t, t_grid, A, B, Q0, R0, F0, substeps)
        Lam = None
    _check_psd(f"{method} design", "S_k", S, backward=True)

    H, P = one_step_predictor(ii.Phi, C, ii.Wk, Theta, Sigma0)
    _check_psd("predictor", "P_k", P)

    mom = expected_cost_moments(ii, L, H, C, Theta, Sigma0, mu0, F0)
    closed = None
    if method == "digital":
        closed = expected_cost_optimal(S, L, Lam, P, ii.Wk, ii.Vk, Sigma0, mu0)
    X = S if method == "digital" else cost_to_go(ii, L, F0)
    _readonly(t, L, S, Lam, X, H, P, mu0)
    return Design(
        method=method,
        t_samples=t,
        integrals=ii,
        L=L,
        S=S,
        Lambda=Lam,
        cost_to_go=X,
        H=H,
        P=P,
        expected_cost=mom.cost,
        expected_cost_closed=closed,
        moments=mom,
        dx0_mean=mu0,
    )
