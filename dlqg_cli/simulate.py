"""Monte-Carlo simulation of the nonlinear plant under the digital compensator (SPEC 5.4, 6).

Each run draws ``x(t_0) ~ N(xbar_0, Sigma0)``; the compensator of SPEC 5.4

    du_k        = -L_k dxhat_k                          (zero in open loop)
    u_k         = sat(u0_k + du_k)                      held on [t_k, t_{k+1})
    y_k         = g(x(t_k), t_k) + theta_k,   theta_k ~ N(0, Theta_k)
    dxhat_{k+1} = Phi_k dxhat_k + Gamma_k du_k + H_k (y_k - y0_k - C_k dxhat_k)
    dxhat_0     = xbar_0 - x0(t_0)

drives the *nonlinear* plant, integrated by the shared RK4 of
:mod:`dlqg_cli.integrate` (``substeps`` steps per sampling interval). After
every RK4 step of length ``h`` an increment ``N(0, Xi h)`` is added (the
Euler-Maruyama treatment of the additive white noise of intensity ``Xi``).
With ``noise_substeps = q > 1`` every RK4 step is split into ``q`` steps of
``h/q``, each followed by its own increment ``N(0, Xi h/q)``: a finer noise
grid for convergence checks (the increment scheme has an O(h) bias in the
covariance, see below).

What is measured
----------------
The deviations ``dx = x - x0`` are taken at the RK4 nodes of the *design*
grid (:func:`~dlqg_cli.integrate.node_times` with ``substeps``), where the
nominal ``x0`` is known exactly (``Compensator.x_nominal``); ``du = u - u0``
uses the input actually applied (after saturation). Per run:

* ``cost`` -- eq. 9, ``dx(t_f)' F0 dx(t_f) + int dx' Q0 dx + du' R0 du dt``.
  The input term is exact (``du`` is piecewise constant). The state term is
  the trapezoid rule on the nodes: its bias on the *expected* cost is
  ``-(h^2/12)`` times the sum of the jumps of ``d/dt E[dx' Q0 dx]`` (which
  jumps only at the samples, where ``du`` jumps), i.e. O(h^2) and for the
  IBM example some 1e-5 relative -- far below the O(h) bias of the noise
  increments and below any Monte-Carlo standard error, so a higher-order
  rule would buy nothing. With ``q > 1`` the state is still evaluated on the
  design nodes (every ``q``-th fine node); the fine-grid RK4 then differs
  from the design-grid nominal by the nominal's own RK4 error (about 1e-8
  for the IBM example), which appears in ``dx`` but is negligible. This
  keeps the nominal a property of the design: it is never re-integrated
  with the simulated plant, which may differ from the design model.
* ``final_error`` ``x(t_f) - x0(t_f)``; ``max_deviation`` the largest
  ``|dx_i|`` over all nodes (inter-sample included); ``peak_input`` the
  largest ``|u_i|``.

Over all runs: the mean and second moment of ``dx`` at the samples
``t_0 .. t_N`` (compare with the design's second-moment propagation).

Bias of the noise increments
----------------------------
For a linear plant the increments added after each step give the discrete
covariance ``sum_j Phi(t, t_j) Xi h Phi(t, t_j)'`` -- a one-sided rectangle
rule for ``W = int Phi Xi Phi'``, relative error O(||A|| h / 2), e.g. 14 %
low for the position variance a double integrator accumulates *within* one
interval at 10 substeps. The bias halves with every doubling of
``noise_substeps``; the test-suite measures it.

Random numbers and reproducibility
----------------------------------
Runs are grouped in blocks of :data:`BLOCK_SIZE` (64) consecutive runs.
Block ``b`` has its own generator ``Generator(PCG64(SeedSequence([seed, b])))``
which draws, in this fixed order, the block's initial-state normals
``(64, n)`` and then, for each interval ``k = 0 .. N-1``, the measurement
normals ``(64, p)`` and the process normals ``(substeps*q, 64, n)``. A
block always draws all 64 runs (surplus runs of the last block are
simulated and discarded). Every operation on a run is elementwise or an
explicitly ordered sum (no BLAS, whose results may depend on the batch
size), and the statistics over runs are summed per block and the block sums
added in block order. Hence

* the same seed gives bit-identical results,
* the result does not depend on ``chunk_size`` (rounded up to a multiple of
  64 runs), and
* the first ``R`` runs of a larger simulation equal an ``R``-run simulation.

Open and closed loop with the same seed see the same noise (common random
numbers), which makes their comparison sharper.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .checks import check_psd
from .errors import ConfigError, NumericalError
from .integrate import node_times, rk4_step
from .models.base import Model

__all__ = [
    "BLOCK_SIZE",
    "DEFAULT_CHUNK_SIZE",
    "Compensator",
    "Uncertainty",
    "SimulationResult",
    "simulate",
    "sqrt_psd",
]

BLOCK_SIZE = 64
"""Runs per random-number block (the unit of reproducibility)."""

DEFAULT_CHUNK_SIZE = 4096
"""Runs simulated at once unless the memory budget asks for fewer."""

_CHUNK_MEMORY = 256 * 2**20  # bytes the per-chunk working arrays may take


# ---------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------
def _frozen(a: ArrayLike) -> NDArray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Compensator:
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
        ``xbar_0 - x0(t_0)`` (SPEC erratum 4).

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

    def __post_init__(self) -> None:
        for name in ("t_samples", "u_nominal", "x_nominal", "y_nominal", "Phi", "Gamma",
                     "C", "L", "H", "dxhat0"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))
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
    """The stochastic part of the plant model (SPEC 2).

    Attributes
    ----------
    x0_mean : ndarray, shape (n,)
        Mean initial state ``xbar_0``.
    Sigma0 : ndarray, shape (n, n)
        Covariance of the initial state (positive semi-definite).
    Xi : ndarray, shape (n, n)
        Intensity of the white process noise: the increment over a step of
        length ``h`` is ``N(0, Xi h)``.
    Theta : ndarray, shape (p, p) or (N, p, p)
        Covariance of each sampled measurement error (constant or per sample).
    """

    x0_mean: NDArray
    Sigma0: NDArray
    Xi: NDArray
    Theta: NDArray

    def __post_init__(self) -> None:
        for name in ("x0_mean", "Sigma0", "Xi", "Theta"):
            object.__setattr__(self, name, _frozen(getattr(self, name)))

    def scaled(self, s: float) -> "Uncertainty":
        """``Sigma0``, ``Xi`` and ``Theta`` times ``s`` (the validation of SPEC 6)."""
        return Uncertainty(self.x0_mean, s * self.Sigma0, s * self.Xi, s * self.Theta)


def sqrt_psd(M: ArrayLike) -> NDArray:
    """A factor ``F`` with ``F F' = M`` for a symmetric positive semi-definite ``M``.

    Uses the eigen-decomposition with negative (round-off) eigenvalues set to
    zero, so a singular ``M`` is fine (Cholesky would fail). A diagonal ``M``
    gives the diagonal ``sqrt(M)`` exactly.

    Parameters
    ----------
    M : array_like, shape (k, k)

    Returns
    -------
    F : ndarray, shape (k, k)
    """
    M = np.asarray(M, dtype=float)
    if np.count_nonzero(M - np.diag(np.diag(M))) == 0:
        return np.diag(np.sqrt(np.clip(np.diag(M), 0.0, None)))
    lam, V = np.linalg.eigh(0.5 * (M + M.T))
    return V * np.sqrt(np.clip(lam, 0.0, None))


# ---------------------------------------------------------------------------
# result
# ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Monte-Carlo statistics and stored trajectories.

    Attributes
    ----------
    t_samples : ndarray, shape (N+1,)
    t_nodes : ndarray, shape (N*substeps+1,)
        RK4 nodes of the design grid; ``x`` is stored there.
    runs, seed, noise_substeps : int
    open_loop : bool
    cost : ndarray, shape (runs,)
        Eq. 9 of the actual deviations of each run.
    final_error : ndarray, shape (runs, n)
        ``x(t_f) - x0(t_f)``.
    max_deviation : ndarray, shape (runs, n)
        ``max |x_i - x0_i|`` over all nodes.
    peak_input : ndarray, shape (runs, m)
        ``max |u_i|`` over the samples (the input actually applied).
    dx_mean : ndarray, shape (N+1, n)
        Mean over runs of ``dx(t_k)``.
    dx_second_moment : ndarray, shape (N+1, n, n)
        Mean over runs of ``dx(t_k) dx(t_k)'``.
    x : ndarray, shape (R, N*substeps+1, n)
        States of the first ``R = min(store_runs, runs)`` runs at the nodes.
    u : ndarray, shape (R, N, m)
        Inputs applied (after saturation).
    y : ndarray, shape (R, N, p)
        Measurements ``y_k``, ``k = 0 .. N-1``.
    xhat : ndarray, shape (R, N+1, n)
        Predicted states ``x0(t_k) + dxhat_k``, ``k = 0 .. N``.
    """

    t_samples: NDArray
    t_nodes: NDArray
    runs: int
    seed: int
    noise_substeps: int
    open_loop: bool
    cost: NDArray
    final_error: NDArray
    max_deviation: NDArray
    peak_input: NDArray
    dx_mean: NDArray
    dx_second_moment: NDArray
    x: NDArray
    u: NDArray
    y: NDArray
    xhat: NDArray

    @property
    def mean_cost(self) -> float:
        """Monte-Carlo mean of the cost."""
        return float(np.mean(self.cost))

    @property
    def cost_standard_error(self) -> float:
        """Standard error of :attr:`mean_cost` (``nan`` for one run)."""
        if self.runs < 2:
            return math.nan
        return float(np.std(self.cost, ddof=1) / math.sqrt(self.runs))

    @property
    def dx_covariance(self) -> NDArray:
        """Covariance over runs of ``dx(t_k)`` (normalised by ``runs``), shape (N+1, n, n)."""
        mu = self.dx_mean
        return self.dx_second_moment - mu[:, :, None] * mu[:, None, :]


