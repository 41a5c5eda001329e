"""Everything a simulation computes once and both engines share (read-only).

A :class:`Plan` holds the validated options, the cost weights as factors, the
noise factors of every RK4 step and the compensator's per-sample matrices. It
also fixes the layout of the random numbers each block draws
(:meth:`Plan.block_draws`), which is what makes the two engines see the same
noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import NumericalError
from ..models.base import Model
from ..noise import step_covariance
from .inputs import Compensator, Uncertainty, is_diagonal, sqrt_psd

__all__ = ["BLOCK_SIZE", "Plan", "default_chunk"]

BLOCK_SIZE = 64
"""Runs per random-number block (the unit of reproducibility)."""


@dataclass(frozen=True, eq=False)
class Plan:
    """The shared set-up of one simulation; build it with :meth:`Plan.build`.

    Attributes (shapes; ``S = N * substeps`` design steps)
    ----------
    held : bool
        Noise held over each design RK4 step (``Xi_convention = "held_step_variance"``).
    steps_per_interval : int
        Plant RK4 steps per sampling interval, ``substeps * noise_substeps``.
    noise_draws : int
        Process-noise vectors drawn per interval and run: one per plant step
        (white noise) or one per design step (held noise).
    noise_factor : ndarray, shape (S, n, n)
        White noise: ``G G' = W_hf`` of each design step (its ``q`` plant
        steps share it). Held noise: ``G G' = Xi`` on every step.
    sqrt_w : ndarray, shape (S+1,)
        Square roots of the trapezoid weights of the design nodes.
    q_factor : ndarray, shape (n, n)
        ``dx' Q0 dx = |q_factor dx|^2``.
    shift_node, shift_sqrt_w, estimate_shift : int, float, ndarray (n,)
        Where the compensator's nominal changes (``Compensator.shift_sample``
        times ``substeps``; -1: nowhere), the square root of the trapezoid
        weight that node has in the interval after it (left out of
        ``sqrt_w``), and the change: that weight applies to ``dx + estimate_shift``.
    """

    plant: Model
    comp: Compensator
    runs: int
    seed: int
    open_loop: bool
    lim: NDArray | None
    q: int
    R_store: int
    held: bool
    Q0: NDArray
    R0: NDArray
    F0: NDArray
    x0_mean: NDArray
    sig0: NDArray
    noise_factor: NDArray
    th_factor: NDArray
    sqrt_w: NDArray
    q_factor: NDArray
    q_diag: NDArray | None
    shift_node: int = -1
    shift_sqrt_w: float = 0.0
    estimate_shift: NDArray | None = None
    max_diverged_fraction: float = 0.0

    @classmethod
    def build(cls, plant: Model, comp: Compensator, unc: Uncertainty, Q0, R0, F0, *, runs: int, seed: int,
              open_loop: bool, lim: NDArray | None, q: int, R_store: int,
              max_diverged_fraction: float = 0.0) -> "Plan":
        N, s = comp.N, comp.substeps
        T = np.diff(comp.t_samples)
        h = T / s
        w = np.zeros(N * s + 1)
        for k in range(N):
            w[k * s : (k + 1) * s + 1] += h[k] * np.r_[0.5, np.ones(s - 1), 0.5]
        shift_node, shift_w = -1, 0.0
        if comp.shift_sample is not None:  # interval k0's half of node k0 s is taken about the new nominal
            shift_node, shift_w = comp.shift_sample * s, 0.5 * h[comp.shift_sample]
            w[shift_node] -= shift_w
        held = unc.Xi_convention == "held_step_variance"
        if held:
            noise = np.broadcast_to(sqrt_psd(unc.Xi), (N * s, comp.n, comp.n))
        else:
            noise = _white_noise_factors(plant, comp, unc.Xi, q)
        Th = unc.Theta if unc.Theta.ndim == 3 else np.broadcast_to(unc.Theta, (N,) + unc.Theta.shape)
        return cls(
            plant=plant, comp=comp, runs=runs, seed=seed, open_loop=open_loop, lim=lim, q=q, R_store=R_store,
            held=held, Q0=Q0, R0=R0, F0=F0, x0_mean=unc.x0_mean, sig0=sqrt_psd(unc.Sigma0),
            noise_factor=np.ascontiguousarray(noise), th_factor=sqrt_psd(Th),
            sqrt_w=np.sqrt(w), q_factor=sqrt_psd(Q0).T,
            q_diag=np.sqrt(np.clip(np.diag(Q0), 0, None)) if is_diagonal(Q0) else None,
            shift_node=shift_node, shift_sqrt_w=float(np.sqrt(shift_w)),
            estimate_shift=None if comp.shift_sample is None else np.asarray(comp.estimate_shift, dtype=float),
            max_diverged_fraction=max_diverged_fraction,
        )

    # -- dimensions ---------------------------------------------------------------
    @property
    def N(self) -> int:
        return self.comp.N

    @property
    def s(self) -> int:
        return self.comp.substeps

    @property
    def n(self) -> int:
        return self.comp.n

    @property
    def m(self) -> int:
        return self.comp.m

    @property
    def p(self) -> int:
        return self.comp.p

    @property
    def steps_per_interval(self) -> int:
        return self.s * self.q

    @property
    def noise_draws(self) -> int:
        return self.s if self.held else self.s * self.q

    @property
    def pairs(self) -> list[tuple[int, int]]:
        return [(i, j) for i in range(self.n) for j in range(i, self.n)]

    @property
    def blocks(self) -> int:
        return -(-self.runs // BLOCK_SIZE)

    # -- random numbers -------------------------------------------------------------
    def generator(self, block: int) -> np.random.Generator:
        """Block *block*'s generator, ``PCG64(SeedSequence([seed, block]))``.

        It draws, in this order: ``(64, n)`` initial-state normals, then for
        each interval ``k = 0 .. N-1`` the ``(64, p)`` measurement normals and
        the ``(noise_draws, 64, n)`` process normals. The numpy engine draws
        them interval by interval in arrays, the compiled engine one by one
        as it consumes them (numba's ``standard_normal`` is numpy's algorithm:
        the same numbers).
        """
        return np.random.Generator(np.random.PCG64(np.random.SeedSequence([self.seed, block])))



def _white_noise_factors(plant: Model, comp: Compensator, Xi: NDArray, q: int) -> NDArray:
    """Factors of ``W_hf`` for each design step: exact for time-invariant steps.

    ``W_hf = int_0^hf exp(A s) Xi exp(A' s) ds`` with ``hf = h / q`` and
    ``A`` the simulated plant's Jacobian along the nominal, averaged over the
    step's two nodes (exact when it is constant, an O(h^3) error per step
    otherwise). Added after each RK4 step, such increments give a linear plant
    the exact noise covariance over any interval (up to RK4's own error in
    propagating it, O(h^4)). Returns shape ``(N * substeps, n, n)``.
    """
    N, s, n = comp.N, comp.substeps, comp.n
    if not np.any(Xi):
        return np.zeros((N * s, n, n))
    t_nodes = comp.t_nodes
    A = np.empty((N * s + 1, 2, n, n))  # Jacobian at both ends of every step
    for k in range(N):
        sl = slice(k * s, (k + 1) * s + 1)
        u = np.broadcast_to(comp.u_nominal[k], (s + 1, comp.m))
        J = np.asarray(plant.dfdx(comp.x_nominal[sl], u, t_nodes[sl]), dtype=float)
        A[k * s : (k + 1) * s, 0] = J[:-1]
        A[k * s + 1 : (k + 1) * s + 1, 1] = J[1:]
    A_step = 0.5 * (A[:-1, 0] + A[1:, 1])
    if not np.all(np.isfinite(A_step)):
        raise NumericalError("the simulated plant's Jacobian along the nominal is not finite")
    h = np.repeat(np.diff(comp.t_samples) / s, s) / q
    W = np.empty((N * s, n, n))
    # one call per distinct step length (one for equidistant samples)
    for hk in np.unique(h):
        sel = h == hk
        W[sel] = step_covariance(A_step[sel], Xi, float(hk))
    return sqrt_psd(W)


def default_chunk(plan: Plan, compiled: bool) -> int:
    """Runs per chunk: bounded by a memory budget for the numpy engine's working arrays."""
    if compiled:
        # the compiled engine works block by block: the chunk only sets the task size
        return 256  # (4 tasks per 1000 runs to share among the workers)
    n, m, p = plan.n, plan.m, plan.p
    per_run = 8 * (plan.noise_draws * n * 2 + 60 * n + 10 * (m + p) + n * n)
    per_run += 8 * ((plan.N * plan.s + 1) * 2 * n + (plan.N + 1) * n * n) // BLOCK_SIZE
    fit = max(BLOCK_SIZE, (256 * 2**20) // per_run)
    return min(4096, fit)
