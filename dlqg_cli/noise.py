"""The process noise: the two readings of ``Xi``, and its covariance over one RK4 step.

Two readings of the paper's ``Xi`` (config key ``noise.Xi_convention``):

``"intensity"`` (the default; eq. 5)
    ``w`` is white noise of intensity ``Xi``: ``E w(t) w(s)' = Xi delta(t - s)``.
    Over a step of length ``h`` it adds a state increment of covariance
    ``W_h = int_0^h Phi(s) Xi Phi(s)' ds`` (about ``Xi h``).
``"held_step_variance"`` (the paper's section 5)
    ``w`` is a draw of ``N(0, Xi)`` held constant over each RK4 step of length
    ``h = T / substeps``: the standard deviation of each component of ``dx/dt``
    is then ``sqrt(Xi_ii)``, as the paper's choice of ``Xi`` ("10 % of the
    maximum of f") requires. Its covariance over a step equals that of white
    noise of intensity ``Xi h`` to second order in ``h`` (both are
    ``Xi h^2 + (A Xi + Xi A') h^3 / 2 + O(h^4)``), so the design uses the
    equivalent intensity ``Xi h`` (:func:`design_intensity`) and the
    simulation holds the draws (:mod:`dlqg_cli.simulate`).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConfigError

__all__ = ["XI_CONVENTIONS", "XiConvention", "design_intensity", "plant_noise", "step_covariance"]

PLANT_NOISE_KEYS = ("x0_mean", "Sigma0", "Xi", "Theta")
"""``[simulation]`` keys that give the simulated plant other noise than ``[noise]``."""

XiConvention = Literal["intensity", "held_step_variance"]
XI_CONVENTIONS: tuple[str, ...] = ("intensity", "held_step_variance")


def design_intensity(Xi: ArrayLike, convention: str, sample_times: ArrayLike, substeps: int) -> NDArray:
    """The white-noise intensity the design must use for *Xi* read under *convention*.

    Parameters
    ----------
    Xi : array_like, shape (n, n)
        ``noise.Xi`` of the config.
    convention : {"intensity", "held_step_variance"}
    sample_times : array_like, shape (N+1,)
        Sampling instants; under ``held_step_variance`` the RK4 step
        ``h = T / substeps`` must be the same on every interval (the
        equivalent intensity ``Xi h`` is then one matrix).
    substeps : int
        RK4 steps per sampling interval.

    Returns
    -------
    ndarray, shape (n, n)
        ``Xi`` (intensity) or ``Xi h`` (held step variance).

    Raises
    ------
    ConfigError
        Unknown convention, or unequal sampling intervals under ``held_step_variance``
        (key ``noise.Xi_convention``).
    """
    Xi = np.asarray(Xi, dtype=float)
    if convention == "intensity":
        return Xi
    if convention != "held_step_variance":
        raise ConfigError(f"expected one of {', '.join(XI_CONVENTIONS)}, got {convention!r}",
                          key="noise.Xi_convention")
    T = np.diff(np.asarray(sample_times, dtype=float))
    if T.size == 0 or np.ptp(T) > 1e-9 * T.max():
        raise ConfigError("'held_step_variance' needs equal sampling intervals (the held step is T/substeps)",
                          key="noise.Xi_convention")
    return Xi * (float(T.mean()) / substeps)


def plant_noise(noise: Any, simulation: Any) -> tuple[dict[str, NDArray], list[str]]:
    """The simulated plant's noise: ``[noise]`` with the ``[simulation]`` overrides.

    Parameters
    ----------
    noise, simulation : config sections
        With attributes ``x0_mean, Sigma0, Xi, Theta`` (``None`` in
        *simulation* where not overridden).

    Returns
    -------
    values : dict
        ``x0_mean, Sigma0, Xi, Theta`` of the plant's truth.
    differ : list of str
        The keys whose truth differs from what the design assumed.
    """
    values, differ = {}, []
    for key in PLANT_NOISE_KEYS:
        design_value = np.asarray(getattr(noise, key), dtype=float)
        override = getattr(simulation, key, None)
        value = design_value if override is None else np.asarray(override, dtype=float)
        values[key] = value
        if value.shape != design_value.shape or not np.array_equal(value, design_value):
            differ.append(key)
    return values, differ


def step_covariance(A: ArrayLike, Xi: ArrayLike, h: float) -> NDArray:
    """``W_h = int_0^h exp(A s) Xi exp(A' s) ds``, exact to round-off, for a stack of ``A``.

    The covariance of the state increment that white noise of intensity
    ``Xi`` adds over a step of length ``h`` of ``dx/dt = A x + w``. By the
    Taylor series of ``W`` and ``Phi = exp(A h)`` on ``h / 2^j`` with
    ``||A|| h / 2^j <= 1/2`` and ``j`` doublings
    ``W_2h = W_h + Phi_h W_h Phi_h'`` (scaling and squaring).

    Parameters
    ----------
    A : array_like, shape (..., n, n)
    Xi : array_like, shape (n, n)
    h : float

    Returns
    -------
    W : ndarray, shape (..., n, n), symmetric
    """
    A = np.asarray(A, dtype=float)
    Xi = np.asarray(Xi, dtype=float)
    norm = float(np.abs(A).sum(axis=-1).max()) * h if A.size else 0.0
    j = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    hs = h / 2**j
    At = np.swapaxes(A, -1, -2)
    # series: W = sum_k X_k with X_0 = Xi hs, X_{k+1} = (A X_k + X_k A') hs / (k + 2);
    # Phi = sum_k P_k with P_0 = I, P_{k+1} = A P_k hs / (k + 1). ||A hs|| <= 1/2: 30 terms
    # bring the remainder below 2^-30 / 30! (far below round-off); the sum stops sooner, once a
    # term no longer changes a single bit of either sum (the later ones are smaller still)
    X = np.broadcast_to(Xi * hs, A.shape).copy()
    W = X.copy()
    P = np.broadcast_to(np.eye(A.shape[-1]), A.shape).copy()
    Phi = P.copy()
    for k in range(30):
        X = (A @ X + X @ At) * (hs / (k + 2))
        P = (A @ P) * (hs / (k + 1))
        W_next, Phi_next = W + X, Phi + P
        if np.array_equal(W_next, W) and np.array_equal(Phi_next, Phi):
            break
        W, Phi = W_next, Phi_next
    for _ in range(j):
        W = W + Phi @ W @ np.swapaxes(Phi, -1, -2)
        Phi = Phi @ Phi
    return 0.5 * (W + np.swapaxes(W, -1, -2))