# ---------------------------------------------------------------------------
# deterministic small linear algebra on batches of row vectors
# ---------------------------------------------------------------------------
class _RowMap:
    """``x -> x @ M.T`` for a batch of row vectors, summed in a fixed order.

    BLAS may sum differently for different batch sizes; this keeps every run's
    arithmetic independent of the chunk it is simulated in.
    """

    def __init__(self, M: NDArray):
        self.M = np.ascontiguousarray(M, dtype=float)
        r, c = self.M.shape
        self.diag = (
            np.diag(self.M).copy()
            if r == c and np.count_nonzero(self.M - np.diag(np.diag(self.M))) == 0
            else None
        )
        self.cols = [self.M[:, j].copy() for j in range(c)]

    def __call__(self, x: NDArray, out: NDArray | None = None) -> NDArray:
        if self.diag is not None:
            return np.multiply(x, self.diag, out=out)
        if out is None:
            out = np.empty(x.shape[:-1] + (self.M.shape[0],))
        np.multiply(x[..., 0:1], self.cols[0], out=out)
        for j in range(1, len(self.cols)):
            out += x[..., j : j + 1] * self.cols[j]
        return out


def _rowdot(a: NDArray, b: NDArray) -> NDArray:
    """Row-wise ``sum_i a[..., i] b[..., i]`` in a fixed order."""
    out = a[..., 0] * b[..., 0]
    for i in range(1, a.shape[-1]):
        out += a[..., i] * b[..., i]
    return out


