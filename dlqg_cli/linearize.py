"""linearize: the perturbation model A0(t), B0(t), C0(t_k) along the ideal response (eq. 7).

The design stage integrates its matrix ODEs by RK4, which evaluates the
right-hand side at every node and at the midpoint of every substep. This
module evaluates the model's exact Jacobians on that half-step grid, interval
by interval. The grid may be finer than the trajectory's (``jacobian_substeps``):
the design's accuracy is then decoupled from the trajectory's without
re-running optimize: each interval's nominal is re-integrated on the finer
grid from the trajectory's state at its start under the same held input (how
far that moves the interval's end state is reported as ``nominal_change``). On the grid, the input jumps at the sampling
instants, so the end of interval k-1 and the start of interval k are
different points of the grid (``A`` depends on ``u`` through ``M^-1 (u - T)``).

The nominal state at a substep midpoint comes from the cubic Hermite
interpolant of the neighbouring nodes and their derivatives,
``x(t + h/2) = (x_j + x_{j+1})/2 + h (f_j - f_{j+1})/8``, accurate to
O(h^4) like the RK4 nodes themselves, so the design keeps fourth order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .models import Model

__all__ = ["Linearization", "linearize", "grid_times"]


@dataclass(frozen=True)
class Linearization:
    """The linearised plant along the nominal.

    Attributes
    ----------
    t_samples : ndarray, shape (N+1,)
    substeps : int
        RK4 steps per interval of the Jacobian grid.
    t_grid : ndarray, shape (N, 2*substeps+1)
        Half-step grid of each interval: even columns are RK4 nodes.
    x_grid : ndarray, shape (N, 2*substeps+1, n)
        Nominal state on the grid.
    A : ndarray, shape (N, 2*substeps+1, n, n)
        ``df/dx`` on the grid, with the interval's held input.
    B : ndarray, shape (N, 2*substeps+1, n, m)
        ``df/du`` on the grid.
    C : ndarray, shape (N, p, n)
        ``dg/dx`` at the sampling instants ``t_0 .. t_{N-1}``.
    y_nominal : ndarray, shape (N, p)
        Nominal output at ``t_0 .. t_{N-1}`` of the given ``x_nodes`` (the
        trajectory the simulation tracks).
    trajectory_substeps : int
        RK4 steps per interval of the given ``x_nodes``.
    nominal_change : float
        ``max_k |x_fine(t_{k+1}-) - x_nodes(t_{k+1})|`` (largest entry): how far
        re-integrating each interval on the Jacobian grid moved its end state
        (0 when the grids are the same).
    """

    t_samples: NDArray
    substeps: int
    t_grid: NDArray
    x_grid: NDArray
    A: NDArray
    B: NDArray
    C: NDArray
    y_nominal: NDArray
    trajectory_substeps: int = 0
    nominal_change: float = 0.0


def grid_times(t_samples: ArrayLike, substeps: int) -> NDArray:
    """The half-step grid of every interval, shape (N, 2*substeps+1)."""
    t = np.asarray(t_samples, dtype=float)
    frac = np.arange(2 * substeps + 1) / (2 * substeps)
    grid = t[:-1, None] + np.diff(t)[:, None] * frac[None, :]
    grid[:, -1] = t[1:]  # exact interval ends, no round-off drift
    return grid


def _integrate_intervals(model: Model, t: NDArray, u: NDArray, starts: NDArray, s: int) -> NDArray:
    """RK4 nodes of every interval from its own start state under its held input, shape (N, s+1, n)."""
    from .integrate import rk4_stages

    N, n = starts.shape
    hk = np.diff(t) / s  # (N,): times per interval; the step as (N, 1) against the states
    out = np.empty((N, s + 1, n))
    x = out[:, 0] = starts
    for j in range(s):
        t0 = t[:-1] + j * hk
        x = rk4_stages(model.f, x, u, hk[:, None], t0, t0 + 0.5 * hk, t0 + hk)[0]
        out[:, j + 1] = x
    return out


def linearize(
    model: Model,
    t_samples: ArrayLike,
    u_nominal: ArrayLike,
    x_nodes: ArrayLike,
    substeps: int,
    jacobian_substeps: int | None = None,
) -> Linearization:
    """Jacobians of ``model`` along a nominal on the design stage's integration grid.

    Parameters
    ----------
    model : Model
    t_samples : array_like, shape (N+1,)
    u_nominal : array_like, shape (N, m)
        Input held on each interval.
    x_nodes : array_like, shape (N*substeps+1, n)
        Nominal state at the RK4 nodes (the optimize artifact's ``x_nodes``).
    substeps : int
        RK4 steps per interval of ``x_nodes``.
    jacobian_substeps : int, optional
        RK4 steps per interval of the grid the Jacobians are evaluated on
        (default ``substeps``). If different, each interval's nominal is
        re-integrated with that many steps from ``x_nodes`` at its start
        under its held input (all intervals at once).

    Returns
    -------
    Linearization
    """
    t = np.asarray(t_samples, dtype=float)
    u = np.asarray(u_nominal, dtype=float)
    xn = np.asarray(x_nodes, dtype=float)
    N, s, n = t.size - 1, int(substeps), xn.shape[-1]
    if u.shape != (N, model.m):
        raise ValueError(f"u_nominal has shape {u.shape}, expected ({N}, {model.m})")
    if xn.shape != (N * s + 1, model.n):
        raise ValueError(f"x_nodes has shape {xn.shape}, expected ({N * s + 1}, {model.n})")

    y = np.asarray(model.g(xn[: N * s : s], t[:-1]), dtype=float)
    s_traj, change = s, 0.0
    if jacobian_substeps is not None and int(jacobian_substeps) != s:
        s = int(jacobian_substeps)
        starts = xn[: N * s_traj : s_traj]
        if np.all(xn == xn[0]):
            # held at rest (objective "hold"): the nominal stays the equilibrium on any grid
            x_int_fine = np.broadcast_to(xn[0], (N, s + 1, n))
        else:
            # every interval from the trajectory's state at its start, all intervals at once:
            # the linearisation about the solution through the sample states the compensator
            # measures deviations from, without a serial pass over N * s steps
            x_int_fine = _integrate_intervals(model, t, u, starts, s)
            change = float(np.abs(x_int_fine[:, -1] - xn[s_traj::s_traj]).max())
    t_grid = grid_times(t, s)
    if s_traj != s:
        x_int = x_int_fine
    else:
        # Nodes of each interval, shape (N, s+1, n); node k*s is shared by two intervals.
        idx = np.arange(N)[:, None] * s + np.arange(s + 1)[None, :]
        x_int = xn[idx]
    t_nodes = t_grid[:, ::2]
    u_int = np.broadcast_to(u[:, None, :], (N, s + 1, model.m))
    f_int = model.f(x_int, u_int, t_nodes)
    h = (np.diff(t) / s)[:, None, None]
    x_mid = 0.5 * (x_int[:, :-1] + x_int[:, 1:]) + h / 8.0 * (f_int[:, :-1] - f_int[:, 1:])

    x_grid = np.empty((N, 2 * s + 1, n))
    x_grid[:, ::2] = x_int
    x_grid[:, 1::2] = x_mid
    u_grid = np.broadcast_to(u[:, None, :], (N, 2 * s + 1, model.m))
    A = np.asarray(model.dfdx(x_grid, u_grid, t_grid), dtype=float)
    B = np.asarray(model.dfdu(x_grid, u_grid, t_grid), dtype=float)
    x_samples = x_int[:, 0]
    C = np.asarray(model.dgdx(x_samples, t[:-1]), dtype=float)
    return Linearization(t_samples=t, substeps=s, t_grid=t_grid, x_grid=x_grid,
                         A=np.ascontiguousarray(A), B=np.ascontiguousarray(B),
                         C=np.ascontiguousarray(C), y_nominal=y, trajectory_substeps=s_traj,
                         nominal_change=change)
