"""Fixed-step classical RK4 under a zero-order hold: the one integrator every stage uses.

The sampling interval ``[t_k, t_{k+1})`` holds the input ``u_k`` and is cut
into ``substeps`` equal RK4 steps (10 in the paper). Using the same scheme in
optimize, linearize, design and simulate makes the stages agree to round-off.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["rk4_step", "rk4_stages", "node_times", "integrate_zoh", "DEFAULT_SUBSTEPS"]

DEFAULT_SUBSTEPS = 10  # the paper's choice: RK4 step = sample time / 10

RHS = Callable[[NDArray, NDArray, float], NDArray]


def rk4_step(f: RHS, x: NDArray, u: NDArray, t: float, h: float) -> NDArray:
    """One classical RK4 step of ``dx/dt = f(x, u, t)`` with ``u`` held constant.

    Parameters
    ----------
    f : callable
        ``f(x, u, t)``, vectorised over leading axes.
    x : ndarray, shape (..., n)
    u : ndarray, shape (..., m)
    t, h : float
        Start time and step length.

    Returns
    -------
    x_next : ndarray, shape (..., n)
    """
    return rk4_stages(f, x, u, h, t, t + 0.5 * h, t + h)[0]


def rk4_stages(f: RHS, x: NDArray, u: NDArray, h, t_start, t_mid, t_end):
    """One RK4 step with its stage points and slopes: the one RK4 of the project.

    The optimiser differentiates the step through its stages, so it calls
    this too; the same operations in the same order keep it bit-identical to
    :func:`rk4_step`. ``h`` may be an array broadcasting against ``x``; a
    time-invariant caller may pass one time thrice.

    Returns
    -------
    x_next : ndarray, shape (..., n)
    points : tuple of 4 ndarrays
        The stage points ``x, x + h/2 k1, x + h/2 k2, x + h k3``.
    slopes : tuple of 4 ndarrays
        ``k1 .. k4``.
    """
    half = 0.5 * h
    k1 = f(x, u, t_start)
    x2 = x + half * k1
    k2 = f(x2, u, t_mid)
    x3 = x + half * k2
    k3 = f(x3, u, t_mid)
    x4 = x + h * k3
    k4 = f(x4, u, t_end)
    return x + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4), (x, x2, x3, x4), (k1, k2, k3, k4)


def node_times(t_samples: ArrayLike, substeps: int = DEFAULT_SUBSTEPS) -> NDArray:
    """Times of the integration nodes: each sampling interval cut into ``substeps``.

    Parameters
    ----------
    t_samples : array_like, shape (N+1,)
        Increasing sampling instants (need not be equidistant).

    Returns
    -------
    t_nodes : ndarray, shape (N*substeps + 1,)
        ``t_nodes[k*substeps] == t_samples[k]`` exactly.
    """
    t = np.asarray(t_samples, dtype=float)
    frac = np.arange(substeps) / substeps
    inner = t[:-1, None] + np.diff(t)[:, None] * frac[None, :]
    return np.concatenate([inner.ravel(), t[-1:]])


def integrate_zoh(
    f: RHS,
    x0: ArrayLike,
    u: ArrayLike,
    t_samples: ArrayLike,
    substeps: int = DEFAULT_SUBSTEPS,
) -> NDArray:
    """Integrate under a zero-order-hold input, returning the state at every node.

    Parameters
    ----------
    f : callable
        ``f(x, u, t)``, vectorised over leading axes.
    x0 : array_like, shape (..., n)
        Initial state(s).
    u : array_like, shape (..., N, m)
        Input held on each sampling interval.
    t_samples : array_like, shape (N+1,)
        Sampling instants.
    substeps : int
        RK4 steps per sampling interval.

    Returns
    -------
    x_nodes : ndarray, shape (..., N*substeps + 1, n)
        States at :func:`node_times`; ``x_nodes[..., k*substeps, :]`` is ``x(t_k)``.
    """
    x = np.asarray(x0, dtype=float)
    u = np.asarray(u, dtype=float)
    t = np.asarray(t_samples, dtype=float)
    N = t.size - 1
    if u.shape[-2] != N:
        raise ValueError(f"u has {u.shape[-2]} intervals, t_samples has {N}")
    batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-2])
    out = np.empty(batch + (N * substeps + 1, x.shape[-1]))
    x = np.broadcast_to(x, batch + x.shape[-1:])
    out[..., 0, :] = x
    for k in range(N):
        h = (t[k + 1] - t[k]) / substeps
        uk = u[..., k, :]
        for j in range(substeps):
            x = rk4_step(f, x, uk, t[k] + j * h, h)
            out[..., k * substeps + j + 1, :] = x
    return out
