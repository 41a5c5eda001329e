"""What the design stage returns: the interval integrals, the moments and the design."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from ..analysis import StructureAnalysis
    from .timing import TimingIntegrals

__all__ = ["IntervalIntegrals", "MomentResult", "Design", "INTEGRAL_NAMES", "dataset_descriptions"]

#: The seven interval integrals, in the order of docs/mathematics.md.
INTEGRAL_NAMES = ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk")


@dataclass(frozen=True, eq=False)
class IntervalIntegrals:
    """The matrices of the sampled-data problem on each sampling interval (docs/mathematics.md 5.1).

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
    error : ndarray, shape (N,), or None
        Estimated error of each interval's integrals, relative to their size
        (the largest over the seven matrices of ``max |error| / max |entry|``):
        zero where the interval is time-invariant and the integrals exact,
        NaN where no estimate is possible (one RK4 step per interval);
        ``None`` when unknown (integrals built by hand).
    exact : ndarray of bool, shape (N,), or None
        Which intervals were time-invariant and computed by Van Loan's
        exponentials, exact to round-off.
    coarse : IntervalIntegrals or None
        The same integrals by RK4 with twice the step (step doubling), behind
        ``error``; the design runs its recursions on them too, to estimate the
        error of the gains and of the predicted cost. ``None`` when every
        interval is exact.
    """

    Phi: NDArray
    Gamma: NDArray
    Qk: NDArray
    Mk: NDArray
    Rk: NDArray
    Wk: NDArray
    Vk: NDArray
    error: NDArray | None = None
    exact: NDArray | None = None
    coarse: "IntervalIntegrals | None" = None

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
    """First and second moments of the sampled-data loop and its expected cost (docs/mathematics.md 5.5).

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

    All arrays are read-only. The compensator is docs/mathematics.md 5.4:
    ``du_k = -L_k dxhat_k``, ``dxhat_{k+1} = Phi_k dxhat_k + Gamma_k du_k +
    H_k (dy_k - C_k dxhat_k)``, ``dxhat_0 = dx0_mean``.

    Attributes
    ----------
    method : {"digital", "discrete", "emulated"}
    t_samples : ndarray, shape (N+1,)
    integrals : IntervalIntegrals
        The *true* interval integrals of docs/mathematics.md 5.1 (every method is judged by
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
        moment propagation (docs/mathematics.md 5.5).
    expected_cost_closed : float or None
        The closed formula of docs/mathematics.md 5.5 (``digital`` only; equals
        ``expected_cost`` to round-off).
    analysis : StructureAnalysis or None
        Controllability and reconstructibility of the sampled linearization the
        design is built on (:func:`dlqg_cli.analysis.analyse`), set by the
        design stage.
    moments : MomentResult
        Per-sample moments behind ``expected_cost``.
    dx0_mean : ndarray, shape (n,)
        ``xbar_0 - x0(t_0)``, the initial estimate ``dxhat_0``.
    uncertainty : dict of str to float
        Estimated relative error of ``"expected_cost"``, of the gains ``"L"``
        and ``"H"`` (largest entry error over largest entry) caused by the
        integration of time-varying intervals, by step doubling: the design
        repeated on integrals with twice the RK4 step, difference over 15, times 2 for safety.
        Zero when every interval was exact (time-invariant), NaN when no
        estimate is possible (one substep, or the coarse design broke down).
    regulator_weights : tuple of 3 ndarrays, or None
        For ``discrete`` the weights its regulator used instead of
        ``Q_k, M_k, R_k``: ``(Q0 T_k, 0, R0 T_k)``; ``None`` otherwise (with a
        delay or the current estimator: the augmented ``(blkdiag(Q0 T_k, 0), 0,
        R0 T_k)``).
    estimator : {"predictor", "current"}
        Which estimate the input uses (docs/mathematics.md 5.8).
    delay : float
        The computation delay ``tau``: the input computed at ``t_k`` reaches the
        plant at ``t_k + tau``.

    The remaining attributes are ``None`` for ``estimator = "predictor"``,
    ``delay = 0`` (the design of docs/mathematics.md 5.1-5.5) and describe the
    compensator of docs/mathematics.md 5.8 otherwise::

        dxu_k       = dxhat_k                                  ("predictor")
                    = dxhat_k + K_k (dy_k - C_k dxhat_k)       ("current")
        du_k        = -L_k dxu_k - Lu_k du_{k-1},     du_{-1} = 0
        dxhat_{k+1} = Phi_k dxhat_k + Gamma1_k du_{k-1} + Gamma2_k du_k + H_k (dy_k - C_k dxhat_k)

    with ``L``, ``H``, ``P`` keeping their meaning (gain on the estimate, predicted
    estimate's gain ``H_k = Phi_k K_k`` for "current", predicted covariances);
    :attr:`integrals` then holds the integrals for one input held over the whole
    interval (``Gamma = Gamma1 + Gamma2``) and :attr:`timing` the ones the design
    uses. ``S``, ``cost_to_go`` are the ``dx`` blocks of ``S_aug``, ``cost_to_go_aug``.

    timing : TimingIntegrals or None
        ``Phi_k, Gamma1_k, Gamma2_k, Omega_k, W_k, V_k`` (:mod:`.timing`).
    Lu : ndarray, shape (N, m, m), or None
        Gain on the input still being held, ``du_{k-1}``.
    S_aug : ndarray, shape (N+1, n+m, n+m), or None
        Riccati solution of the augmented state ``z_k = (dx_k, du_{k-1})`` (``None``
        for ``emulated``).
    cost_to_go_aug : ndarray, shape (N+1, n+m, n+m), or None
        Noise-free cost (9) from ``z_k`` under exact state feedback: ``z' X_k z``.
    K : ndarray, shape (N, n, p), or None
        Filter gains of the current estimator (``None`` for "predictor").
    P_filtered : ndarray, shape (N, n, n), or None
        ``cov[dx_k | y_0 .. y_k]`` of the current estimator.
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
    uncertainty: dict = field(default_factory=dict)
    regulator_weights: tuple | None = None
    analysis: "StructureAnalysis | None" = None
    estimator: str = "predictor"
    delay: float = 0.0
    timing: "TimingIntegrals | None" = None
    Lu: NDArray | None = None
    S_aug: NDArray | None = None
    cost_to_go_aug: NDArray | None = None
    K: NDArray | None = None
    P_filtered: NDArray | None = None

    @property
    def Gamma1(self) -> NDArray:
        """``Gamma1_k``, shape (N, n, m): effect of ``du_{k-1}`` (zero without a delay)."""
        if self.timing is not None:
            return self.timing.Gamma1
        return np.zeros_like(self.integrals.Gamma)

    @property
    def Gamma2(self) -> NDArray:
        """``Gamma2_k``, shape (N, n, m): effect of ``du_k`` (``Gamma_k`` without a delay)."""
        return self.timing.Gamma2 if self.timing is not None else self.integrals.Gamma

    @property
    def integral_error(self) -> NDArray | None:
        """Per-interval relative error estimate of the interval integrals, shape (N,)."""
        return self.integrals.error

    def accuracy_warning(self, rtol: float) -> str | None:
        """One line saying which predictions are uncertain beyond ``rtol``, or ``None``."""
        what = {"expected_cost": "the predicted cost", "L": "the regulator gains", "H": "the predictor gains"}
        unc = self.uncertainty
        keys = [k for k in what if k in unc and not unc[k] <= rtol]
        if not keys:
            return None
        if all(unc.get(k) != unc.get(k) for k in what):  # every estimate NaN
            return (f"design: the integration error of the time-varying intervals could not be estimated "
                    f"(needs linearize.substeps >= 2); predictions may be off by more than design.rtol = {rtol:g}")
        bad = [f"{what[k]} to {unc[k]:.1e}" if unc[k] == unc[k] else f"{what[k]} (no estimate: odd substeps)"
               for k in keys]
        return (f"design: uncertain beyond design.rtol = {rtol:g} (relative): {', '.join(bad)}; "
                "increase linearize.substeps (the error falls ~16x per doubling)")

    def timing_datasets(self) -> dict[str, NDArray]:
        """The arrays a delayed or current-estimator design adds to its artifact (empty otherwise).

        ``Gamma1``, ``Gamma2``, ``Omega``, ``Lu``, ``S_aug``, ``cost_to_go_aug`` and, for the
        current estimator, ``K`` and ``P_filtered`` (described by :func:`dataset_descriptions`).
        """
        if self.timing is None:
            return {}
        out = {"Gamma1": self.timing.Gamma1, "Gamma2": self.timing.Gamma2, "Omega": self.timing.Omega,
               "Lu": self.Lu, "cost_to_go_aug": self.cost_to_go_aug}
        if self.S_aug is not None:
            out["S_aug"] = self.S_aug
        if self.K is not None:
            out["K"], out["P_filtered"] = self.K, self.P_filtered
        return out

    Phi = property(lambda self: self.integrals.Phi, doc="``Phi_k``, shape (N, n, n).")
    Gamma = property(lambda self: self.integrals.Gamma, doc="``Gamma_k``, shape (N, n, m).")
    Qk = property(lambda self: self.integrals.Qk, doc="``Q_k``, shape (N, n, n).")
    Mk = property(lambda self: self.integrals.Mk, doc="``M_k``, shape (N, n, m).")
    Rk = property(lambda self: self.integrals.Rk, doc="``R_k``, shape (N, m, m).")
    Wk = property(lambda self: self.integrals.Wk, doc="``W_k``, shape (N, n, n).")
    Vk = property(lambda self: self.integrals.Vk, doc="``V_k``, shape (N,).")


def dataset_descriptions(method: str) -> dict[str, str]:
    """The ``description`` attribute of each dataset of a design artifact: what is stored."""
    S = {"digital": "digital Riccati solution S_k of the regulator (dx' S_0 dx is the optimal deterministic cost)",
         "discrete": "discrete Riccati solution with the sample-only weights Qd, Md, Rd (not a cost of the true "
                     "problem; see cost_to_go)",
         "emulated": "continuous Riccati solution K(t_k) at the samples (not a cost of the sampled loop; see "
                     "cost_to_go)"}[method]
    return {
        "Phi": "state transition Phi(t_{k+1}, t_k) of each interval",
        "Gamma": "response at t_{k+1} to a unit input held on the interval",
        "Qk": "true interval integral int Phi' Q0 Phi dt (every method is judged by it)",
        "Mk": "true interval integral int Phi' Q0 Gamma dt",
        "Rk": "true interval integral int (R0 + Gamma' Q0 Gamma) dt",
        "Wk": "discrete process-noise covariance of each interval",
        "Vk": "expected cost of the intra-sample noise, int tr(Q0 W(t)) dt",
        "Qd": "weights the discrete regulator used instead of Qk: Q0 T_k",
        "Md": "weights the discrete regulator used instead of Mk: zero",
        "Rd": "weights the discrete regulator used instead of Rk: R0 T_k",
        "L": "applied regulator gains, du_k = -L_k dxhat_k",
        "S": S,
        "Lambda": "R_k + Gamma_k' S_{k+1} Gamma_k of the regulator's own recursion",
        "cost_to_go": "true deterministic cost-to-go of the loop under L with exact state feedback (dx' X_k dx)",
        "H": "one-step-ahead predictor gains",
        "P": "prediction-error covariances P_k",
        "integral_error": "estimated relative error of each interval's integrals (0: time-invariant, exact by "
                          "Van Loan; else RK4 step doubling on the Jacobian grid)",
        "Gamma1": "response at t_{k+1} to a unit du_{k-1} held on [t_k, t_k + delay)",
        "Gamma2": "response at t_{k+1} to a unit du_k held on [t_k + delay, t_{k+1})",
        "Omega": "cost (9) over interval k as a quadratic form in (dx_k, du_{k-1}, du_k)",
        "Lu": "gain on the input still being held, du_k = -L_k dxhat - Lu_k du_{k-1}",
        "S_aug": "Riccati solution of the augmented state (dx_k, du_{k-1})",
        "cost_to_go_aug": "noise-free cost-to-go of the loop from (dx_k, du_{k-1}) under exact state feedback",
        "K": "current-estimator filter gains, dxf_k = dxhat_k + K_k (dy_k - C_k dxhat_k)",
        "P_filtered": "filtered error covariances cov[dx_k | y_0 .. y_k]",
    }
