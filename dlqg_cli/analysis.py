"""Can the loop work at all? Controllability and reconstructibility of the sampled linearization.

The digital LQG compensator is only as good as the perturbation model it is
designed for: where the sampled linearization

    dx_{k+1} = Phi_k dx_k + Gamma_k du_k,     dy_k = C_k dx_k

is not controllable over a few samples the regulator's gains grow without
bound, and where it is not reconstructible the predictor cannot track a
direction of the state and its error drifts. Sampling makes both worse than
in continuous time (a piecewise-constant input reaches less, and samples see
less than a continuous measurement), and a sample time near a pathological one
(two modes whose frequencies differ by a multiple of 2 pi / T) loses them
altogether. This module measures both over finite windows of samples, in the
terms of the time-varying theory (windowed Gramians), and the continuous-time
counterparts over the same windows, so that what sampling costs is visible.

Gramians (window of J intervals starting at sample k)
----------------------------------------------------
*J-step reachability* -- the states reachable at ``t_{k+J}`` from
``dx_k = 0`` by inputs on ``[t_k, t_{k+J})`` of unit energy
``sum_i du_i' R0 du_i T_i <= 1`` (the input term of the cost)::

    Wr(k, J) = sum_{i=k}^{k+J-1} Phi(k+J, i+1) Gamma_i (R0 T_i)^-1 Gamma_i' Phi(k+J, i+1)'

with ``Phi(j, i) = Phi_{j-1} ... Phi_i``. Its continuous counterpart takes any
input of the same energy ``int du' R0 du dt <= 1``::

    Wr_c(k, J) = int_{t_k}^{t_{k+J}} Phi(t_{k+J}, s) B0 R0^-1 B0' Phi(t_{k+J}, s)' ds  >=  Wr(k, J)

(piecewise-constant inputs are some of those inputs: the difference is what
sampling costs, positive semi-definite).

*K-step reconstructibility* -- how well ``dx_k`` is seen by the samples
``dy_k .. dy_{k+K-1}``, each with the measurement noise covariance Theta (the
Fisher information of ``dx_k``)::

    Wo(k, K) = sum_{i=k}^{k+K-1} Phi(i, k)' C_i' Theta^-1 C_i Phi(i, k)

and its continuous counterpart, a continuous measurement of the same
information rate (intensity ``Theta T_i``, the output Jacobian held at its
sample value ``C_i`` over interval ``i``, where the linearization records it)::

    Wo_c(k, K) = sum_i Phi(t_i, t_k)' [int_0^{T_i} Phi_i(s)' C_i' (Theta T_i)^-1 C_i Phi_i(s) ds] Phi(t_i, t_k)

The continuous interval integrals are the design's own
(:func:`~dlqg_cli.design.interval_integrals`: Van Loan where the Jacobians are
constant over an interval, else RK4 on the linearization's grid).

Scaling (why the verdict does not depend on units)
--------------------------------------------------
Inputs enter through R0 and outputs through Theta, which carry their units, so
the Gramians transform as ``D W D`` when the states are re-expressed in other
units (``x' = D x``, D diagonal). The states are measured in the units of what
the *continuous* counterpart reaches (sees) over the same window: with
``Dc = diag(W_c)``, the scaled Gramians are

    sampled:     Dc^-1/2 W   Dc^-1/2        (what sampling keeps of it)
    continuous:  Dc^-1/2 W_c Dc^-1/2        (ones on the diagonal)

and both are invariant under any such change of units. Their smallest
eigenvalue is the *smallest scaled singular value* sigma (in [0, 1] for
reachability, where ``W <= W_c``): 0 exactly when some combination of states is
not reached (seen) at all, and a round-off-sized sigma where sampling loses a
direction that continuous time has (the oscillator sampled at omega_d T = pi:
the velocity is reached to 1e-31 of its continuous reach). The *condition
number* is the ratio of the largest to the smallest eigenvalue. A state whose
continuous diagonal entry is at round-off level (below ``n eps`` times the same
Gramian built from the entries' magnitudes, which scales alike) is not reached
at all, in either: sigma = 0.

A window is *lost* when ``sigma < rtol``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "reachability_gramians",
    "reconstructibility_gramians",
    "scaled_spectrum",
    "WindowAnalysis",
    "StructureAnalysis",
    "analyse",
    "lost_intervals",
]

#: The kinds of Gramian, as named in artifacts and messages.
KINDS = ("reachability", "reconstructibility")

#: What a :class:`WindowAnalysis` records per kind: its attribute, the shape in the symbols of
#: :mod:`dlqg_cli.schema` (``W`` windows), and what it is. The design artifact's ``analysis/``
#: group stores each as ``analysis/<kind>/<name>``, beside the windows' ``t_start`` and ``t_end``.
FIELDS = {
    "sampled": (("W", "n", "n"), "Gramian of the sampled linearization over each window"),
    "continuous": (("W", "n", "n"), "Gramian of its continuous counterpart over each window"),
    "sigma": (("W",), "smallest scaled singular value of the sampled Gramian, per window"),
    "sigma_continuous": (("W",), "smallest scaled singular value of the continuous Gramian, per window"),
    "cond": (("W",), "condition number of the scaled sampled Gramian, per window (inf where singular)"),
    "cond_continuous": (("W",), "condition number of the scaled continuous Gramian, per window"),
    "horizon": (("n", "n"), "Gramian of the sampled linearization over the whole horizon [t_0, t_N]"),
    "horizon_continuous": (("n", "n"), "Gramian of the continuous counterpart over the whole horizon"),
}
WINDOWS = {"t_start": "start t_k of each window [t_k, t_k+J], s", "t_end": "end t_k+J of each window, s"}


def _check(Phi: NDArray, other: NDArray, window: int, what: str) -> int:
    if Phi.ndim != 3 or Phi.shape[1] != Phi.shape[2]:
        raise ValueError(f"Phi must have shape (N, n, n), got {Phi.shape}")
    if other.shape[0] != Phi.shape[0]:
        raise ValueError(f"{what} must have N = {Phi.shape[0]} entries along its first axis, got {other.shape}")
    N = Phi.shape[0]
    if not isinstance(window, (int, np.integer)) or not 1 <= window <= N:
        raise ValueError(f"window must be an integer in 1 .. N = {N}, got {window!r}")
    return N


def _forward_windows(Phi: NDArray, inc: NDArray, window: int) -> NDArray:
    """``sum_{i=k}^{k+J-1} Phi(k+J, i+1) inc_i Phi(k+J, i+1)'`` for every k = 0 .. N - J."""
    N, J = Phi.shape[0], window
    starts = np.arange(N - J + 1)
    W = np.zeros((starts.size,) + inc.shape[1:])
    for j in range(J):
        P = Phi[starts + j]
        W = P @ W @ P.transpose(0, 2, 1) + inc[starts + j]
    return W


