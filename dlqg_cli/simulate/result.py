"""Results: per-block partial results, their exact merge, and the final statistics.

A simulation is a sequence of seeded blocks of :data:`~.plan.BLOCK_SIZE` runs.
:class:`BlockResults` holds what consecutive blocks produced: the per-run
quantities of their runs and, per block, the sums over its runs that the
statistics need. :func:`merge_blocks` adds the block sums in block order, so
merging any partition of the blocks (chunks, threads, Dask tasks) gives the
same bits as one whole run.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np
from numpy.typing import NDArray

from ..errors import NumericalError
from ..integrate import node_times
from .plan import BLOCK_SIZE

__all__ = ["BlockResults", "SimulationResult", "merge_blocks"]

STORED = ("x", "u", "y", "xhat")


@dataclass(frozen=True, eq=False)
class BlockResults:
    """What blocks ``first_block .. first_block + blocks - 1`` of one simulation produced.

    Plain arrays (picklable: Dask workers may return it). ``r`` below is the
    number of kept runs of these blocks (the last block of a simulation may
    have surplus runs, simulated and discarded).

    Attributes
    ----------
    meta : dict
        What identifies the simulation (runs, seed, dimensions, options, the
        sample times as a tuple): plain values, so that blocks merge only
        with blocks of an equal ``meta``.
    first_block, blocks : int
    cost : ndarray, shape (r,)
    final_error, max_deviation : ndarray, shape (r, n)
    peak_input : ndarray, shape (r, m)
    node_sums : ndarray, shape (blocks, N*substeps+1, 2n)
        Per block: sums over its runs of ``dx_i`` and ``dx_i^2`` at every node.
    sample_sums : ndarray, shape (blocks, N+1, n(n+1)/2)
        Per block: sums of ``dx_i dx_j`` (``i <= j``) at the samples.
    stored : dict of ndarray
        ``x, u, y, xhat`` of those of the first ``store_runs`` runs that fall in these blocks.
    diverged : ndarray of int, shape (r,)
        Per run: the first sample ``k`` at which it was not finite, ``-1`` if it stayed finite.
        The sums leave the diverged runs out; their per-run quantities are not finite.
    note : str
        What made a run diverge, if known: e.g. the user model returned NaN (at which state).
    """

    meta: dict
    first_block: int
    blocks: int
    cost: NDArray
    final_error: NDArray
    max_deviation: NDArray
    peak_input: NDArray
    node_sums: NDArray
    sample_sums: NDArray
    stored: dict = field(default_factory=dict)
    diverged: NDArray = None  # type: ignore[assignment]  # set in __post_init__ if not given
    note: str = ""

    def __post_init__(self) -> None:
        if self.diverged is None:
            object.__setattr__(self, "diverged", np.full(self.cost.shape[0], -1, dtype=np.int64))

    @property
    def first_run(self) -> int:
        return self.first_block * BLOCK_SIZE


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """Monte-Carlo statistics and stored trajectories.

    Attributes
    ----------
    t_samples : ndarray, shape (N+1,)
    t_nodes : ndarray, shape (N*substeps+1,)
        RK4 nodes of the design grid; ``x`` is stored there.
    runs, seed, noise_substeps : int
        ``runs`` counts every run simulated, the diverged ones included.
    open_loop : bool
    engine : str
        ``"compiled"`` or ``"numpy"``: which engine ran (the same numbers to 1e-10).
    cost : ndarray, shape (F,)
        Eq. 9 of the actual deviations of each run that stayed finite
        (``F = runs - len(diverged_runs)``, in run order); so the per-run
        arrays below and every statistic are over these ``F`` runs.
    final_error : ndarray, shape (F, n)
        ``x(t_f) - x0(t_f)``.
    max_deviation : ndarray, shape (F, n)
        ``max |x_i - x0_i|`` over all nodes.
    peak_input : ndarray, shape (F, m)
        ``max |u_i|`` over the samples (the input actually applied).
    dx_mean : ndarray, shape (N+1, n)
        Mean over runs of ``dx(t_k)``.
    dx_second_moment : ndarray, shape (N+1, n, n)
        Mean over runs of ``dx(t_k) dx(t_k)'``.
    dx_node_mean, dx_node_std : ndarray, shape (N*substeps+1, n)
        Mean and standard deviation (normalised by ``F``) over runs of
        ``dx`` at every node, for plots of the inter-sample behaviour.
    x : ndarray, shape (R, N*substeps+1, n)
        States of those of the first ``min(store_runs, runs)`` runs that stayed finite, at the nodes.
    u : ndarray, shape (R, N, m)
        Inputs applied (after saturation).
    y : ndarray, shape (R, N, p)
        Measurements ``y_k``, ``k = 0 .. N-1``.
    xhat : ndarray, shape (R, N+1, n)
        Predicted states ``x0(t_k) + dxhat_k``, ``k = 0 .. N``.
    diverged_runs : ndarray of int, shape (D,)
        The runs that left the finite range (the plant diverged), in increasing order.
    diverged_t : ndarray, shape (D,)
        For each, the sample time at which it was first found not finite.
    diverged_note : str
        What made them diverge, if known (e.g. the user model returned NaN, and where).
    """

    t_samples: NDArray
    t_nodes: NDArray
    runs: int
    seed: int
    noise_substeps: int
    open_loop: bool
    engine: str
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
    diverged_runs: NDArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    diverged_t: NDArray = field(default_factory=lambda: np.zeros(0))
    diverged_note: str = ""

    @property
    def mean_cost(self) -> float:
        """Monte-Carlo mean of the cost (over the runs that stayed finite)."""
        return float(np.mean(self.cost))

    @property
    def cost_standard_error(self) -> float:
        """Standard error of :attr:`mean_cost` (``nan`` for one run)."""
        if self.cost.size < 2:
            return math.nan
        return float(np.std(self.cost, ddof=1) / math.sqrt(self.cost.size))

    @property
    def dx_covariance(self) -> NDArray:
        """Covariance over runs of ``dx(t_k)`` (normalised by ``runs``), shape (N+1, n, n)."""
        mu = self.dx_mean
        return self.dx_second_moment - mu[:, :, None] * mu[:, None, :]


def merge_blocks(parts: Iterable[BlockResults]) -> SimulationResult:
    """The :class:`SimulationResult` of a whole simulation from its blocks, in any order.

    Every block ``0 .. ceil(runs / 64) - 1`` must be present exactly once,
    all with the same ``meta``. The block sums are added in block order: the
    result is bit-identical to a single call of :func:`~dlqg_cli.simulate.simulate`
    with the same engine.

    Runs that diverged (left the finite range) are left out of every
    statistic, with one :class:`RuntimeWarning` naming them, unless they are
    more than the fraction ``max_diverged_fraction`` of the simulation's
    options allows.

    Raises
    ------
    ValueError
        Missing, repeated or foreign blocks (the message says which).
    NumericalError
        More runs diverged than allowed (or all of them).
    """
    parts = sorted(parts, key=lambda b: b.first_block)
    if not parts:
        raise ValueError("no blocks to merge")
    meta = parts[0].meta
    nblocks = -(-meta["runs"] // BLOCK_SIZE)
    nxt = 0
    for b in parts:
        if b.meta != meta:
            raise ValueError(f"block {b.first_block} belongs to another simulation")
        if b.first_block != nxt:
            what = "repeated" if b.first_block < nxt else "missing"
            raise ValueError(f"block {min(nxt, b.first_block)} is {what}")
        nxt += b.blocks
    if nxt != nblocks:
        raise ValueError(f"blocks {nxt} .. {nblocks - 1} are missing")
    runs, n = meta["runs"], meta["n"]
    t = np.array(meta["t_samples"])
    diverged = np.concatenate([b.diverged for b in parts])
    keep = diverged < 0
    gone = np.flatnonzero(~keep)
    note = next((b.note for b in parts if b.note), "")
    _check_diverged(gone, diverged[gone], t, runs, meta.get("max_diverged_fraction", 0.0), note)
    kept = runs - gone.size
    cat = {name: np.concatenate([getattr(b, name) for b in parts])[keep]
           for name in ("cost", "final_error", "max_deviation", "peak_input")}
    node = parts[0].node_sums[0].copy()
    sample = parts[0].sample_sums[0].copy()
    first = True
    for b in parts:  # block sums added in block order
        for i in range(b.blocks):
            if first:
                first = False
                continue
            node += b.node_sums[i]
            sample += b.sample_sums[i]
    N, s, m, p = meta["N"], meta["substeps"], meta["m"], meta["p"]
    shapes = {"x": (N * s + 1, n), "u": (N, m), "y": (N, p), "xhat": (N + 1, n)}
    stored = {name: np.concatenate([b.stored[name] for b in parts if name in b.stored]
                                   or [np.empty((0,) + shapes[name])])
              for name in STORED}
    stored = {name: a[keep[:a.shape[0]]] for name, a in stored.items()}
    node_mean = node[:, :n] / kept
    node_std = np.sqrt(np.clip(node[:, n:] / kept - node_mean**2, 0.0, None))
    second = np.empty((N + 1, n, n))
    pairs = [(i, j) for i in range(n) for j in range(i, n)]
    for c, (i, j) in enumerate(pairs):
        second[:, i, j] = second[:, j, i] = sample[:, c] / kept
    mean = node_mean[::s].copy()
    gone_t = t[diverged[gone]]
    arrays = [*cat.values(), mean, second, node_mean, node_std, *stored.values(), gone, gone_t]
    for a in arrays:
        a.setflags(write=False)
    if gone.size:
        warnings.warn(f"{_diverged_runs(gone, gone_t)} diverged (left the finite range): the statistics are "
                      f"over the other {kept} runs{note and f'; {note}'}", RuntimeWarning, stacklevel=2)
    return SimulationResult(
        t_samples=t, t_nodes=node_times(t, s), runs=runs, seed=meta["seed"],
        noise_substeps=meta["noise_substeps"], open_loop=meta["open_loop"], engine=meta["engine"],
        dx_mean=mean, dx_second_moment=second, dx_node_mean=node_mean, dx_node_std=node_std,
        **cat, **stored, diverged_runs=gone, diverged_t=gone_t, diverged_note=note,
    )


def _diverged_runs(gone: NDArray, t: NDArray, show: int = 5) -> str:
    """``"2 of the runs (runs 21 at t = 0.7 s, 40 at t = 1.1 s)"``, the first *show* of them named."""
    named = ", ".join(f"{int(r)} at t = {float(tk):g} s" for r, tk in zip(gone[:show], t[:show]))
    more = f", and {gone.size - show} more" if gone.size > show else ""
    return f"{gone.size} run{'s' * (gone.size != 1)} ({'runs' if gone.size != 1 else 'run'} {named}{more})"


def _check_diverged(gone: NDArray, k: NDArray, t: NDArray, runs: int, fraction: float, note: str) -> None:
    """Too many runs diverged (more than *fraction* of *runs*, or all): the simulation fails."""
    if gone.size == 0 or (gone.size <= fraction * runs and gone.size < runs):
        return
    first = int(np.argmin(k))  # the earliest divergence: the one to look at first
    limit = (f"all {runs} runs diverged" if gone.size == runs else
             f"{gone.size} of {runs} runs diverged, more than simulation.max_diverged_fraction = {fraction:g}")
    raise NumericalError(
        f"run {int(gone[first])} left the finite range before t = {float(t[k[first]]):g} s (sample {int(k[first])}): "
        f"the simulated plant diverged ({limit}){note and f'; {note}'}")
