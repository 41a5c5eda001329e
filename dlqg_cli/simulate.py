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
  the trapezoid rule on the nodes; its bias on the *expected* cost is O(h^2)
  (``E[dx' Q0 dx]`` is smooth between samples); Richardson extrapolation in
  ``noise_substeps`` of the scheme's exact expectation (the reference of
  tests/test_simulate.py) puts it at 2e-5 relative for the test oscillator and 1e-5 for the IBM example:
  far below any Monte-Carlo standard error, so a higher-order rule would
  buy nothing. With ``q > 1`` the state is still evaluated on the design
  nodes (every ``q``-th fine node); the fine-grid RK4 then differs from the
  design-grid nominal by the nominal's own RK4 error (below 1e-6 for the IBM
  example), which appears in ``dx`` but is negligible. This keeps the
  nominal a property of the design: it is never re-integrated with the
  simulated plant, which may differ from the design model.
* ``final_error`` ``x(t_f) - x0(t_f)``; ``max_deviation`` the largest
  ``|dx_i|`` over all nodes (inter-sample included); ``peak_input`` the
  largest ``|u_i|``.

Over all runs: the mean and second moment of ``dx`` at the samples
``t_0 .. t_N`` (compare with the design's second-moment propagation), and
the mean and standard deviation of ``dx`` at every node.

Bias of the noise increments
----------------------------
For a linear plant the increments added after each step give the discrete
covariance ``sum_j Phi(t, t_j) Xi h Phi(t, t_j)'``: a one-sided rectangle
rule for ``W = int Phi Xi Phi' dt``, first order in ``h``. On the expected
cost this is +0.29 % for the test oscillator and -0.16 % for the IBM
example at 10 substeps, and it falls like ``1 / noise_substeps`` (both
measured exactly, without sampling error, in tests/test_simulate.py).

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
  64 runs) nor on ``workers``, and
* the first ``R`` runs of a larger simulation equal an ``R``-run simulation.