def _block_sums(v: NDArray, nblocks: int) -> NDArray:
    """Sums over the runs of each block, in run order: (nb*B, ...) -> (nb, ...)."""
    w = v.reshape((nblocks, BLOCK_SIZE) + v.shape[1:])
    return np.add.accumulate(w, axis=1)[:, -1]


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------
def _int_option(value: Any, key: str, minimum: int) -> int:
    if not isinstance(value, numbers.Integral) or isinstance(value, bool):
        raise ConfigError(f"expected an integer, got {value!r}", key=key)
    if value < minimum:
        raise ConfigError(f"must be at least {minimum}, got {value}", key=key)
    return int(value)


def _square(M: ArrayLike, key: str, k: int) -> NDArray:
    M = np.asarray(M, dtype=float)
    if M.shape != (k, k):
        raise ConfigError(f"expected a {k}x{k} matrix, got shape {M.shape}", key=key)
    if not np.all(np.isfinite(M)):
        raise ConfigError("every entry must be finite", key=key)
    return check_psd(M, key)


def _check_dimensions(plant: Model, comp: Compensator, unc: Uncertainty) -> None:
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
    _square(unc.Sigma0, "noise.Sigma0", n)
    _square(unc.Xi, "noise.Xi", n)
    if unc.Theta.ndim == 3:
        if unc.Theta.shape != (N, p, p):
            raise ConfigError(
                f"expected shape ({p}, {p}) or ({N}, {p}, {p}), got {unc.Theta.shape}",
                key="noise.Theta",
            )
        for Th in unc.Theta:
            _square(Th, "noise.Theta", p)
    else:
        _square(unc.Theta, "noise.Theta", p)


