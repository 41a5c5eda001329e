"""The memory and least time of ``dlqg simulate``, counted from the arrays this package allocates.

Floats of 8 bytes; R ``runs``, q ``noise_substeps``, c ``chunk_size``,
``workers``, N + K samples (``--hold-time`` adding K), s substeps, L = (N + K) s
RK4 steps, n states, m inputs, p outputs. Per run ``1 + 2n + m`` floats of
results; per block of :data:`~dlqg_cli.simulate.plan.BLOCK_SIZE` runs its sums
of dx and dx^2 at every node and of dx dx' at the samples, kept until they are
merged (``(L+1) 2n + (N+1) n (n+1) / 2``); the stored runs; along the L steps
the noise factors and their computation, the nominal and the per-node
statistics (``9 n^2 + 11 n`` floats per step); per chunk and worker the noise
increments (``c s q n`` floats for the numpy engine, ``c n`` for the compiled
one). Time: ``R L q n`` state updates.
"""

from __future__ import annotations

from ..budget import BASE, FLOAT, Estimate
from .plan import BLOCK_SIZE

__all__ = ["estimate_simulate"]

#: Seconds per run, RK4 step and state of the Monte-Carlo loop: 5 ns, some 30 times faster than
#: the numpy loop measured on the two-link robot (600 ns per run-step, n = 4), so compiled kernels pass too.
STEP_SECONDS = 5e-9


def estimate_simulate(N: int, s: int, n: int, m: int, p: int, *, runs: int, noise_substeps: int,
                      chunk_size: int | None, store_runs: int, workers: int, compiled: bool = False,
                      hold_samples: int = 0, hold_time: float | None = None) -> Estimate:
    """Estimate for ``dlqg simulate`` (see the module docstring).

    ``compiled``: the compiled engine may run, which draws the noise step by
    step instead of holding an interval's increments (``c n`` floats, not
    ``c s q n``). ``hold_samples``: the samples ``--hold-time`` (``hold_time``
    seconds, named in the message) adds after the design's N.
    """
    N_all = N + hold_samples
    L, q = N_all * s, noise_substeps
    chunk = max(BLOCK_SIZE, min(runs, chunk_size or BLOCK_SIZE))
    chunk = -(-chunk // BLOCK_SIZE) * BLOCK_SIZE
    per_chunk = chunk * n * (1 if compiled else s * q)
    blocks = -(-runs // BLOCK_SIZE) * ((L + 1) * 2 * n + (N_all + 1) * n * (n + 1) // 2)
    stored = min(store_runs, runs) * ((L + 1) * n + N_all * (m + p) + (N_all + 1) * n)
    along = L * (9 * n * n + 11 * n) + N_all * (3 * n * n + 2 * n * (m + p))
    whole = runs * (1 + 2 * n + m) + blocks + stored + along
    noise_part = min(workers, -(-runs // chunk)) * per_chunk
    memory = (whole + noise_part) * FLOAT + BASE
    if hold_samples > N:
        key = "--hold-time"
    elif noise_part >= whole and q > 1:
        key = "simulation.noise_substeps"
    elif noise_part >= whole and chunk_size and chunk_size > BLOCK_SIZE:
        key = "simulation.chunk_size"
    elif noise_part >= whole or along >= whole / 2:
        key = "trajectory.substeps"
    elif stored > runs * (1 + 2 * n + m) + blocks:
        key = "simulation.store_runs"
    else:
        key = "simulation.runs"
    time_key = ("--hold-time" if hold_samples > N else "simulation.noise_substeps" if q > runs else
                "simulation.runs" if runs >= L else "trajectory.substeps" if s > N else "trajectory.segments")
    formula = "runs x (1 + 2n + m) results, per-block node sums, stored runs, noise factors along the steps"
    if hold_samples:
        formula += (f"; N = {N} + {hold_samples} samples of --hold-time"
                    + (f" {hold_time:g} s" if hold_time is not None else ""))
    return Estimate("simulate", memory, runs * L * q * n * STEP_SECONDS, key, formula, time_key)