def _backward_windows(Phi: NDArray, inc: NDArray, window: int) -> NDArray:
    """``sum_{i=k}^{k+K-1} Phi(i, k)' inc_i Phi(i, k)`` for every k = 0 .. N - K."""
    N, K = Phi.shape[0], window
    starts = np.arange(N - K + 1)
    W = inc[starts + K - 1].copy()
    for j in range(K - 2, -1, -1):
        P = Phi[starts + j]
        W = inc[starts + j] + P.transpose(0, 2, 1) @ W @ P
    return W


def _sym(W: NDArray) -> NDArray:
    return 0.5 * (W + W.swapaxes(-1, -2))


def _input_columns(Gamma: NDArray, R0: ArrayLike, T: NDArray) -> NDArray:
    """``Gamma_i (R0 T_i)^-1/2`` (through R0's Cholesky factor): ``inc_i = G_i G_i'``."""
    Lr = np.linalg.cholesky(np.asarray(R0, dtype=float))
    return np.linalg.solve(Lr, Gamma.transpose(0, 2, 1)).transpose(0, 2, 1) / np.sqrt(T)[:, None, None]


def _output_rows(C: NDArray, Theta: ArrayLike) -> NDArray:
    """``Theta^-1/2 C_i`` (through Theta's Cholesky factor): ``inc_i = Cs_i' Cs_i``."""
    return np.linalg.solve(np.linalg.cholesky(np.asarray(Theta, dtype=float)), C)


