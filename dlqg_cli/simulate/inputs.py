"""What a simulation is given: the compensator, the plant's uncertainty, and their checks."""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..checks import check_psd, frozen
from ..errors import ConfigError
from ..integrate import node_times
from ..methods import TimedLaw
from ..models.base import Model
from ..noise import XI_CONVENTIONS

__all__ = ["Compensator", "Uncertainty", "sqrt_psd", "is_diagonal", "check_square", "check_dimensions"]


@dataclass(frozen=True, eq=False)
class Compensator(TimedLaw):
    """The digital compensator and the ideal response it regulates about.

    Attributes
    ----------
    t_samples : ndarray, shape (N+1,)
        Sampling instants ``t_0 < ... < t_N = t_f``.
    substeps : int
        RK4 steps per sampling interval (as in the design).
    u_nominal : ndarray, shape (N, m)
        Ideal input ``u0_k``.
    x_nominal : ndarray, shape (N*substeps+1, n)
        Ideal state at the RK4 nodes (:func:`~dlqg_cli.integrate.node_times`).
    y_nominal : ndarray, shape (N, p)
        Ideal output ``y0_k = g(x0(t_k))``, ``k = 0 .. N-1``.
    Phi : ndarray, shape (N, n, n)
    Gamma : ndarray, shape (N, n, m)
    C : ndarray, shape (N, p, n)
        Output Jacobian at ``t_0 .. t_{N-1}``.
    L : ndarray, shape (N, m, n)
        Applied regulator gains: ``du_k = -L_k dxhat_k``.
    H : ndarray, shape (N, n, p)
        Predictor gains.
    dxhat0 : ndarray, shape (n,)
        ``xbar_0 - x0(t_0)`` (docs/mathematics.md erratum 4).
    shift_sample : int or None
        A sample ``0 < k0 < N`` where the nominal state changes (a hold law
        taking over at ``t_N`` of the design, about ``x_final``): up to
        ``t_{k0}`` the nominal is ``x_nominal[k0 * substeps]``, from there on
        ``x_nominal[k0 * substeps] - estimate_shift``.
    estimate_shift : ndarray, shape (n,), or None
        What the deviation estimate gains at ``t_{k0}`` so that the estimated
        state itself carries over: ``dxhat_{k0} += estimate_shift`` after the
        update of sample ``k0 - 1``. The cost of interval ``k0`` is taken
        about the new nominal; the statistics at ``t_{k0}`` about the old one.
    estimator, delay, Lu, Gamma1, Gamma2, K
        The timed law (:class:`~dlqg_cli.methods.TimedLaw`); ``K`` is required for ``"current"``.

    Raises
    ------
    ValueError
        If the shapes do not agree; the message names the array.
    """

    t_samples: NDArray
    substeps: int
    u_nominal: NDArray
    x_nominal: NDArray
    y_nominal: NDArray
    Phi: NDArray
    Gamma: NDArray
    C: NDArray
    L: NDArray
    H: NDArray
    dxhat0: NDArray
    shift_sample: int | None = None
    estimate_shift: NDArray | None = None

    def _check_timing(self, N: int, n: int, m: int, p: int) -> None:
        if self.estimator not in ("predictor", "current"):
            raise ValueError(f"estimator must be 'predictor' or 'current', got {self.estimator!r}")
        tau = float(self.delay)
        if not (np.isfinite(tau) and 0.0 <= tau < float(np.diff(self.t_samples).min())):
            raise ValueError(f"delay must satisfy 0 <= delay < the shortest interval, got {self.delay!r}")
        object.__setattr__(self, "delay", tau)
        for name, shape in (("Lu", (N, m, m)), ("Gamma1", (N, n, m)), ("Gamma2", (N, n, m)), ("K", (N, n, p))):
            a = getattr(self, name)
            if a is None:
                continue
            a = frozen(a)
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise ValueError(f"compensator array {name} has shape {a.shape}, expected {shape}, finite")
            object.__setattr__(self, name, a)
        if self.estimator == "current" and self.K is None:
            raise ValueError("the current estimator needs the filter gain K")
        if self.timed and self.shift_sample is not None:
            raise ValueError("a nominal shift (the hold law) is for the predictor without delay only")

    def __post_init__(self) -> None:
        for name in ("t_samples", "u_nominal", "x_nominal", "y_nominal", "Phi", "Gamma",
                     "C", "L", "H", "dxhat0"):
            object.__setattr__(self, name, frozen(getattr(self, name)))
        if not isinstance(self.substeps, numbers.Integral) or self.substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {self.substeps!r}")
        object.__setattr__(self, "substeps", int(self.substeps))
        t = self.t_samples
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"t_samples must have shape (N+1,) with N >= 1, got {t.shape}")
        if not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0):
            raise ValueError("t_samples must be finite and strictly increasing")
        N, s = t.size - 1, self.substeps
        if self.x_nominal.ndim != 2:
            raise ValueError(f"x_nominal must have shape (N*substeps+1, n), got {self.x_nominal.shape}")
        if self.u_nominal.ndim != 2:
            raise ValueError(f"u_nominal must have shape (N, m), got {self.u_nominal.shape}")
        if self.y_nominal.ndim != 2:
            raise ValueError(f"y_nominal must have shape (N, p), got {self.y_nominal.shape}")
        n, m, p = self.x_nominal.shape[1], self.u_nominal.shape[1], self.y_nominal.shape[1]
        expected = {
            "u_nominal": (N, m),
            "x_nominal": (N * s + 1, n),
            "y_nominal": (N, p),
            "Phi": (N, n, n),
            "Gamma": (N, n, m),
            "C": (N, p, n),
            "L": (N, m, n),
            "H": (N, n, p),
            "dxhat0": (n,),
        }
        for name, shape in expected.items():
            got = getattr(self, name).shape
            if got != shape:
                raise ValueError(
                    f"compensator array {name} has shape {got}, expected {shape} "
                    f"(N={N} samples, substeps={s}, n={n}, m={m}, p={p})"
                )
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"compensator array {name} has non-finite entries")
        self._check_timing(N, n, m, p)
        if (self.shift_sample is None) != (self.estimate_shift is None):
            raise ValueError("shift_sample and estimate_shift go together")
        if self.shift_sample is not None:
            k0 = self.shift_sample
            if not isinstance(k0, numbers.Integral) or not 0 < k0 < N:
                raise ValueError(f"shift_sample must be an integer in 1 .. {N - 1}, got {k0!r}")
            object.__setattr__(self, "shift_sample", int(k0))
            c = frozen(self.estimate_shift)
            if c.shape != (n,) or not np.all(np.isfinite(c)):
                raise ValueError(f"estimate_shift must be {n} finite numbers, got shape {c.shape}")
            object.__setattr__(self, "estimate_shift", c)

    @property
    def N(self) -> int:
        """Number of sampling intervals."""
        return self.t_samples.size - 1

    @property
    def n(self) -> int:
        return self.x_nominal.shape[1]

    @property
    def m(self) -> int:
        return self.u_nominal.shape[1]

    @property
    def p(self) -> int:
        return self.y_nominal.shape[1]

    @property
    def t_nodes(self) -> NDArray:
        """Times of the RK4 nodes, shape (N*substeps+1,)."""
        return node_times(self.t_samples, self.substeps)