Open and closed loop with the same seed see the same noise (common random
numbers), which makes their comparison sharper.
"""

from __future__ import annotations

import math
import numbers
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .checks import as_int, check_psd
from .errors import ConfigError, NumericalError
from .integrate import node_times, rk4_step
from .models.base import Model, RowMap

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


def _is_diagonal(M: NDArray) -> bool:
    return np.count_nonzero(M - np.diag(np.diag(M))) == 0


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
    if _is_diagonal(M):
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
    dx_node_mean, dx_node_std : ndarray, shape (N*substeps+1, n)
        Mean and standard deviation (normalised by ``runs``) over runs of
        ``dx`` at every node, for plots of the inter-sample behaviour.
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
    dx_node_mean: NDArray
    dx_node_std: NDArray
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
def _rowdot(a: NDArray, b: NDArray) -> NDArray:
    """Row-wise ``sum_i a[..., i] b[..., i]`` in increasing ``i``."""
    out = a[..., 0] * b[..., 0]
    for i in range(1, a.shape[-1]):
        out += a[..., i] * b[..., i]
    return out


def _tree_sum(v: NDArray, width: int) -> NDArray:
    """Sum over the runs of each block by a fixed pairwise tree.

    ``v`` has shape ``(..., BLOCK_SIZE * width)``: the runs of a block, each
    ``width`` consecutive entries. Run ``r`` is added to run ``r + 32``, the
    32 results pairwise again, and so on: the same additions in the same order
    for any number of blocks, unlike a numpy reduction whose order may follow
    the memory layout. Returns shape ``(..., width)``.
    """
    half = v.shape[-1] // 2
    v = v[..., :half] + v[..., half:]
    while half > width:
        half //= 2
        v = v[..., :half] + v[..., half:]
    return v


# ---------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------
def _square(M: ArrayLike, key: str, k: int, what: str) -> NDArray:
    M = np.asarray(M, dtype=float)
    if M.shape != (k, k):
        raise ConfigError(f"expected a {k}x{k} matrix ({what}), got shape {M.shape}", key=key)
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
    _square(unc.Sigma0, "noise.Sigma0", n, f"n={n} states")
    _square(unc.Xi, "noise.Xi", n, f"n={n} states")
    if unc.Theta.ndim == 3:
        if unc.Theta.shape != (N, p, p):
            raise ConfigError(
                f"expected shape ({p}, {p}) or ({N}, {p}, {p}) (p={p} outputs, N={N} samples), "
                f"got {unc.Theta.shape}",
                key="noise.Theta",
            )
        for Th in unc.Theta:
            _square(Th, "noise.Theta", p, f"p={p} outputs")
    else:
        _square(unc.Theta, "noise.Theta", p, f"p={p} outputs")


# ---------------------------------------------------------------------------
# the simulation
# ---------------------------------------------------------------------------
class _Setup:
    """Everything a chunk needs, precomputed once and shared (read-only) by all chunks."""

    def __init__(self, plant, comp, unc, Q0, R0, F0, *, runs, seed, open_loop, lim, q, R_store):
        self.plant, self.comp = plant, comp
        self.runs, self.seed, self.open_loop, self.lim, self.q = runs, seed, open_loop, lim, q
        self.R_store = R_store
        N, s, n = comp.N, comp.substeps, comp.n
        self.N, self.s, self.n, self.m, self.p = N, s, n, comp.m, comp.p
        t = comp.t_samples
        self.t = t
        self.T = np.diff(t)
        self.hf = self.T / (s * q)  # simulation step
        self.xn = comp.x_nominal
        # trapezoid weights of the design nodes
        h = self.T / s
        w = np.zeros(N * s + 1)
        for k in range(N):
            w[k * s : (k + 1) * s + 1] += h[k] * np.r_[0.5, np.ones(s - 1), 0.5]
        self.sqrt_w = np.sqrt(w)
        # state weight as |F' dx|^2 with F F' = Q0
        Fq = sqrt_psd(Q0)
        self.q_diag = np.sqrt(np.clip(np.diag(Q0), 0, None)) if _is_diagonal(Q0) else None
        self.q_map = RowMap(Fq.T)
        self.r_map, self.f_map = RowMap(R0), RowMap(F0)
        self.sig0 = RowMap(sqrt_psd(unc.Sigma0))
        self.x0_mean = unc.x0_mean
        Fxi = sqrt_psd(unc.Xi)
        if _is_diagonal(Fxi):
            # increments scale elementwise; tiled over a block for long inner loops
            self.xi_scale = [np.tile(np.diag(Fxi) * math.sqrt(hk), BLOCK_SIZE) for hk in self.hf]
            self.xi_maps = None
        else:
            self.xi_scale = None
            self.xi_maps = [RowMap(Fxi * math.sqrt(hk)) for hk in self.hf]
        Th = unc.Theta if unc.Theta.ndim == 3 else np.broadcast_to(unc.Theta, (N,) + unc.Theta.shape)
        self.th_maps = [RowMap(sqrt_psd(Th[k])) for k in range(N)]
        # predictor: dxhat' = (Phi - H C) dxhat + Gamma du + H dy
        self.L_maps = [RowMap(comp.L[k]) for k in range(N)]
        self.A_maps = [RowMap(comp.Phi[k] - comp.H[k] @ comp.C[k]) for k in range(N)]
        self.G_maps = [RowMap(comp.Gamma[k]) for k in range(N)]
        self.H_maps = [RowMap(comp.H[k]) for k in range(N)]
        self.pairs = [(i, j) for i in range(n) for j in range(i, n)]

    def tiled(self, v: NDArray) -> NDArray:
        """A length-n vector repeated for every run of a block, shape (BLOCK_SIZE*n,)."""
        return np.tile(v, BLOCK_SIZE)

    def check_finite(self, d: NDArray, r0: int, real: int, k: int) -> None:
        ok = np.isfinite(d[:real]).all(axis=1)
        if not ok.all():
            bad = int(np.argmax(~ok))
            raise NumericalError(
                f"run {r0 + bad} left the finite range before t = {self.t[k]:g} s "
                f"(sample {k}): the simulated plant diverged"
            )

    def sample_products(self, d: NDArray, nb: int) -> NDArray:
        """Per-block sums of ``dx_i dx_j`` (i <= j), shape (nb, n(n+1)/2); d (Rp, n), surplus rows 0."""
        d3 = d.reshape(nb, BLOCK_SIZE, self.n)
        V = np.empty((len(self.pairs), nb, BLOCK_SIZE))
        for c, (i, j) in enumerate(self.pairs):
            np.multiply(d3[:, :, i], d3[:, :, j], out=V[c])
        return _tree_sum(V, 1).T

    def run_chunk(self, r0: int, nb: int) -> dict[str, Any]:
        """Simulate the blocks ``r0/B .. r0/B + nb - 1``; arrays are for the kept runs."""
        B = BLOCK_SIZE
        N, s, q, n, m, p = self.N, self.s, self.q, self.n, self.m, self.p
        comp, f, g_out = self.comp, self.plant.f, self.plant.g
        Rp = nb * B
        real = min(self.runs - r0, Rp)
        st = max(0, min(self.R_store - r0, real))
        b0 = r0 // B
        gens = [np.random.Generator(np.random.PCG64(np.random.SeedSequence([self.seed, b0 + i])))
                for i in range(nb)]
        nsteps = s * q

        z0 = np.empty((Rp, n))
        for i, g in enumerate(gens):
            g.standard_normal(out=z0[i * B : (i + 1) * B])
        x = self.sig0(z0)
        x += self.x0_mean
        dxhat = np.tile(comp.dxhat0, (Rp, 1))
        incr = np.empty((nb, nsteps, B, n))  # block-major: one block's draws are contiguous
        incr_w = incr.reshape(nb, nsteps, B * n)
        zbuf = incr if self.xi_maps is None else np.empty_like(incr)
        zth = np.empty((Rp, p))
        acc = np.zeros((nb, B * n))  # trapezoid sums of w_j (F' dx)_i^2
        mdev = np.zeros((nb, B * n))
        tmp = np.empty((nb, B * n))
        dbuf = np.empty((2, nb, B * n))  # dx and dx^2 at the current node
        ucost = np.zeros(Rp)
        pk = np.zeros((Rp, m))
        node_stats = np.empty((N * s + 1, nb, 2 * n))  # block sums of dx_i and dx_i^2
        sample_stats = np.empty((N + 1, nb, len(self.pairs)))  # block sums of dx_i dx_j
        out: dict[str, Any] = {}
        if st:
            out["x"] = np.empty((st, N * s + 1, n))
            out["u"] = np.empty((st, N, m))
            out["y"] = np.empty((st, N, p))
            out["xhat"] = np.empty((st, N + 1, n))

        def node(j: int, x: NDArray) -> NDArray:
            """Cost, largest deviation and statistics at design node j.

            Returns dx, shape (Rp, n), surplus runs zeroed: a view of a buffer
            that the next call overwrites.
            """
            d = np.subtract(x.reshape(nb, B * n), self.tiled(self.xn[j]), out=dbuf[0])
            if self.q_diag is not None:
                np.multiply(d, self.tiled(self.q_diag * self.sqrt_w[j]), out=tmp)
            else:
                self.q_map(d.reshape(Rp, n), out=tmp.reshape(Rp, n))
                np.multiply(tmp, self.sqrt_w[j], out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            np.add(acc, tmp, out=acc)
            np.abs(d, out=tmp)
            np.maximum(mdev, tmp, out=mdev)
            if st:
                out["x"][:, j] = x[:st]
            if real < Rp:
                d.reshape(Rp, n)[real:] = 0.0  # surplus runs: out of the statistics
            np.multiply(d, d, out=dbuf[1])
            sums = _tree_sum(dbuf, n)  # (2, nb, n)
            node_stats[j, :, :n] = sums[0]
            node_stats[j, :, n:] = sums[1]
            return d.reshape(Rp, n)

        for k in range(N):
            tk = self.t[k]
            d = node(k * s, x)
            self.check_finite(d, r0, real, k)
            sample_stats[k] = self.sample_products(d, nb)
            # this interval's random numbers, block by block in the documented order
            for i, g in enumerate(gens):
                g.standard_normal(out=zth[i * B : (i + 1) * B])
                g.standard_normal(out=zbuf[i])
            if self.xi_maps is None:
                incr_w *= self.xi_scale[k]
            else:
                self.xi_maps[k](zbuf, out=incr)
            y = np.asarray(g_out(x, tk), dtype=float) + self.th_maps[k](zth)
            u0k = comp.u_nominal[k]
            if self.open_loop:
                u = np.tile(u0k, (Rp, 1))
            else:
                u = self.L_maps[k](dxhat)
                np.subtract(u0k, u, out=u)
            if self.lim is not None:
                np.clip(u, -self.lim, self.lim, out=u)
            du = u - u0k
            ucost += self.T[k] * _rowdot(self.r_map(du), du)
            np.maximum(pk, np.abs(u), out=pk)
            if st:
                out["xhat"][:, k] = self.xn[k * s] + dxhat[:st]
                out["u"][:, k] = u[:st]
                out["y"][:, k] = y[:st]
            # one-step-ahead predictor
            dy = y - comp.y_nominal[k]
            nxt = self.A_maps[k](dxhat)
            nxt += self.G_maps[k](du)
            nxt += self.H_maps[k](dy)
            dxhat = nxt
            # hold u over the interval
            hk = self.hf[k]
            i = 0
            for j in range(s):
                for _ in range(q):
                    x = np.ascontiguousarray(rk4_step(f, x, u, tk + i * hk, hk))
                    xw = x.reshape(nb, B * n)
                    xw += incr_w[:, i]
                    i += 1
                if j < s - 1:
                    node(k * s + j + 1, x)
        d = node(N * s, x)
        self.check_finite(d, r0, real, N)
        sample_stats[N] = self.sample_products(d, nb)
        if st:
            out["xhat"][:, N] = self.xn[N * s] + dxhat[:st]

        acc_r = acc.reshape(Rp, n)
        c = acc_r[:, 0].copy()
        for i in range(1, n):
            c += acc_r[:, i]
        c += ucost
        c += _rowdot(self.f_map(d), d)
        out["cost"] = c[:real]
        out["final_error"] = d[:real]
        out["max_deviation"] = mdev.reshape(Rp, n)[:real]
        out["peak_input"] = pk[:real]
        out["node_stats"] = node_stats
        out["sample_stats"] = sample_stats
        out["real"] = real
        return out


def _default_chunk(comp: Compensator, noise_substeps: int, xi_diagonal: bool) -> int:
    n, m, p = comp.n, comp.m, comp.p
    nsteps = comp.substeps * noise_substeps
    # noise buffers + RK4/model temporaries, then the per-block statistics
    per_run = 8 * (nsteps * n * (1 if xi_diagonal else 2) + 60 * n + 10 * (m + p) + n * n)
    per_run += 8 * ((comp.N * comp.substeps + 1) * 2 * n + (comp.N + 1) * n * n) // BLOCK_SIZE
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
    workers: int = 1,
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
        :data:`BLOCK_SIZE`; does not change the results. Default: up to
        :data:`DEFAULT_CHUNK_SIZE`, fewer if memory asks for it.
    store_runs : int
        Number of leading runs whose trajectories are kept.
    workers : int
        Threads simulating chunks concurrently (numpy releases the GIL in
        its loops: about 1.6x on two cores). Does not change the results;
        the plant's ``f`` and ``g`` must then be thread-safe (pure numpy
        functions are).
    progress : callable, optional
        ``progress(done_runs, total_runs)``, called at the start and after
        each chunk, from the calling thread.

    Returns
    -------
    SimulationResult

    Raises
    ------
    ConfigError
        Bad option or dimensions that do not agree (the message says which).
    NumericalError
        A run left the finite range (the plant diverged).

    Notes
    -----
    Chunk independence needs the plant's ``f`` and ``g`` to compute every
    run independently of the others in the batch, which elementwise numpy
    code does; a model that multiplies the batch by a matrix with ``@``
    (BLAS) may round differently (about 1 ulp) for different batch sizes; the
    built-in models use :class:`~dlqg_cli.models.base.RowMap` for that reason.
    """
    runs = as_int(runs, "simulation.runs", minimum=1)
    seed = as_int(seed, "simulation.seed", minimum=0)
    store_runs = as_int(store_runs, "simulation.store_runs", minimum=0)
    q = as_int(noise_substeps, "simulation.noise_substeps", minimum=1)
    workers = as_int(workers, "simulation.workers", minimum=1)
    if chunk_size is not None:
        chunk_size = as_int(chunk_size, "simulation.chunk_size", minimum=1)
    comp, unc = compensator, uncertainty
    _check_dimensions(plant, comp, unc)
    n, m = comp.n, comp.m
    Q0 = _square(Q0, "cost.Q0", n, f"n={n} states")
    R0 = _square(R0, "cost.R0", m, f"m={m} inputs")
    F0 = _square(F0, "cost.F0", n, f"n={n} states")
    lim = None
    if u_limit is not None:
        lim = np.asarray(u_limit, dtype=float)
        if lim.shape != (m,) or np.any(np.isnan(lim)) or np.any(lim <= 0):
            raise ConfigError(
                f"expected {m} positive numbers (m={m} inputs), got {np.asarray(u_limit).tolist()}",
                key="simulation.u_limit",
            )

    nblocks = -(-runs // BLOCK_SIZE)
    if chunk_size is None:
        # not shrunk to occupy more workers: small chunks run slower per run
        chunk_size = _default_chunk(comp, q, _is_diagonal(sqrt_psd(unc.Xi)))
    chunk_blocks = min(-(-chunk_size // BLOCK_SIZE), nblocks)
    tasks = [(b * BLOCK_SIZE, min(chunk_blocks, nblocks - b)) for b in range(0, nblocks, chunk_blocks)]
    R_store = min(store_runs, runs)
    setup = _Setup(plant, comp, unc, Q0, R0, F0, runs=runs, seed=seed,
                   open_loop=bool(open_loop), lim=lim, q=q, R_store=R_store)

    N, s, p = comp.N, comp.substeps, comp.p
    cost = np.empty(runs)
    final_error = np.empty((runs, n))
    max_dev = np.empty((runs, n))
    peak_u = np.empty((runs, m))
    node_stats = np.zeros((N * s + 1, 2 * n))
    sample_stats = np.zeros((N + 1, len(setup.pairs)))
    stored = {
        "x": np.empty((R_store, N * s + 1, n)),
        "u": np.empty((R_store, N, m)),
        "y": np.empty((R_store, N, p)),
        "xhat": np.empty((R_store, N + 1, n)),
    }

    def collect(r0: int, res: dict[str, Any]) -> int:
        sl = slice(r0, r0 + res["real"])
        cost[sl] = res["cost"]
        final_error[sl] = res["final_error"]
        max_dev[sl] = res["max_deviation"]
        peak_u[sl] = res["peak_input"]
        for b in range(res["node_stats"].shape[1]):  # block sums added in block order
            node_stats[:] += res["node_stats"][:, b]
            sample_stats[:] += res["sample_stats"][:, b]
        if "x" in res:
            st = res["x"].shape[0]
            for name, arr in stored.items():
                arr[r0 : r0 + st] = res[name]
        return res["real"]

    done = 0
    if progress is not None:
        progress(0, runs)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if workers == 1 or len(tasks) == 1:
            results = (setup.run_chunk(r0, nb) for r0, nb in tasks)
            pool = None
        else:
            pool = ThreadPoolExecutor(max_workers=workers)
            results = pool.map(lambda task: _errstate_call(setup.run_chunk, *task), tasks)
        try:
            for (r0, _), res in zip(tasks, results):
                done += collect(r0, res)
                if progress is not None:
                    progress(done, runs)
        finally:
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)

    node_mean = node_stats[:, :n] / runs
    node_std = np.sqrt(np.clip(node_stats[:, n:] / runs - node_mean**2, 0.0, None))
    second = np.empty((N + 1, n, n))
    for c, (i, j) in enumerate(setup.pairs):
        second[:, i, j] = second[:, j, i] = sample_stats[:, c] / runs
    mean = node_mean[::s].copy()
    for a in (cost, final_error, max_dev, peak_u, mean, second, node_mean, node_std,
              *stored.values()):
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
        dx_mean=mean,
        dx_second_moment=second,
        dx_node_mean=node_mean,
        dx_node_std=node_std,
        **stored,
    )


def _errstate_call(fn: Callable, *args: Any) -> Any:
    # np.errstate is thread-local (a context variable): set it in the worker too
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return fn(*args)
