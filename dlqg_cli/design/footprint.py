"""The memory and least time of ``dlqg design``, counted from the arrays this package allocates.

Floats of 8 bytes; N intervals (rows of the Jacobian grid: 2N with a delay),
j ``linearize.substeps``, n states, m inputs, p outputs. The Jacobian grid
read, twice (the input and the integration's working copies,
``2 N (2j+1) (n (n+m) + n + 1)`` floats), and per interval some 12 matrices
of size ``(n+m+p)^2``. Time: ``N j (2n+m)^3`` multiply-adds.
"""

from __future__ import annotations

from ..budget import BASE, FLOAT, FLOPS, Estimate

__all__ = ["estimate_design"]


def estimate_design(N: int, s: int, n: int, m: int, p: int) -> Estimate:
    """Estimate for ``dlqg design`` on the Jacobian grid of ``s`` steps per interval (see the module docstring)."""
    k = n + m + p
    grid = 2 * N * (2 * s + 1) * (n * (n + m) + n + 1)
    return Estimate("design", (grid + 12 * N * k * k) * FLOAT + BASE, N * s * (2 * n + m) ** 3 / FLOPS,
                    "linearize.substeps" if s > N else "trajectory.segments",
                    "the Jacobian grid and 12 matrices of (n+m+p)^2 per interval")