# ---------------------------------------------------------------------------
# the simulation
# ---------------------------------------------------------------------------
def _default_chunk(comp: Compensator, noise_substeps: int) -> int:
    n, m, p = comp.n, comp.m, comp.p
    # noise buffer + RK4 and model temporaries + per-sample statistics
    per_run = 8 * (comp.substeps * noise_substeps * n + 40 * n + 4 * (n * n + m + p))
    per_run += 8 * (comp.N + 1) * (n + n * n) // BLOCK_SIZE
    fit = max(BLOCK_SIZE, _CHUNK_MEMORY // per_run)
    return min(DEFAULT_CHUNK_SIZE, fit)


def simulate(
    plant: Model,
    compensator: Compensator,
    uncertainty: Uncertainty,
    Q0: ArrayLike,
    R0: ArrayLike,
    F0: ArrayLike,
    *,
    runs: int,
    seed: int,
    open_loop: bool = False,
    u_limit: ArrayLike | None = None,
    noise_substeps: int = 1,
    chunk_size: int | None = None,
    store_runs: int = 10,
    progress: Callable[[int, int], None] | None = None,
) -> SimulationResult:
    """Monte-Carlo runs of the nonlinear plant under the digital compensator.

    Parameters
    ----------
    plant : Model
        The simulated plant (may differ from the design model).
    compensator : Compensator
    uncertainty : Uncertainty
    Q0 : array_like, shape (n, n)
    R0 : array_like, shape (m, m)
    F0 : array_like, shape (n, n)
        Weights of the continuous-time cost (eq. 9).
    runs : int
        Number of runs, at least 1.
    seed : int
        Non-negative seed (see the module docstring for the scheme).
    open_loop : bool
        Apply ``u0`` only (``du = 0``; the predictor still runs).
    u_limit : array_like, shape (m,), optional
        Saturation ``|u_i| <= u_limit_i`` (``inf`` for none); the predictor is
        fed the ``du`` actually applied.
    noise_substeps : int
        Noise increments per RK4 step (the RK4 step is split accordingly).
    chunk_size : int, optional
        Runs simulated at once, rounded up to a multiple of
        :data:`BLOCK_SIZE`; does not change the results.
    store_runs : int
        Number of leading runs whose trajectories are kept.
    progress : callable, optional
        ``progress(done_runs, total_runs)``, called after each chunk.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ConfigError
        Bad option or dimensions that do not agree (the message says which).
    NumericalError
        A run left the finite range (the plant diverged).
    """
    runs = _int_option(runs, "simulation.runs", 1)
    seed = _int_option(seed, "simulation.seed", 0)
    store_runs = _int_option(store_runs, "simulation.store_runs", 0)
    q = _int_option(noise_substeps, "simulation.noise_substeps", 1)
    if chunk_size is not None:
        chunk_size = _int_option(chunk_size, "simulation.chunk_size", 1)
    comp, unc = compensator, uncertainty
    _check_dimensions(plant, comp, unc)
    N, s, n, m, p = comp.N, comp.substeps, comp.n, comp.m, comp.p
    Q0 = _square(Q0, "cost.Q0", n)
    R0 = _square(R0, "cost.R0", m)
    F0 = _square(F0, "cost.F0", n)
    if u_limit is None:
        lim = None
    else:
        lim = np.asarray(u_limit, dtype=float)
        if lim.shape != (m,) or np.any(np.isnan(lim)) or np.any(lim <= 0):
            raise ConfigError(
                f"expected {m} positive numbers (m={m} inputs), got {np.asarray(u_limit).tolist()}",
                key="simulation.u_limit",
            )

    if chunk_size is None:
        chunk_size = _default_chunk(comp, q)
    chunk_size = -(-chunk_size // BLOCK_SIZE) * BLOCK_SIZE
    nblocks_total = -(-runs // BLOCK_SIZE)
    chunk_size = min(chunk_size, nblocks_total * BLOCK_SIZE)
    R_store = min(store_runs, runs)

    t = comp.t_samples
    T = np.diff(t)
    h = T / s  # design RK4 step
    hf = h / q  # simulation step
    xn = comp.x_nominal
    nodes_per = s
    # trapezoid weights of the nodes
    w = np.zeros(N * s + 1)
    for k in range(N):
        w[k * s : (k + 1) * s + 1] += h[k]
        w[k * s] -= 0.5 * h[k]
        w[(k + 1) * s] -= 0.5 * h[k]

    # factors (fixed-order row maps)
    sig0 = _RowMap(sqrt_psd(unc.Sigma0))
    xi_f = sqrt_psd(unc.Xi)
    xi_maps = [_RowMap(xi_f * math.sqrt(hf[k])) for k in range(N)]
    Th = unc.Theta if unc.Theta.ndim == 3 else np.broadcast_to(unc.Theta, (N, p, p))
    th_maps = [_RowMap(sqrt_psd(Th[k])) for k in range(N)]
    qfac = _RowMap(sqrt_psd(Q0).T)  # |qfac(dx)|^2 = dx' Q0 dx
    rmap = _RowMap(R0)
    fmap = _RowMap(F0)
    Lm = [_RowMap(comp.L[k]) for k in range(N)]
    Phim = [_RowMap(comp.Phi[k]) for k in range(N)]
    Gm = [_RowMap(comp.Gamma[k]) for k in range(N)]
    Hm = [_RowMap(comp.H[k]) for k in range(N)]
    Cm = [_RowMap(comp.C[k]) for k in range(N)]
    f = plant.f

    # outputs
    cost = np.empty(runs)
    final_error = np.empty((runs, n))
    max_dev = np.empty((runs, n))
    peak_u = np.empty((runs, m))
    S1 = np.zeros((N + 1, n))
    S2 = np.zeros((N + 1, n, n))
    xs = np.empty((R_store, N * s + 1, n))
    us = np.empty((R_store, N, m))
    ys = np.empty((R_store, N, p))
    xhs = np.empty((R_store, N + 1, n))

    nsteps = s * q
    znoise = np.empty((nsteps, BLOCK_SIZE, n))  # one block's draws, contiguous

    done = 0
    if progress is not None:
        progress(0, runs)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for r0 in range(0, nblocks_total * BLOCK_SIZE, chunk_size):
            nb = min(chunk_size, nblocks_total * BLOCK_SIZE - r0) // BLOCK_SIZE
            Rp = nb * BLOCK_SIZE
            b0 = r0 // BLOCK_SIZE
            gens = [
                np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, b0 + i])))
                for i in range(nb)
            ]
            real = min(runs - r0, Rp)  # runs of this chunk that are kept
            keep = slice(0, real)
            st = max(0, min(R_store - r0, real))  # stored runs in this chunk

            z0 = np.concatenate([g.standard_normal((BLOCK_SIZE, n)) for g in gens])
            x = sig0(z0)
            x += unc.x0_mean
            dxhat = np.broadcast_to(comp.dxhat0, (Rp, n)).copy()
            incr = np.empty((nsteps, Rp, n))
            zth = np.empty((Rp, p))
            acc = np.zeros((Rp, n))  # trapezoid sums of (sqrt(Q0)' dx)^2 per component
            ucost = np.zeros(Rp)
            mdev = np.zeros((Rp, n))
            pk = np.zeros((Rp, m))
            bs1 = np.empty((N + 1, nb, n))
            bs2 = np.empty((N + 1, nb, n, n))
            pad = Rp > real

            def node(j: int, x: NDArray) -> NDArray:
                d = x - xn[j]
                e = qfac(d)
                e *= e
                e *= w[j]
                np.add(acc, e, out=acc)
                np.maximum(mdev, np.abs(d), out=mdev)
                return d

            def sample_stats(k: int, d: NDArray) -> None:
                if pad:
                    d = d.copy()
                    d[real:] = 0.0
                bs1[k] = _block_sums(d, nb)
                bs2[k] = _block_sums(d[:, :, None] * d[:, None, :], nb)

            for k in range(N):
                tk = t[k]
                d = node(k * s, x)
                if not np.all(np.isfinite(d[keep])):
                    bad = int(np.argmax(~np.all(np.isfinite(d[keep]), axis=1)))
                    raise NumericalError(
                        f"run {r0 + bad} left the finite range before t = {tk:g} (sample {k})"
                    )
                sample_stats(k, d)
                # this interval's random numbers, block by block in the fixed order
                for i, g in enumerate(gens):
                    sl = slice(i * BLOCK_SIZE, (i + 1) * BLOCK_SIZE)
                    zth[sl] = g.standard_normal((BLOCK_SIZE, p))
                    g.standard_normal(out=znoise)
                    xi_maps[k](znoise, out=incr[:, sl, :])
                y = plant.g(x, tk)
                y = y + th_maps[k](zth)
                # control
                u0k = comp.u_nominal[k]
                if open_loop:
                    u = np.broadcast_to(u0k, (Rp, m)).copy()
                else:
                    u = Lm[k](dxhat)
                    np.negative(u, out=u)
                    u += u0k
                if lim is not None:
                    np.clip(u, -lim, lim, out=u)
                du = u - u0k
                e_u = rmap(du)
                ucost += T[k] * _rowdot(e_u, du)
                np.maximum(pk, np.abs(u), out=pk)
                if st:
                    xhs[r0 : r0 + st, k] = xn[k * s] + dxhat[:st]
                    us[r0 : r0 + st, k] = u[:st]
                    ys[r0 : r0 + st, k] = y[:st]
                    xs[r0 : r0 + st, k * s] = x[:st]
                # predictor
                innov = y - comp.y_nominal[k]
                innov -= Cm[k](dxhat)
                dxn = Phim[k](dxhat)
                dxn += Gm[k](du)
                dxn += Hm[k](innov)
                dxhat = dxn
                # hold u over the interval
                hk = hf[k]
                i = 0
                for j in range(nodes_per):
                    for _ in range(q):
                        x = rk4_step(f, x, u, tk + i * hk, hk)
                        x += incr[i]
                        i += 1
                    if j < nodes_per - 1:
                        jn = k * s + j + 1
                        node(jn, x)
                        if st:
                            xs[r0 : r0 + st, jn] = x[:st]
            d = node(N * s, x)
            if not np.all(np.isfinite(d[keep])):
                bad = int(np.argmax(~np.all(np.isfinite(d[keep]), axis=1)))
                raise NumericalError(f"run {r0 + bad} left the finite range before t = {t[-1]:g}")
            sample_stats(N, d)
            if st:
                xs[r0 : r0 + st, N * s] = x[:st]
                xhs[r0 : r0 + st, N] = xn[N * s] + dxhat[:st]

            # per-run results
            state_cost = acc[:, 0].copy()
            for i in range(1, n):
                state_cost += acc[:, i]
            c = state_cost + ucost
            c += _rowdot(fmap(d), d)
            out = slice(r0, r0 + real)
            cost[out] = c[keep]
            final_error[out] = d[keep]
            max_dev[out] = mdev[keep]
            peak_u[out] = pk[keep]
            for i in range(nb):  # block sums added in block order
                S1 += bs1[:, i]
                S2 += bs2[:, i]
            done += real
            if progress is not None:
                progress(done, runs)

    for a in (cost, final_error, max_dev, peak_u, xs, us, ys, xhs):
        a.setflags(write=False)
    return SimulationResult(
        t_samples=comp.t_samples,
        t_nodes=comp.t_nodes,
        runs=runs,
        seed=seed,
        noise_substeps=q,
        open_loop=bool(open_loop),
        cost=cost,
        final_error=final_error,
        max_deviation=max_dev,
        peak_input=peak_u,
        dx_mean=S1 / runs,
        dx_second_moment=S2 / runs,
        x=xs,
        u=us,
        y=ys,
        xhat=xhs,
    )
