"""A hold after t_f: the stationary digital LQG that keeps the plant at ``x_final``.

The designed compensator ends at ``t_N``; a real arm must then stay at the
target. When ``x_final`` is an equilibrium, ``f(x_final, u_eq) = 0`` for
some input ``u_eq`` (:func:`dlqg_cli.equilibrium.equilibrium_input`), the
linearisation about it is time-invariant, and so is its sampled-data
problem at sample time ``T``: its interval integrals are exact
block exponentials (:func:`dlqg_cli.design.van_loan_integrals`), and the
regulator and predictor recursions (docs/mathematics.md, 5.2-5.3) settle to the stationary
solutions of their discrete algebraic Riccati equations::

    S = Q + Phi' S Phi - (Phi' S Gamma + M) L,     L = (R + Gamma' S Gamma)^-1 (Gamma' S Phi + M')
    P = Phi P Phi' - H (C P C' + Theta) H' + W,    H = Phi P C' (C P C' + Theta)^-1

(solved here by the structure-preserving doubling algorithm; the tests
compare with scipy's ``solve_discrete_are`` and with the time-varying
recursions run to convergence). The compensator after ``t_N`` is the design's
on-line law (docs/mathematics.md, 5.4) with these constant matrices about
the nominal ``(x_final, u_eq, g(x_final))``;
its deviation estimate carries over from the last sample unchanged, which
attributes the nominal's terminal error ``x0(t_N) - x_final`` (the
optimiser's, 1e-14 for the IBM arm) to the plant: the regulator removes it.

In steady state ``z = (dx, e)`` (``e = dx - dxhat``) has the covariance ``Z``
of the discrete Lyapunov equation of the moment propagation (docs/mathematics.md, 5.5); its
``dx`` block is :attr:`HoldDesign.dx_covariance`, what a held Monte-Carlo
run must show, and the expected cost per second is
``(tr(S W) + tr(L' Lambda L P) + V) / T``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigError, NumericalError

__all__ = [
    "HoldDesign",
    "HOLD_DATASETS",
    "dare_doubling",
    "stationary_regulator",
    "stationary_predictor",
    "stationary_covariance",
    "hold_design",
    "hold_from_artifact",
    "hold_samples",
    "extend_compensator",
    "extend_integrals",
]

_EPS = float(np.finfo(float).eps)


@dataclass(frozen=True, eq=False)
class HoldDesign:
    """The stationary digital LQG about an equilibrium.

    Attributes
    ----------
    x_eq : ndarray, shape (n,)
    u_eq : ndarray, shape (m,)
    y_eq : ndarray, shape (p,)
    sample_time : float
    Phi, Gamma, Qk, Mk, Rk, Wk : ndarray
        Interval integrals (docs/mathematics.md, 5.1) of one interval of length ``T``:
        shapes (n, n), (n, m), (n, n), (n, m), (m, m), (n, n).
    Vk : float
    C : ndarray, shape (p, n)
    Theta : ndarray, shape (p, p)
    S : ndarray, shape (n, n)
        Stationary regulator Riccati solution.
    L : ndarray, shape (m, n)
        Stationary gain, ``du = -L dxhat``.
    Lambda : ndarray, shape (m, m)
        ``R + Gamma' S Gamma``.
    P : ndarray, shape (n, n)
        Stationary one-step prediction-error covariance.
    H : ndarray, shape (n, p)
        Stationary predictor gain.
    dx_covariance : ndarray, shape (n, n)
        Stationary covariance of ``dx`` at the samples under this loop.
    cost_rate : float
        Expected cost (9) per second in steady state.
    """

    x_eq: NDArray
    u_eq: NDArray
    y_eq: NDArray
    sample_time: float
    Phi: NDArray
    Gamma: NDArray
    Qk: NDArray
    Mk: NDArray
    Rk: NDArray
    Wk: NDArray
    Vk: float
    C: NDArray
    Theta: NDArray
    S: NDArray
    L: NDArray
    Lambda: NDArray
    P: NDArray
    H: NDArray
    dx_covariance: NDArray
    cost_rate: float

    _ARRAYS = ("x_eq", "u_eq", "y_eq", "Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "C", "Theta", "S", "L", "Lambda",
               "P", "H", "dx_covariance")

    DESCRIPTIONS = {
        "x_eq": "the state held after t_f: trajectory.x_final", "u_eq": "the input that holds it, f(x_eq, u_eq) = 0",
        "y_eq": "the output there, g(x_eq)", "Phi": "state transition of one sample time about x_eq (Van Loan)",
        "Gamma": "response to a unit input held over one sample time", "Qk": "interval integral int Phi' Q0 Phi dt",
        "Mk": "interval integral int Phi' Q0 Gamma dt", "Rk": "interval integral int (R0 + Gamma' Q0 Gamma) dt",
        "Wk": "discrete process-noise covariance of one interval", "Vk": "int tr(Q0 W(t)) dt over one interval",
        "C": "output Jacobian at x_eq", "Theta": "measurement-noise covariance the predictor assumes",
        "S": "stationary regulator Riccati solution (DARE)", "L": "stationary gain, du = -L dxhat after t_f",
        "Lambda": "R + Gamma' S Gamma", "P": "stationary prediction-error covariance (filter DARE)",
        "H": "stationary one-step-ahead predictor gain",
        "dx_covariance": "stationary covariance of dx = x - x_eq at the samples under the held loop",
        "sample_time": "T of the hold law, s", "cost_rate": "expected cost (9) per second in steady state",
    }

    def descriptions(self) -> dict[str, str]:
        """The ``description`` attribute of every dataset of :meth:`datasets`."""
        return {f"hold/{k}": v for k, v in self.DESCRIPTIONS.items()}

    def datasets(self) -> dict[str, NDArray]:
        """The ``hold/`` group of the design artifact."""
        out = {f"hold/{k}": getattr(self, k) for k in self._ARRAYS}
        out |= {"hold/Vk": np.float64(self.Vk), "hold/sample_time": np.float64(self.sample_time),
                "hold/cost_rate": np.float64(self.cost_rate)}
        return out


# --------------------------------------------------------------------------- Riccati
def dare_doubling(A: ArrayLike, G: ArrayLike, Hq: ArrayLike, *, max_iter: int = 100, what: str = "DARE") -> NDArray:
    """The stabilising solution of ``X = Hq + A' X (I + G X)^-1 A`` by doubling (SDA).

    ``A_{j+1} = A_j (I + G_j H_j)^-1 A_j``, ``G_{j+1} = G_j + A_j (I + G_j H_j)^-1 G_j A_j'``,
    ``H_{j+1} = H_j + A_j' H_j (I + G_j H_j)^-1 A_j``; ``H_j`` is the Riccati
    recursion after ``2^j`` steps from zero, so it converges quadratically
    when the closed loop is stable (Chu, Fan and Lin, 2005).

    Parameters
    ----------
    A, G, Hq : array_like, shape (n, n)
        ``G`` and ``Hq`` symmetric positive semidefinite.
    what : str
        Named in the error.

    Raises
    ------
    NumericalError
        No convergence in ``max_iter`` doublings (no stabilising solution:
        the pair is not stabilisable or detectable) or a singular step.
    """
    A = np.array(A, dtype=float)
    G = np.array(G, dtype=float)
    X = np.array(Hq, dtype=float)
    n = A.shape[0]
    eye = np.eye(n)
    with np.errstate(over="ignore", invalid="ignore"):  # divergence shows as non-finite X, handled below
        for _ in range(max_iter):
            W = eye + G @ X
            try:
                WA = np.linalg.solve(W, A)
                WG = np.linalg.solve(W, G)
            except np.linalg.LinAlgError:
                raise NumericalError(f"{what}: the doubling step is singular (no stabilising solution)") from None
            X_new = X + A.T @ X @ WA
            X_new = 0.5 * (X_new + X_new.T)
            G = G + A @ WG @ A.T
            G = 0.5 * (G + G.T)
            A = A @ WA
            if not np.all(np.isfinite(X_new)):
                break
            # 100 eps: the increments fall quadratically to round-off level, then stop changing X
            done = np.max(np.abs(X_new - X)) <= 1e2 * _EPS * max(1.0, np.max(np.abs(X_new)))
            X = X_new
            if done:
                return X
    raise NumericalError(f"{what}: no stationary solution (the doubling did not converge: is the plant "
                         "stabilisable and detectable at x_final?)")


def stationary_regulator(Phi, Gamma, Qk, Mk, Rk) -> tuple[NDArray, NDArray, NDArray]:
    """``S, L, Lambda`` of the stationary digital regulator (docs/mathematics.md, 5.2, with constant matrices).

    The cross term is removed first (``Phi~ = Phi - Gamma R^-1 M'``,
    ``Q~ = Q - M R^-1 M'``, ``G = Gamma R^-1 Gamma'``), then
    :func:`dare_doubling`; the gain is the time-varying regulator's formula.
    """
    Phi, Gamma, Qk, Mk, Rk = (np.asarray(a, dtype=float) for a in (Phi, Gamma, Qk, Mk, Rk))
    RiM = np.linalg.solve(Rk, Mk.T)
    At = Phi - Gamma @ RiM
    Qt = Qk - Mk @ RiM
    G = Gamma @ np.linalg.solve(Rk, Gamma.T)
    S = dare_doubling(At, 0.5 * (G + G.T), 0.5 * (Qt + Qt.T), what="hold regulator")
    Lam = Rk + Gamma.T @ S @ Gamma
    Lam = 0.5 * (Lam + Lam.T)
    L = np.linalg.solve(Lam, Gamma.T @ S @ Phi + Mk.T)
    return S, L, Lam


def stationary_predictor(Phi, C, Wk, Theta) -> tuple[NDArray, NDArray]:
    """``P, H`` of the stationary one-step-ahead predictor (docs/mathematics.md, 5.3, with constant matrices).

    The dual of the regulator: ``P = W + Phi P (I + C' Theta^-1 C P)^-1 Phi'``.
    """
    Phi, C, Wk, Theta = (np.asarray(a, dtype=float) for a in (Phi, C, Wk, Theta))
    G = C.T @ np.linalg.solve(Theta, C)
    P = dare_doubling(Phi.T, 0.5 * (G + G.T), Wk, what="hold predictor")
    Sy = C @ P @ C.T + Theta
    H = np.linalg.solve(Sy, C @ P @ Phi.T).T
    return P, H


def stationary_covariance(Phi, Gamma, C, L, H, Wk, Theta) -> NDArray:
    """Stationary covariance of ``z = (dx, e)`` at the samples, shape (2n, 2n).

    ``dx' = (Phi - Gamma L) dx + Gamma L e + w``, ``e' = (Phi - H C) e + w - H v``
    (the moment propagation of docs/mathematics.md, 5.5), ``cov w = W``, ``cov v = Theta``.

    Raises
    ------
    NumericalError
        The loop is not stable (no stationary covariance).
    """
    from scipy.linalg import solve_discrete_lyapunov

    n = Phi.shape[0]
    GL = Gamma @ L
    Acl = np.block([[Phi - GL, GL], [np.zeros((n, n)), Phi - H @ C]])
    rho = float(np.max(np.abs(np.linalg.eigvals(Acl))))
    if not rho < 1.0:
        raise NumericalError(f"hold: the stationary loop is not stable (spectral radius {rho:.6g})")
    Qz = np.block([[Wk, Wk], [Wk, Wk + H @ Theta @ H.T]])
    Z = solve_discrete_lyapunov(Acl, Qz)
    return 0.5 * (Z + Z.T)


# --------------------------------------------------------------------------- the design
def hold_design(model, x_final: ArrayLike | None, sample_time: float, Q0: ArrayLike, R0: ArrayLike,
                Xi: ArrayLike, Theta: ArrayLike, t: float = 0.0) -> HoldDesign:
    """The stationary digital LQG about ``x_final`` at sample time ``T``.

    Parameters
    ----------
    model : Model
        The design model (with its output map).
    x_final : array_like, shape (n,), or None
        ``trajectory.x_final``.
    sample_time : float
    Q0, R0 : array_like
        Weights of the cost (9).
    Xi : array_like, shape (n, n)
        Process-noise intensity.
    Theta : array_like, shape (p, p)
        Covariance of each sampled measurement error.
    t : float
        Time the model is evaluated at (``t_f``; models may depend on time).

    Raises
    ------
    ConfigError
        ``x_final`` is missing or not an equilibrium (the message names
        ``design.hold`` and says why).
    NumericalError
        The stationary Riccati equations have no stabilising solution.
    """
    from .design import van_loan_integrals
    from .equilibrium import equilibrium_input

    if x_final is None:
        raise ConfigError("needs trajectory.x_final, the state to hold after t_f", key="design.hold")
    try:
        eq = equilibrium_input(model, x_final, t, key="trajectory.x_final")
    except NumericalError as exc:
        raise ConfigError(f"the hold needs x_final to be an equilibrium, but {exc}", key="design.hold") from None
    x, u = np.array(eq.x), np.array(eq.u)
    A = np.asarray(model.dfdx(x, u, t), dtype=float)
    B = np.asarray(model.dfdu(x, u, t), dtype=float)
    C = np.asarray(model.dgdx(x, t), dtype=float)
    y = np.asarray(model.g(x, t), dtype=float)
    Xi = np.asarray(Xi, dtype=float)
    Theta = np.asarray(Theta, dtype=float)
    ii = van_loan_integrals(A, B, Q0, R0, Xi, sample_time)
    Phi, Gamma, Qk, Mk, Rk, Wk, Vk = (ii.Phi[0], ii.Gamma[0], ii.Qk[0], ii.Mk[0], ii.Rk[0], ii.Wk[0],
                                      float(ii.Vk[0]))
    S, L, Lam = stationary_regulator(Phi, Gamma, Qk, Mk, Rk)
    P, H = stationary_predictor(Phi, C, Wk, Theta)
    Z = stationary_covariance(Phi, Gamma, C, L, H, Wk, Theta)
    cost_rate = (np.trace(S @ Wk) + np.trace(L.T @ Lam @ L @ P) + Vk) / sample_time
    out = HoldDesign(x_eq=x, u_eq=u, y_eq=y, sample_time=float(sample_time), Phi=Phi, Gamma=Gamma, Qk=Qk, Mk=Mk,
                     Rk=Rk, Wk=Wk, Vk=Vk, C=C, Theta=Theta, S=S, L=L, Lambda=Lam, P=P, H=H,
                     dx_covariance=Z[: x.size, : x.size], cost_rate=float(cost_rate))
    for k in HoldDesign._ARRAYS:
        a = getattr(out, k)
        if not np.all(np.isfinite(a)):
            raise NumericalError(f"hold: {k} has non-finite entries")
        a.setflags(write=False)
    return out


#: The ``hold/`` group of a design artifact (optional: designs without ``design.hold`` lack it).
HOLD_DATASETS = tuple(f"hold/{k}" for k in (*HoldDesign._ARRAYS, "Vk", "sample_time", "cost_rate"))


def hold_from_artifact(art) -> HoldDesign | None:
    """The :class:`HoldDesign` stored in a design artifact's ``hold/`` group, or None.

    Raises
    ------
    ArtifactError
        A dataset of the group is missing (naming it).
    """
    if not any(k in art for k in HOLD_DATASETS):
        return None
    kw = {k: np.asarray(art[f"hold/{k}"], dtype=float) for k in HoldDesign._ARRAYS}
    return HoldDesign(**kw, Vk=float(art["hold/Vk"]), sample_time=float(art["hold/sample_time"]),
                      cost_rate=float(art["hold/cost_rate"]))


# --------------------------------------------------------------------------- running it
def hold_samples(hold_time: float, sample_time: float) -> int:
    """``ceil(hold_time / T)`` samples (a relative 1e-9 below an integer counts as that integer)."""
    if not (isinstance(hold_time, (int, float)) and math.isfinite(hold_time) and hold_time > 0):
        raise ConfigError(f"expected a positive number of seconds, got {hold_time!r}", key="--hold-time")
    return max(1, math.ceil(hold_time / sample_time * (1 - 1e-9)))


def extend_compensator(comp, hold: HoldDesign, samples: int):
    """The compensator of ``dlqg simulate`` followed by ``samples`` samples of the hold law.

    The nominal after ``t_N`` is ``x_final`` (at every node), ``u_eq`` and
    ``g(x_final)``; the matrices are the stationary ones. Returns a new
    :class:`~dlqg_cli.simulate.Compensator`.
    """
    from .simulate import Compensator

    K, s = samples, comp.substeps
    T = hold.sample_time

    def rep(a: NDArray) -> NDArray:
        return np.broadcast_to(a, (K,) + a.shape)

    return Compensator(
        t_samples=np.concatenate([comp.t_samples, comp.t_samples[-1] + T * np.arange(1, K + 1)]),
        substeps=s,
        u_nominal=np.concatenate([comp.u_nominal, rep(hold.u_eq)]),
        x_nominal=np.concatenate([comp.x_nominal, np.broadcast_to(hold.x_eq, (K * s, hold.x_eq.size))]),
        y_nominal=np.concatenate([comp.y_nominal, rep(hold.y_eq)]),
        Phi=np.concatenate([comp.Phi, rep(hold.Phi)]),
        Gamma=np.concatenate([comp.Gamma, rep(hold.Gamma)]),
        C=np.concatenate([comp.C, rep(hold.C)]),
        L=np.concatenate([comp.L, rep(hold.L)]),
        H=np.concatenate([comp.H, rep(hold.H)]),
        dxhat0=comp.dxhat0,
    )


def extend_integrals(ii, hold: HoldDesign, samples: int):
    """The design's interval integrals followed by ``samples`` copies of the hold interval's."""
    from .design import IntervalIntegrals

    def cat(name: str) -> NDArray:
        a = np.asarray(getattr(ii, name))
        h = np.asarray(getattr(hold, name), dtype=float)
        return np.concatenate([a, np.broadcast_to(h, (samples,) + h.shape)])

    return IntervalIntegrals(**{k: cat(k) for k in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk")})