def reachability_gramians(Phi: ArrayLike, Gamma: ArrayLike, R0: ArrayLike, T: ArrayLike,
                          window: int) -> NDArray:
    """The J-step reachability Gramians ``Wr(k, J)`` of the sampled system, k = 0 .. N - J.

    Parameters
    ----------
    Phi : array_like, shape (N, n, n)
    Gamma : array_like, shape (N, n, m)
    R0 : array_like, shape (m, m)
        Input weight: inputs of unit energy ``sum du' R0 du T_i``.
    T : array_like, shape (N,)
        The sampling intervals ``T_i``.
    window : int
        J, in 1 .. N.

    Returns
    -------
    ndarray, shape (N - J + 1, n, n)
    """
    Phi, Gamma = np.asarray(Phi, dtype=float), np.asarray(Gamma, dtype=float)
    _check(Phi, Gamma, window, "Gamma")
    G = _input_columns(Gamma, R0, np.asarray(T, dtype=float))
    return _sym(_forward_windows(Phi, G @ G.transpose(0, 2, 1), window))


def reconstructibility_gramians(Phi: ArrayLike, C: ArrayLike, Theta: ArrayLike, window: int) -> NDArray:
    """The K-step reconstructibility Gramians ``Wo(k, K)`` of the sampled system, k = 0 .. N - K.

    Parameters
    ----------
    Phi : array_like, shape (N, n, n)
    C : array_like, shape (N, p, n)
        The output Jacobian at ``t_0 .. t_{N-1}``.
    Theta : array_like, shape (p, p)
        Measurement-noise covariance of one sample.
    window : int
        K, in 1 .. N.

    Returns
    -------
    ndarray, shape (N - K + 1, n, n)
    """
    Phi, C = np.asarray(Phi, dtype=float), np.asarray(C, dtype=float)
    _check(Phi, C, window, "C")
    Cs = _output_rows(C, Theta)
    return _sym(_backward_windows(Phi, Cs.transpose(0, 2, 1) @ Cs, window))


def scaled_spectrum(W: ArrayLike, scale: ArrayLike | None = None,
                    magnitude: ArrayLike | None = None) -> tuple[NDArray, NDArray]:
    """Smallest scaled singular value and condition number of Gramians (the module's scaling).

    Parameters
    ----------
    W : array_like, shape (..., n, n)
        Symmetric positive semi-definite Gramians.
    scale : array_like, shape (..., n, n), optional
        The Gramians whose diagonal sets the state units (the continuous
        counterparts); default ``W`` itself.
    magnitude : array_like, shape (..., n, n), optional
        ``scale`` built from the entries' magnitudes: a diagonal entry of
        ``scale`` below ``n eps`` times its magnitude is round-off, a state
        not reached (seen) at all.

    Returns
    -------
    sigma : ndarray, shape (...)
        ``lambda_min`` of ``diag(scale)^-1/2 W diag(scale)^-1/2``, 0 where a
        state is not reached.
    cond : ndarray, shape (...)
        ``lambda_max / lambda_min`` of the same (inf where sigma is 0).
    """
    W = np.asarray(W, dtype=float)
    n = W.shape[-1]
    d = np.diagonal(W if scale is None else np.asarray(scale, dtype=float), axis1=-2, axis2=-1)
    floor = 0.0 if magnitude is None else n * np.finfo(float).eps * np.diagonal(np.asarray(magnitude), axis1=-2,
                                                                                 axis2=-1)
    live = d > floor
    r = np.where(live, 1.0 / np.sqrt(np.where(live, d, 1.0)), 0.0)
    lam = np.linalg.eigvalsh(_sym(r[..., :, None] * W * r[..., None, :]))
    sigma = np.where(live.all(axis=-1), np.clip(lam[..., 0], 0.0, None), 0.0)
    with np.errstate(divide="ignore"):
        cond = np.where(sigma > 0, lam[..., -1] / np.where(sigma > 0, sigma, 1.0), np.inf)
    return sigma, cond