@dataclass(frozen=True, eq=False)
class Uncertainty:
    """The stochastic part of the plant model (docs/mathematics.md 2).

    Attributes
    ----------
    x0_mean : ndarray, shape (n,)
        Mean initial state ``xbar_0``.
    Sigma0 : ndarray, shape (n, n)
        Covariance of the initial state (positive semi-definite).
    Xi : ndarray, shape (n, n)
        The process noise, read under ``Xi_convention``
        (:mod:`dlqg_cli.noise`): the intensity of white noise, or the
        covariance of a draw held constant over each RK4 step.
    Theta : ndarray, shape (p, p) or (N, p, p)
        Covariance of each sampled measurement error (constant or per sample).
    Xi_convention : {"intensity", "held_step_variance"}
    """

    x0_mean: NDArray
    Sigma0: NDArray
    Xi: NDArray
    Theta: NDArray
    Xi_convention: str = "intensity"

    def __post_init__(self) -> None:
        for name in ("x0_mean", "Sigma0", "Xi", "Theta"):
            object.__setattr__(self, name, frozen(getattr(self, name)))
        if self.Xi_convention not in XI_CONVENTIONS:
            raise ConfigError(f"expected one of {', '.join(XI_CONVENTIONS)}, got {self.Xi_convention!r}",
                              key="noise.Xi_convention")

    def scaled(self, s: float) -> "Uncertainty":
        """``Sigma0``, ``Xi`` and ``Theta`` times ``s`` (the validation of docs/mathematics.md 6)."""
        return Uncertainty(self.x0_mean, s * self.Sigma0, s * self.Xi, s * self.Theta, self.Xi_convention)


