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
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np
from numpy.typing import NDArray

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
    open_loop : bool
    engine : str
        ``"compiled"`` or ``"numpy"``: which engine ran (the same numbers to 1e-10).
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


def merge_blocks(parts: Iterable[BlockResults]) -> SimulationResult:
    """The :class:`SimulationResult` of a whole simulation from its blocks, in any order.

    Every block ``0 .. ceil(runs / 64) - 1`` must be present exactly once,
    all with the same ``meta``. The block sums are added in block order: the
    result is bit-identical to a single call of :func:`~dlqg_cli.simulate.simulate`
    with the same engine.

    Raises
    ------
    ValueError
        Missing, repeated or foreign blocks (the message says which).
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
    cat = {name: np.concatenate([getattr(b, name) for b in parts])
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
    node_mean = node[:, :n] / runs
    node_std = np.sqrt(np.clip(node[:, n:] / runs - node_mean**2, 0.0, None))
    second = np.empty((N + 1, n, n))
    pairs = [(i, j) for i in range(n) for j in range(i, n)]
    for c, (i, j) in enumerate(pairs):
        second[:, i, j] = second[:, j, i] = sample[:, c] / runs
    mean = node_mean[::s].copy()
    arrays = [*cat.values(), mean, second, node_mean, node_std, *stored.values()]
    for a in arrays:
        a.setflags(write=False)
    t = np.array(meta["t_samples"])
    return SimulationResult(
        t_samples=t, t_nodes=node_times(t, s), runs=runs, seed=meta["seed"],
        noise_substeps=meta["noise_substeps"], open_loop=meta["open_loop"], engine=meta["engine"],
        dx_mean=mean, dx_second_moment=second, dx_node_mean=node_mean, dx_node_std=node_std,
        **cat, **stored,
    )
