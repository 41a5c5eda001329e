"""The memory and least time of ``dlqg optimize``, counted from the arrays this package allocates.

Floats of 8 bytes; N segments, s substeps, B starts, n states, m inputs,
L = N s RK4 steps, W = N m + 1 parameters. The starts run one at a time
(:func:`~dlqg_cli.optimize.starts._time_fixed_N`), first on the coarse
grid of Nc intervals (:func:`~dlqg_cli.optimize.starts._coarsest`; the finer
retries after an infeasible coarse grid are not counted), then carried to N:
one member's engine arrays are alive at a time, on the fine grid the larger.
Per RK4 step: nodes, stages, slopes and the step Jacobians the sensitivities
are built from (:meth:`~dlqg_cli.optimize.engine._Engine.sensitivities`),
``16 n^2 (n+m) + 32 n`` floats (measured 283 per step at n = 2, m = 1, 1864 at
n = 4, m = 2, linear in L). Every start keeps its candidate,
``(Nc s + 1) n + Nc m + 1 + n`` floats; state bounds add the node
sensitivities and their temporary, ``2 (L+1) n W``. Time: at least 10
iterations of ``L n^2 (n+m)`` multiply-adds plus :data:`START_SECONDS` a start.
"""

from __future__ import annotations

import math

from ..budget import BASE, FLOAT, FLOPS, Estimate

__all__ = ["estimate_optimize"]

#: Solver seconds per start, at least (two-link robot: 88 ms); enough to refuse 10^6 starts.
START_SECONDS = 5e-3


def estimate_optimize(N: int, s: int, starts: int, n: int, m: int, bounds: bool) -> Estimate:
    """Estimate for ``dlqg optimize`` with N segments (see the module docstring)."""
    L, W = N * s, N * m + 1
    fine = L * (16 * n * n * (n + m) + 32 * n) + (2 * (L + 1) * n * W if bounds else 0)
    Nc = min(N, max(4, math.ceil((n + 1) / m) + 2))  # starts._coarsest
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
    return Estimate("optimize", (fine + kept) * FLOAT + BASE, seconds, key, formula, key_time)
