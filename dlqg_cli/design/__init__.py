"""The numerical core of the design stage (docs/mathematics.md section 5).

Given the perturbation model ``A0(t), B0(t), C0(t_k)`` about the nominal
response (from the linearize stage) this module computes

* the interval integrals ``Phi_k, Gamma_k, Q_k, M_k, R_k, W_k, V_k`` of the
  sampled-data problem (docs/mathematics.md 5.1) (:mod:`.integrals`): exact by Van Loan's
  block exponentials (:mod:`.vanloan`) on every interval whose Jacobians are
  constant over its grid, else by classical RK4 on the per-interval
  half-step grid the linearize stage evaluated the Jacobians on, with a
  step-doubling error estimate that the design carries through to the
  uncertainty of its gains and predicted cost (:attr:`Design.uncertainty`);
* the digital regulator (docs/mathematics.md 5.2) and the Kalman one-step-ahead predictor
  (docs/mathematics.md 5.3);
* the two conventional designs it is compared against (docs/mathematics.md 5.6,
  :mod:`.baselines`): the ``discrete`` LQR with weights only at the samples
  and the ``emulated`` continuous-time LQR of Athans, its Riccati equation
  solved through exponentials of its Hamiltonian (stable however stiff);
* the expected continuous-time cost (9) of the sampled-data loop (docs/mathematics.md 5.5),
  by the closed formula of the optimal design and, for any gains, by
  propagating the second moment of ``z_k = (dx_k, e_k)``;
* the controller computer's timing (docs/mathematics.md 5.8, :mod:`.timing`): a
  computation delay ``tau`` (the input computed at ``t_k`` reaches the plant at
  ``t_k + tau``) and the current estimator (the input uses ``y_k``), by the
  regulator of the state augmented with the input still being held.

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

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import NumericalError
from ..methods import METHODS
from .baselines import discrete_weights, emulated_gains, emulated_stride
from .common import DOUBLING_FACTOR, MAX_COND, PSD_RTOL, _check_psd, _readonly, _square
from .cost import cost_to_go, expected_cost_moments, expected_cost_optimal
from .integrals import interval_integrals, time_invariant_intervals
from .predictor import one_step_predictor
from .regulator import digital_regulator
from .results import INTEGRAL_NAMES, Design, IntervalIntegrals, MomentResult, dataset_descriptions
from .timing import (ESTIMATORS, TimingIntegrals, current_filter, delayed_regulator,
                     expected_cost_timing, expected_cost_timing_closed, switching_grid, switching_instants,
                     timing_design, timing_integrals)
from .vanloan import van_loan_integrals

__all__ = [
    "IntervalIntegrals",
    "INTEGRAL_NAMES",
    "dataset_descriptions",
    "MomentResult",
    "Design",
    "METHODS",
    "PSD_RTOL",
    "MAX_COND",
    "interval_integrals",
    "van_loan_integrals",
    "time_invariant_intervals",
    "digital_regulator",
    "one_step_predictor",
    "discrete_weights",
    "emulated_gains",
    "cost_to_go",
    "expected_cost_optimal",
    "expected_cost_moments",
    "design",
    "ESTIMATORS",
    "TimingIntegrals",
    "switching_instants",
    "switching_grid",
    "timing_integrals",
    "delayed_regulator",
    "current_filter",
    "expected_cost_timing",
    "expected_cost_timing_closed",
]

Method = Literal["digital", "discrete", "emulated"]
Estimator = Literal["predictor", "current"]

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
    estimator: Estimator = "predictor",
    delay: float = 0.0,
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
        Which regulator (docs/mathematics.md 5.6); the predictor is the same for all.
    integrals : IntervalIntegrals, optional
        Precomputed :func:`interval_integrals` of exactly these inputs, to
        share them between the three methods (with ``delay > 0``: of the
        ``2N`` sub-intervals of the switching grid).
    estimator : {"predictor", "current"}
        The estimate the input uses (docs/mathematics.md 5.8): the one-step
        prediction from ``y_0 .. y_{k-1}`` or the filtered estimate from
        ``y_0 .. y_k``. Every method can use either.
    delay : float
        Computation delay ``tau`` in seconds, ``0 <= tau < min T_k``: the input
        computed at ``t_k`` reaches the plant at ``t_k + tau``. With ``tau > 0``,
        ``t_grid``, ``A``, ``B`` (and a time-varying ``Xi``) are given on the
        switching grid (:func:`switching_grid`, shape ``(2N, 2*substeps + 1)``),
        or on the sampling intervals' grid if every interval is time-invariant.
        ``emulated`` has no delayed form.

    Returns
    -------
    Design
        Every method is judged by the true interval integrals:
        ``expected_cost`` is the cost (9) of the sampled-data loop under the
        design's gains by moment propagation.

    Raises
    ------
    ValueError
        Unknown ``method`` or ``estimator``, ``delay`` out of range (the message
        names ``delay``), ``emulated`` with ``delay > 0``, or inconsistent shapes.
    NumericalError
        A Riccati breakdown, or ``S_k``/``P_k`` not positive semidefinite
        within :data:`PSD_RTOL`.
    """
    if method not in METHODS:
        raise ValueError(f"unknown design method {method!r}; expected one of {', '.join(METHODS)}")
    if estimator not in ESTIMATORS:
        raise ValueError(f"unknown estimator {estimator!r}; expected one of {', '.join(ESTIMATORS)}")
    # the timed laws of docs/mathematics.md section 5.8; timing_design validates the delay
    if estimator != "predictor" or not (isinstance(delay, (int, float)) and delay == 0):
        return timing_design(t_samples, t_grid, A, B, C, Q0, R0, F0, Xi, Sigma0, Theta, dx0_mean, substeps,
                             method, estimator, delay, integrals)
    t = np.array(t_samples, dtype=float)
    ii = integrals if integrals is not None else interval_integrals(
        t, t_grid, A, B, Q0, R0, Xi, substeps
    )
    N, n = ii.N, ii.n
    if t.shape != (N + 1,):
        raise ValueError(f"integrals are for N={N} intervals, t_samples has {t.size - 1}")
    F0 = _square(F0, n, "F0")
    mu0 = np.array(dx0_mean, dtype=float)

    def gains(ii: IntervalIntegrals, grid_step: int = 1):
        if method == "digital":
            return digital_regulator(ii.Phi, ii.Gamma, ii.Qk, ii.Mk, ii.Rk, F0)
        if method == "discrete":
            try:
                return digital_regulator(ii.Phi, ii.Gamma, Qd, Md, Rd, F0)
            except NumericalError as exc:
                raise NumericalError(f"discrete design: {exc}") from exc
        q = grid_step * stride
        g = slice(None, None, q)
        L, K = emulated_gains(t, np.asarray(t_grid)[:, g], np.asarray(A)[:, g], np.asarray(B)[:, g], Q0, R0, F0,
                              int(substeps) // q)
        return L, K, None

    s_ = int(substeps)
    stride = emulated_stride(s_)  # the emulated Riccati on a thinned grid
    Qd, Md, Rd = discrete_weights(t, Q0, R0) if method == "discrete" else (None, None, None)
    L, S, Lam = gains(ii)
    _check_psd(f"{method} design", "S_k", S, backward=True)

    H, P = one_step_predictor(ii.Phi, C, ii.Wk, Theta, Sigma0)
    _check_psd("predictor", "P_k", P)

    mom = expected_cost_moments(ii, L, H, C, Theta, Sigma0, mu0, F0)
    closed = None
    if method == "digital":
        closed = expected_cost_optimal(S, L, Lam, P, ii.Wk, ii.Vk, Sigma0, mu0)
    X = S if method == "digital" else cost_to_go(ii, L, F0)
    unc = _uncertainty(ii, method, gains, L, H, mom.cost, C, Theta, Sigma0, mu0, F0, s_ // stride)
    weights = None
    if method == "discrete":
        weights = (Qd, Md, Rd)
        _readonly(*weights)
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
        uncertainty=unc,
        regulator_weights=weights,
    )


def _relmax(a: NDArray, b: NDArray) -> float:
    size = float(np.abs(a).max(initial=0.0))
    d = float(np.abs(a - b).max(initial=0.0))
    return d / size if size > 0 else d


def _uncertainty(ii, method, gains, L, H, cost, C, Theta, Sigma0, mu0, F0, substeps) -> dict[str, float]:
    """Step-doubling estimate of the relative error of the cost and the gains (see :class:`Design`).

    The whole design is repeated on :attr:`IntervalIntegrals.coarse` (RK4 with twice the step on
    the time-varying intervals; the ``emulated`` Riccati on every other grid point): with
    fourth-order methods the fine result's error is the difference over ``2^4 - 1``, times the
    safety factor :data:`~.common.DOUBLING_SAFETY` (conservative: tested against a fine reference).
    """
    nan = float("nan")
    if ii.exact is not None and np.all(ii.exact):
        return {"expected_cost": 0.0, "L": 0.0, "H": 0.0}
    if ii.coarse is None:  # one substep per interval: nothing to compare with
        return {"expected_cost": nan, "L": nan, "H": nan}
    iic = ii.coarse
    try:
        if method == "emulated":
            Lc = gains(iic, 2)[0] if substeps % 2 == 0 else np.full_like(L, np.nan)
        else:
            Lc = gains(iic)[0]
        Hc, _ = one_step_predictor(iic.Phi, C, iic.Wk, Theta, Sigma0)
        # without a coarse emulated gain (odd substeps) the cost estimate covers the integrals only
        costc = expected_cost_moments(iic, L if np.isnan(Lc).any() else Lc, Hc, C, Theta, Sigma0, mu0, F0).cost
    except NumericalError:
        return {"expected_cost": nan, "L": nan, "H": nan}
    f = DOUBLING_FACTOR
    return {"expected_cost": abs(cost - costc) * f / abs(cost) if cost else abs(cost - costc) * f,
            "L": _relmax(L, Lc) * f, "H": _relmax(H, Hc) * f}


# calling this module runs the API's stage function of its name (dlqg_cli._stage_module)
import sys as _sys  # noqa: E402

from .._stage_module import StageModule as _StageModule  # noqa: E402

_sys.modules[__name__].__class__ = _StageModule
