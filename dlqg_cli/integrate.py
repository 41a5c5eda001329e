"""Fixed-step classical RK4 under a zero-order hold: the one integrator every stage uses.

The sampling interval ``[t_k, t_{k+1})`` holds the input ``u_k`` and is cut
into ``substeps`` equal RK4 steps (10 in the paper). Using the same scheme in
optimize, linearize, design and simulate makes the stages agree to round-off.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["rk4_step", "rk4_stages", "rk4_floats", "node_times", "integrate_zoh", "switch_step", "delayed_step",
           "integrate_delayed", "DEFAULT_SUBSTEPS"]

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


def rk4_floats(f: Callable[[list, list], tuple], x: list, u: list, h: float):
    """:func:`rk4_stages` of a time-invariant ``f(x, u)`` on lists of Python floats.

    The same operations in the same order, so the same bits, without numpy's overhead per call,
    which dominates on the few numbers of one trajectory of a small model. Returns
    ``(x_next, points, slopes)``: a list, and lists of the stage points and of what ``f`` returned.
    """
    half = 0.5 * h
    k1 = f(x, u)
    x2 = [a + half * b for a, b in zip(x, k1)]
    k2 = f(x2, u)
    x3 = [a + half * b for a, b in zip(x, k2)]
    k3 = f(x3, u)
    x4 = [a + h * b for a, b in zip(x, k3)]
    k4 = f(x4, u)
    sixth = h / 6.0
    x_next = [a + sixth * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
    return x_next, [x, x2, x3, x4], [k1, k2, k3, k4]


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
    return integrate_delayed(f, x0, u, t_samples, substeps, 0.0)  # no delay: u_k on all of [t_k, t_k+1)


#: A computation delay within this fraction of an RK4 step of a node switches at that node.
_NODE_SNAP = 1e-9


def switch_step(T: float, steps: int, delay: float) -> tuple[int, float]:
    """Where an input switching at ``t_k + delay`` falls among ``steps`` equal RK4 steps of ``[t_k, t_k + T]``.

    Returns ``(j, a)``: the switch is at ``t_k + j h + a``, ``h = T / steps``, ``0 <= a < h``.
    ``a = 0``: at node ``j``, no step is split; else step ``j`` is integrated as two RK4
    steps, of ``a`` under the old input and ``h - a`` under the new (an RK4 node at the
    switch, so the method keeps its order). A delay within :data:`_NODE_SNAP` steps of a
    node is taken as at the node (no step of length ~0).
    """
    h = T / steps
    j = int(np.floor(delay / h))
    a = delay - j * h
    if a >= h * (1.0 - _NODE_SNAP):
        j, a = j + 1, 0.0
    elif a <= h * _NODE_SNAP:
        a = 0.0
    return j, float(a)


def delayed_step(f: RHS, x: NDArray, u_old: NDArray, u_new: NDArray, t: float, h: float, i: int,
                 j: int, a: float) -> NDArray:
    """RK4 step ``i`` (from ``t``, length ``h``) of an interval whose input switches as :func:`switch_step` says."""
    if i < j:
        return rk4_step(f, x, u_old, t, h)
    if i == j and a > 0.0:
        x = rk4_step(f, x, u_old, t, a)
        return rk4_step(f, x, u_new, t + a, h - a)
    return rk4_step(f, x, u_new, t, h)


def integrate_delayed(
    f: RHS,
    x0: ArrayLike,
    u: ArrayLike,
    t_samples: ArrayLike,
    substeps: int,
    delay: float,
) -> NDArray:
    """:func:`integrate_zoh` with the input switching at ``t_k + delay`` (docs/mathematics.md 5.8).

    On ``[t_k, t_k + delay)`` the plant holds ``u_{k-1}`` (``u_0`` on ``[t_0, t_0 + delay)``),
    from ``t_k + delay`` on ``u_k``; the nodes are those of :func:`node_times`, the switch
    is an extra RK4 node inside its step (:func:`delayed_step`). ``delay = 0`` gives
    :func:`integrate_zoh` bit for bit. Shapes as for :func:`integrate_zoh`.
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
        T = t[k + 1] - t[k]
        h = T / substeps
        j, a = switch_step(T, substeps, delay)
        old, new = u[..., max(k - 1, 0), :], u[..., k, :]
        for i in range(substeps):
            x = delayed_step(f, x, old, new, t[k] + i * h, h, i, j, a)
            out[..., k * substeps + i + 1, :] = x
    return out
