"""The memory and least time of ``dlqg optimize``, counted from the arrays this package allocates.

Floats of 8 bytes; N segments, s substeps, n states, m inputs, L = N s RK4 steps, W = N m + 1 parameters. The
starts run one at a time (:func:`~dlqg_cli.optimize.starts._time_fixed_N`), first on the coarse grid of Nc
intervals (:func:`_coarsest`; the finer retries after an infeasible coarse grid are not counted), then carried
to N: a start's evaluations (:func:`member_floats`) are alive one at a time, on the fine grid the larger. Every
start keeps its candidate, ``(Nc s + 1) n + Nc m + 1 + n`` floats. Newton's Hessian evaluates its perturbed
inputs in batches of at most :data:`HESSIAN_BATCH_FLOATS` (one member at a bang-bang optimum, where few inputs
are off their bounds). Time: at least 10 iterations of ``L n^2 (n+m)`` multiply-adds plus :data:`START_SECONDS`
a start.
"""

from __future__ import annotations

import math

from ..budget import FLOAT, FLOPS, Estimate

__all__ = ["estimate_optimize", "member_floats"]

#: Solver seconds per start, at least (two-link robot: 88 ms); enough to refuse 10^6 starts.
START_SECONDS = 5e-3

#: Bytes the stage allocates whatever N (config, model, the artifact written): 0.05-0.2 MiB measured
#: with tracemalloc at N = 10 to 200 (below :data:`dlqg_cli.budget.BASE`, which counts larger stages').
STAGE_BYTES = 0.15 * 2**20

#: Floats of perturbed evaluations Newton's Hessian holds at once (64 MiB): a problem with
#: thousands of inputs off their bounds (a singular arc) would otherwise hold one full
#: evaluation per input (6 GB for a 4-state plant on 600 intervals).
HESSIAN_BATCH_FLOATS = 2**23


def member_floats(n: int, m: int, L: int, W: int, nodes: bool) -> int:
    """Floats of one evaluation with sensitivities at its peak: per RK4 step its nodes, stage points and slopes
    and the step Jacobians the sensitivities are built from, ``4 n (n + m) + 48 n`` (measured 123 a step at n = 2,
    m = 1 and 290 at n = 4, m = 2, linear in L from 1000 to 40000 steps); with ``nodes`` (state bounds) also the
    node sensitivities and their temporary, ``2 (L + 1) n W``."""
    return L * (4 * n * (n + m) + 48 * n) + (2 * (L + 1) * n * W if nodes else 0)


def _coarsest(n: int, m: int) -> int:
    """Fewest intervals the time-optimal search optimises on: enough inputs for n terminal conditions and t_f."""
    return max(4, math.ceil((n + 1) / m) + 2)


def estimate_optimize(N: int, s: int, starts: int, n: int, m: int, bounds: bool) -> Estimate:
    """Estimate for ``dlqg optimize`` with N segments (see the module docstring)."""
    L, W = N * s, N * m + 1
    fine = member_floats(n, m, L, W, bounds)
    Nc = min(N, _coarsest(n, m))
    kept = starts * ((Nc * s + 1) * n + Nc * m + 1 + n)
    if kept > fine:
        key = "trajectory.substeps" if s > starts else "trajectory.starts"
    else:
        key = "trajectory.substeps" if s > N else "trajectory.segments"
    work = 10 * L * n * n * (n + m) / FLOPS
    seconds = starts * START_SECONDS + work
    key_time = "trajectory.starts" if starts * START_SECONDS > work else key
    formula = ("the trajectory and its step Jacobians on N x substeps RK4 steps"
               + (", node sensitivities for the state bounds" if bounds else "")
               + ", each start's coarse candidate")
    return Estimate("optimize", (fine + kept) * FLOAT + STAGE_BYTES, seconds, key, formula, key_time)