@dataclass(frozen=True, eq=False)
class WindowAnalysis:
    """One property (reachability or reconstructibility) over every window of ``window`` intervals.

    Attributes
    ----------
    kind : {"reachability", "reconstructibility"}
    window : int
        J (or K): intervals per window.
    t_start, t_end : ndarray, shape (W,)
        Each window ``[t_k, t_{k+J}]``, ``W = N - J + 1``.
    sampled, continuous : ndarray, shape (W, n, n)
        The Gramians of the sampled system and of its continuous counterpart.
    sigma, sigma_continuous : ndarray, shape (W,)
        Smallest scaled singular values (:func:`scaled_spectrum`).
    cond, cond_continuous : ndarray, shape (W,)
        Condition numbers of the scaled Gramians.
    horizon, horizon_continuous : ndarray, shape (n, n)
        The Gramians over the whole horizon ``[t_0, t_N]``.
    sigma_horizon, sigma_horizon_continuous : float
    """

    kind: str
    window: int
    t_start: NDArray
    t_end: NDArray
    sampled: NDArray
    continuous: NDArray
    sigma: NDArray
    cond: NDArray
    sigma_continuous: NDArray
    cond_continuous: NDArray
    horizon: NDArray
    horizon_continuous: NDArray
    sigma_horizon: float
    sigma_horizon_continuous: float

    def lost(self, rtol: float) -> list[tuple[float, float, float]]:
        """The stretches of time where some window's sigma < ``rtol``: ``(t_from, t_to, smallest sigma)``."""
        return lost_intervals(self.t_start, self.t_end, self.sigma, rtol)


def lost_intervals(t_start: ArrayLike, t_end: ArrayLike, sigma: ArrayLike,
                   rtol: float) -> list[tuple[float, float, float]]:
    """Merge the windows with ``sigma < rtol`` into stretches ``(t_from, t_to, smallest sigma)``.

    Overlapping or touching windows join one stretch.
    """
    t_start, t_end, sigma = (np.asarray(a, dtype=float) for a in (t_start, t_end, sigma))
    out: list[tuple[float, float, float]] = []
    for k in np.flatnonzero(sigma < rtol):
        a, b, s = float(t_start[k]), float(t_end[k]), float(sigma[k])
        if out and a <= out[-1][1]:
            a0, b0, s0 = out[-1]
            out[-1] = (a0, max(b0, b), min(s0, s))
        else:
            out.append((a, b, s))
    return out


@dataclass(frozen=True, eq=False)
class StructureAnalysis:
    """Reachability and reconstructibility of a sampled linearization (:func:`analyse`)."""

    reachability: WindowAnalysis
    reconstructibility: WindowAnalysis
    rtol: float

    def losses(self) -> list[tuple[str, int, float, float, float]]:
        """Every lost stretch: ``(kind, window, t_from, t_to, smallest sigma)``, reachability first."""
        return [(w.kind, w.window, *lost) for w in (self.reachability, self.reconstructibility)
                for lost in w.lost(self.rtol)]

    def messages(self) -> list[str]:
        """One line per lost stretch, as the design stage warns."""
        word = {"reachability": "controllable", "reconstructibility": "reconstructible"}
        return [f"the sampled linearization is not {window}-step {word[kind]} on [{a:.4g}, {b:.4g}] s: "
                f"smallest scaled singular value {s:.2g}" for kind, window, a, b, s in self.losses()]


