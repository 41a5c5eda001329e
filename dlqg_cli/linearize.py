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

A computation delay ``tau`` (docs/mathematics.md 5.8) moves the input's switches to
``t_k + tau``: the nominal input ``u0_k`` is held on ``[t_k + tau, t_{k+1} + tau)`` and
``u0_0`` already on ``[t_0, t_0 + tau)``. The nominal is then the plant's response to
that schedule, integrated from the trajectory's initial state (:func:`integrate_delayed`,
the simulation's scheme), and the Jacobians are given on the switching grid
(:func:`~dlqg_cli.design.timing.switching_grid`, ``2N`` sub-intervals, row ``2k`` with
``u0_{k-1}``, row ``2k+1`` with ``u0_k``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .budget import BASE, FLOAT, FLOPS, Estimate
from .models import Model

__all__ = ["Linearization", "linearize", "grid_times", "estimate_linearize"]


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
    delay : float
        The computation delay the grid is for (0: the input switches at the samples).
    x_nodes : ndarray, shape (N*trajectory_substeps+1, n), or None
        With a delay: the nominal at the trajectory's RK4 nodes under the delayed input
        (the response the simulation tracks); ``None`` without (the given ``x_nodes``).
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
    delay: float = 0.0
    x_nodes: NDArray | None = None


def estimate_linearize(N: int, s: int, n: int, m: int, p: int) -> Estimate:
    """The memory and least time of :func:`linearize` on a grid of ``s`` RK4 steps per interval.

    ``A``, ``B``, the grid's states and times on the P = 2 N s + 1 points, ``P (n (n+m) + n + 2)``
    floats (a model's complex-step temporaries are made in chunks), and ``N (n + p)`` at the samples.
    ``s`` is ``linearize.substeps``; N doubles with a delay (two parts per interval).
    """
    points = 2 * N * s + 1
    memory = points * (n * (n + m) + n + 2) * FLOAT + N * (n + p) * FLOAT + BASE
    return Estimate("linearize", memory, points * n * (n + m) * n / FLOPS, "linearize.substeps",
                    "Jacobians on 2 N s + 1 points")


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
    delay: float = 0.0,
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
    delay : float
        Computation delay ``tau``, ``0 <= tau < min T_k`` (module docstring).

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

    if delay:
        return _linearize_delayed(model, t, u, xn, s, s if jacobian_substeps is None else int(jacobian_substeps),
                                  float(delay))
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


def _linearize_delayed(model: Model, t: NDArray, u: NDArray, xn: NDArray, s: int, sj: int,
                       tau: float) -> Linearization:
    """:func:`linearize` for a computation delay ``tau > 0`` (module docstring)."""
    from .design.timing import check_delay, switching_instants
    from .integrate import integrate_delayed, rk4_stages

    N, n, m = t.size - 1, model.n, model.m
    check_delay(t, tau)
    u_old = np.concatenate([u[:1], u[:-1]])  # u0_{k-1}, u0_0 before the first switch
    at_rest = bool(np.all(xn == xn[0]) and np.all(u == u[0]))
    x_nodes = np.array(xn) if at_rest else integrate_delayed(model.f, xn[0], u, t, s, tau)
    ts = switching_instants(t, tau)  # 2N sub-intervals: [t_k, t_k + tau], [t_k + tau, t_{k+1}]
    u_sub = np.empty((2 * N, m))
    u_sub[0::2], u_sub[1::2] = u_old, u
    hs = np.diff(ts) / sj  # (2N,)
    x_sub = np.empty((2 * N, sj + 1, n))
    if at_rest:
        x_sub[:] = xn[0]
    else:
        # every interval from the delayed nominal's state at its sample, its two parts in turn
        x = x_sub[0::2, 0] = x_nodes[: N * s : s]
        for part in (0, 1):
            h, tt, uu = hs[part::2], ts[part:-1:2], u_sub[part::2]
            for j in range(sj):
                t0 = tt + j * h
                x = rk4_stages(model.f, x, uu, h[:, None], t0, t0 + 0.5 * h, t0 + h)[0]
                x_sub[part::2, j + 1] = x
            if part == 0:
                x_sub[1::2, 0] = x
    frac = np.arange(2 * sj + 1) / (2 * sj)
    t_grid = ts[:-1, None] + np.diff(ts)[:, None] * frac
    t_grid[:, -1] = ts[1:]
    u_nodes = np.broadcast_to(u_sub[:, None, :], (2 * N, sj + 1, m))
    f_sub = model.f(x_sub, u_nodes, t_grid[:, ::2])
    h = hs[:, None, None]
    x_grid = np.empty((2 * N, 2 * sj + 1, n))
    x_grid[:, ::2] = x_sub
    x_grid[:, 1::2] = 0.5 * (x_sub[:, :-1] + x_sub[:, 1:]) + h / 8.0 * (f_sub[:, :-1] - f_sub[:, 1:])
    u_grid = np.broadcast_to(u_sub[:, None, :], (2 * N, 2 * sj + 1, m))
    A = np.asarray(model.dfdx(x_grid, u_grid, t_grid), dtype=float)
    B = np.asarray(model.dfdu(x_grid, u_grid, t_grid), dtype=float)
    x_samples = x_nodes[: N * s : s]
    C = np.asarray(model.dgdx(x_samples, t[:-1]), dtype=float)
    y = np.asarray(model.g(x_samples, t[:-1]), dtype=float)
    change = float(np.abs(x_sub[1::2, -1] - x_nodes[s::s]).max())
    return Linearization(t_samples=t, substeps=sj, t_grid=t_grid, x_grid=x_grid, A=np.ascontiguousarray(A),
                         B=np.ascontiguousarray(B), C=np.ascontiguousarray(C), y_nominal=y, trajectory_substeps=s,
                         nominal_change=change, delay=tau, x_nodes=x_nodes)


# calling this module runs the API's stage function of its name (dlqg_cli._stage_module)
import sys as _sys  # noqa: E402

from ._stage_module import StageModule as _StageModule  # noqa: E402

_sys.modules[__name__].__class__ = _StageModule
