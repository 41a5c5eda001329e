"""The memory and least time of ``dlqg optimize``, counted from the arrays this package allocates.

Floats of 8 bytes; N ``trajectory.segments``, s ``substeps``, B ``starts``,
n states, m inputs, L = N s RK4 steps, W = N m + 1 parameters.

The starts run one after another (:meth:`~dlqg_cli.optimize.transcription._Context.run`),
each on the coarse grid of ``Nc`` intervals (:func:`~dlqg_cli.optimize.starts._coarsest`),
then the best carried to N, again one at a time: a start holds the engine's arrays
(:class:`~dlqg_cli.optimize.engine._Engine`) for one member, never B. Per RK4 step
of the trajectory being solved: its nodes, RK4 stages and the exact step Jacobians
the adjoint (reverse) sweep and its recursive-doubling scan run through,
``16 n^2 (n+m) + 32 n`` floats (measured: 283 floats per step for n = 2, m = 1 and
1864 for n = 4, m = 2, linear in L from 600 to 40000 steps). The fine grid's
phase is the larger (Nc <= N). What outlives a start is its candidate: the
coarse nodes, its z and a terminal error, ``(Nc s + 1) n + Nc m + 1 + n`` floats,
kept for every start tried. With state bounds also the node sensitivities and
their temporary, ``2 (L+1) n W``. Time: at least 10 iterations of
``L n^2 (n+m)`` multiply-adds, and each start some milliseconds.
"""

from __future__ import annotations

import math

from ..budget import BASE, FLOAT, FLOPS, Estimate

__all__ = ["estimate_optimize"]

#: Seconds of solver work per optimize start, at least: 5 ms, some 18 times less than measured on the
#: two-link robot (88 ms per start); 10^6 starts are refused, not run for hours.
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