def _continuous_reach_increments(t: NDArray, t_grid: NDArray, A: NDArray, B: NDArray, R0: NDArray,
                                 substeps: int) -> tuple[NDArray, NDArray]:
    """``int Phi(t_{i+1}, s) B0 R0^-1 B0' Phi(t_{i+1}, s)' ds`` per interval, and the Phi it used.

    The design's process-noise integral ``W_i`` with the intensity ``B0 R0^-1 B0'``.
    """
    from .design import interval_integrals

    n, m = A.shape[-1], B.shape[-1]
    BRB = B @ np.linalg.solve(R0, B.swapaxes(-1, -2))  # B0 R0^-1 B0' on the grid
    ii = interval_integrals(t, t_grid, A, B, np.zeros((n, n)), np.eye(m), _sym(BRB), substeps)
    return np.asarray(ii.Wk), np.asarray(ii.Phi)


def _continuous_seen_increments(t: NDArray, t_grid: NDArray, A: NDArray, B: NDArray, C: NDArray,
                                Theta: NDArray, substeps: int, T: NDArray | None = None) -> NDArray:
    """``int_{t_i}^{t_i+1} Phi(s, t_i)' Q_i Phi(s, t_i) ds``, ``Q_i = C_i' (Theta T_i)^-1 C_i``, per interval.

    In reversed time ``r = t_i + t_i+1 - s`` the integrand is ``Psi(t_i+1, r) Q_i
    Psi(t_i+1, r)'`` for the transition matrix ``Psi`` of ``A0(t_i + t_i+1 - r)'``
    (both start from I and obey the same equation), so the integral is the
    design's process-noise integral ``W_i`` of that system with the intensity
    ``Q_i``: one pass over all intervals. Each interval's grid (nodes and
    midpoints, equally spaced) maps onto itself when reversed.
    """
    from .design import interval_integrals

    N, n, m = C.shape[0], A.shape[-1], B.shape[-1]
    Cs = _output_rows(C, Theta)
    T = np.diff(t) if T is None else T  # the sampling intervals' (t may be a finer grid's instants)
    Q = Cs.transpose(0, 2, 1) @ Cs / T[:, None, None]  # (N, n, n)
    A_rev = np.ascontiguousarray(A[:, ::-1].swapaxes(-1, -2))
    Xi = np.ascontiguousarray(np.broadcast_to(Q[:, None], A.shape))
    ii = interval_integrals(t, t_grid, A_rev, np.zeros_like(B), np.zeros((n, n)), np.eye(m), Xi, substeps)
    return _sym(np.asarray(ii.Wk))


def _split_increments(t: NDArray, t_grid: NDArray, A: NDArray, B: NDArray, C: NDArray, R0: NDArray,
                      Theta: NDArray, substeps: int) -> tuple[NDArray, NDArray, NDArray]:
    """The continuous increments of each interval from a grid of its two parts (a computation delay).

    Row ``2k`` of the grid is ``[t_k, t_k + tau]``, row ``2k+1`` is ``[t_k + tau, t_{k+1}]``
    (:func:`~dlqg_cli.design.timing.switching_grid`). The parts compose exactly:
    ``W = Phi_b W_a Phi_b' + W_b``, ``Phi = Phi_b Phi_a`` and the observed increment
    ``O = O_a + Phi_a' O_b Phi_a`` (both parts with the interval's ``C_k``, ``T_k``).
    """
    ts = np.append(t_grid[:, 0], t_grid[-1, -1])
    Wsub, Psub = _continuous_reach_increments(ts, t_grid, A, B, R0, substeps)
    Osub = _continuous_seen_increments(ts, t_grid, A, B, np.repeat(C, 2, axis=0), Theta, substeps,
                                       T=np.repeat(np.diff(t), 2))
    Pa, Pb = Psub[0::2], Psub[1::2]
    PbT, PaT = Pb.swapaxes(-1, -2), Pa.swapaxes(-1, -2)
    W = _sym(Pb @ Wsub[0::2] @ PbT + Wsub[1::2])
    O = _sym(Osub[0::2] + PaT @ Osub[1::2] @ Pa)
    return W, Pb @ Pa, O