def is_diagonal(M: NDArray) -> bool:
    return np.count_nonzero(M - np.diag(np.diag(M))) == 0


def sqrt_psd(M: ArrayLike) -> NDArray:
    """A factor ``F`` with ``F F' = M`` for a symmetric positive semi-definite ``M``, or for each of a stack.

    Uses the eigen-decomposition with negative (round-off) eigenvalues set to
    zero, so a singular ``M`` is fine (Cholesky would fail). A diagonal ``M``
    gives the diagonal ``sqrt(M)`` exactly. A stack is factored in one
    vectorised call (a simulation factors one matrix per RK4 step: one call
    each cost ~10 ms of a 1000-run IBM simulation's 50).

    Parameters
    ----------
    M : array_like, shape (..., k, k)

    Returns
    -------
    F : ndarray, shape (..., k, k)
    """
    M = np.asarray(M, dtype=float)
    k = M.shape[-1]
    eye = np.eye(k)
    diagonal = ~np.any(np.where(eye.astype(bool), 0.0, M), axis=(-2, -1))
    F = np.sqrt(np.clip(np.diagonal(M, axis1=-2, axis2=-1), 0.0, None))[..., None, :] * eye
    full = ~diagonal  # (a 0-d mask for one matrix: M[full] is then a stack of one or none)
    if np.any(full):
        Mf = M[full]
        lam, V = np.linalg.eigh(0.5 * (Mf + np.swapaxes(Mf, -1, -2)))
        F[full] = V * np.sqrt(np.clip(lam, 0.0, None))[..., None, :]
    return F


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------
def check_square(M: ArrayLike, key: str, k: int, what: str) -> NDArray:
    M = np.asarray(M, dtype=float)
    if M.shape != (k, k):
        raise ConfigError(f"expected a {k}x{k} matrix ({what}), got shape {M.shape}", key=key)
    if not np.all(np.isfinite(M)):
        raise ConfigError("every entry must be finite", key=key)
    return check_psd(M, key)


def check_dimensions(plant: Model, comp: Compensator, unc: Uncertainty) -> None:
    for dim, what in (("n", "states"), ("m", "inputs"), ("p", "outputs")):
        a, b = getattr(plant, dim), getattr(comp, dim)
        if a != b:
            raise ConfigError(
                f"the simulated plant has {dim}={a} {what} but the compensator has {dim}={b}"
            )
    n, p, N = comp.n, comp.p, comp.N
    if unc.x0_mean.shape != (n,) or not np.all(np.isfinite(unc.x0_mean)):
        raise ConfigError(
            f"expected {n} finite numbers (n={n} states), got shape {unc.x0_mean.shape}",
            key="noise.x0_mean",
        )
    check_square(unc.Sigma0, "noise.Sigma0", n, f"n={n} states")
    check_square(unc.Xi, "noise.Xi", n, f"n={n} states")
    if unc.Theta.ndim == 3:
        if unc.Theta.shape != (N, p, p):
            raise ConfigError(
                f"expected shape ({p}, {p}) or ({N}, {p}, {p}) (p={p} outputs, N={N} samples), "
                f"got {unc.Theta.shape}",
                key="noise.Theta",
            )
        for Th in unc.Theta:
            check_square(Th, "noise.Theta", p, f"p={p} outputs")
    else:
        check_square(unc.Theta, "noise.Theta", p, f"p={p} outputs")