def analyse(
    t_samples: ArrayLike,
    t_grid: ArrayLike,
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    Phi: ArrayLike,
    Gamma: ArrayLike,
    R0: ArrayLike,
    Theta: ArrayLike,
    substeps: int,
    *,
    window: int | None = None,
    rtol: float = 1e-8,
) -> StructureAnalysis:
    """Windowed reachability and reconstructibility, sampled against continuous.

    Parameters
    ----------
    t_samples : array_like, shape (N+1,)
    t_grid, A, B : array_like
        The linearization on its per-interval grid, as
        :func:`~dlqg_cli.design.interval_integrals` takes them:
        shapes (N, 2s+1), (N, 2s+1, n, n), (N, 2s+1, n, m); or on the switching grid of a
        computation delay, ``2N`` rows (:func:`_split_increments`).
    C : array_like, shape (N, p, n)
    Phi, Gamma : array_like, shapes (N, n, n), (N, n, m)
        The sampled system (the design's interval integrals).
    R0 : array_like, shape (m, m)
        Input weight, positive definite: the input scaling.
    Theta : array_like, shape (p, p)
        Measurement-noise covariance, positive definite: the output scaling.
    substeps : int
        RK4 steps of the linearization's grid per interval.
    window : int, optional
        J = K, intervals per window (default ``min(2 n, N)``).
    rtol : float
        A window is lost where its smallest scaled singular value is below.

    Returns
    -------
    StructureAnalysis
    """
    t = np.asarray(t_samples, dtype=float)
    t_grid, A, B, C = (np.asarray(a, dtype=float) for a in (t_grid, A, B, C))
    Phi, Gamma = np.asarray(Phi, dtype=float), np.asarray(Gamma, dtype=float)
    R0, Theta = np.asarray(R0, dtype=float), np.asarray(Theta, dtype=float)
    N, n = Phi.shape[0], Phi.shape[1]
    J = min(2 * n, N) if window is None else window
    _check(Phi, Gamma, J, "Gamma")
    T = np.diff(t)

    if t_grid.shape[0] == 2 * N:
        reach_inc, Phi_c, seen_inc = _split_increments(t, t_grid, A, B, C, R0, Theta, substeps)
    else:
        reach_inc, Phi_c = _continuous_reach_increments(t, t_grid, A, B, R0, substeps)
        seen_inc = _continuous_seen_increments(t, t_grid, A, B, C, Theta, substeps)
    continuous_inc = {"reachability": reach_inc, "reconstructibility": seen_inc}
    sampled = {"reachability": lambda w: reachability_gramians(Phi, Gamma, R0, T, w),
               "reconstructibility": lambda w: reconstructibility_gramians(Phi, C, Theta, w)}

    out = {}
    for kind in KINDS:
        windows = _forward_windows if kind == "reachability" else _backward_windows
        inc_c = continuous_inc[kind]
        Wc, W = _sym(windows(Phi_c, inc_c, J)), sampled[kind](J)
        Hc, H = _sym(windows(Phi_c, inc_c, N))[0], sampled[kind](N)[0]
        # the round-off scale of the continuous Gramians' diagonals
        Wm, Hm = windows(np.abs(Phi_c), np.abs(inc_c), J), windows(np.abs(Phi_c), np.abs(inc_c), N)[0]
        sigma, cond = scaled_spectrum(W, Wc, Wm)
        sigma_c, cond_c = scaled_spectrum(Wc, Wc, Wm)
        out[kind] = WindowAnalysis(
            kind=kind, window=J, t_start=t[: N - J + 1], t_end=t[J:], sampled=W, continuous=Wc,
            sigma=sigma, cond=cond, sigma_continuous=sigma_c, cond_continuous=cond_c, horizon=H,
            horizon_continuous=Hc, sigma_horizon=float(scaled_spectrum(H, Hc, Hm)[0]),
            sigma_horizon_continuous=float(scaled_spectrum(Hc, Hc, Hm)[0]))
    return StructureAnalysis(reachability=out["reachability"], reconstructibility=out["reconstructibility"],
                             rtol=float(rtol))
