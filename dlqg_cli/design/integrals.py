"""The interval integrals of the sampled-data problem (SPEC 5.1)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..errors import NumericalError
from .common import _check_grid, _quiet, _square, _sym
from .results import IntervalIntegrals

@_quiet
def interval_integrals(
    t_samples: ArrayLike,
    t_grid: ArrayLike,
    A: ArrayLike,
    B: ArrayLike,
    Q0: ArrayLike,
    R0: ArrayLike,
    Xi: ArrayLike,
    substeps: int,
) -> IntervalIntegrals:
    """The interval integrals of SPEC 5.1 by classical RK4 on the per-interval half-step grid.

    On every interval ``[t_k, t_{k+1}]`` the coupled matrix ODEs

    ``d[Phi Gam]/dt = A0 [Phi Gam] + [0 B0]``,
    ``d/dt [[Q, M], [M', R]] = [Phi Gam]' Q0 [Phi Gam] + blkdiag(0, R0)``,
    ``dW/dt = A0 W + W A0' + Xi``, ``dV/dt = tr(Q0 W)``

    are integrated from ``Phi = I`` and zero otherwise, as one system, by
    ``substeps`` classical RK4 steps; step ``j`` of interval ``k`` uses
    ``A0, B0, Xi`` at ``[k, 2j]`` (node), ``[k, 2j+1]`` (midpoint) and
    ``[k, 2j+2]`` (next node), so the Jacobians may jump at the sampling
    instants (where the input does) without costing accuracy: fourth order
    in ``h`` also for a piecewise-constant nominal input. All ``N``
    intervals are integrated at once (vectorised over ``k``); the loop runs
    over the substeps only.

    Parameters
    ----------
    t_samples : array_like, shape (N+1,)
        Increasing sampling instants (need not be equidistant).
    t_grid : array_like, shape (N, 2*substeps + 1)
        The per-interval half-step grid (see the module docstring); only
        checked for consistency with ``t_samples``.
    A : array_like, shape (N, 2*substeps + 1, n, n)
        ``df/dx`` along the nominal at ``t_grid``, row ``k`` with the input
        held on interval ``k``.
    B : array_like, shape (N, 2*substeps + 1, n, m)
        ``df/du`` along the nominal at ``t_grid``.
    Q0 : array_like, shape (n, n)
        State weight of the cost (9).
    R0 : array_like, shape (m, m)
        Input weight of the cost (9).
    Xi : array_like, shape (n, n) or (N, 2*substeps + 1, n, n)
        Process-noise intensity, constant or on ``t_grid``.
    substeps : int
        RK4 steps per sampling interval.

    Returns
    -------
    IntervalIntegrals
        ``Qk``, ``Rk`` and ``Wk`` symmetrised.
    """
    t, A, B, s = _check_grid(t_samples, t_grid, A, B, substeps)
    N, n, m = t.size - 1, A.shape[2], B.shape[3]
    Q0 = _square(Q0, n, "Q0")
    R0 = _square(R0, m, "R0")
    Xi = np.asarray(Xi, dtype=float)
    if Xi.shape == (n, n):
        xi_tv = False
    elif Xi.shape == A.shape:
        xi_tv = True
    else:
        raise ValueError(f"Xi must have shape ({n}, {n}) or {A.shape}, got {Xi.shape}")

    h = (np.diff(t) / s)[:, None, None]  # (N, 1, 1)
    h2, h6 = 0.5 * h, h / 6.0
    h6v = h6[:, 0, 0]
    nm = n + m
    Rblk = np.zeros((nm, nm))
    Rblk[n:, n:] = R0
    Q0t = np.ascontiguousarray(Q0.T)

    Z = np.zeros((N, n, nm))  # [Phi Gam]
    Z[:, :, :n] = np.eye(n)
    W = np.zeros((N, n, n))
    Om = np.zeros((N, nm, nm))  # [[Q M], [M' R]]
    V = np.zeros(N)

    def rhs(Z, W, Ai, Bi, Xii):
        dZ = Ai @ Z
        dZ[:, :, n:] += Bi
        dOm = np.swapaxes(Z, 1, 2) @ (Q0 @ Z)
        AW = Ai @ W
        dW = AW + np.swapaxes(AW, 1, 2) + Xii
        dV = np.einsum("ij,kij->k", Q0t, W)  # tr(Q0 W)
        return dZ, dOm, dW, dV

    for j in range(s):
        # step j of every interval: its start node, midpoint and end node (row k = interval k)
        A0, A1, A2 = A[:, 2 * j], A[:, 2 * j + 1], A[:, 2 * j + 2]
        B0, B1, B2 = B[:, 2 * j], B[:, 2 * j + 1], B[:, 2 * j + 2]
        X0, X1, X2 = (Xi[:, 2 * j], Xi[:, 2 * j + 1], Xi[:, 2 * j + 2]) if xi_tv else (Xi, Xi, Xi)
        z1, o1, w1, v1 = rhs(Z, W, A0, B0, X0)
        z2, o2, w2, v2 = rhs(Z + h2 * z1, W + h2 * w1, A1, B1, X1)
        z3, o3, w3, v3 = rhs(Z + h2 * z2, W + h2 * w2, A1, B1, X1)
        z4, o4, w4, v4 = rhs(Z + h * z3, W + h * w3, A2, B2, X2)
        Z = Z + h6 * (z1 + 2.0 * (z2 + z3) + z4)
        W = W + h6 * (w1 + 2.0 * (w2 + w3) + w4)
        Om = Om + h6 * (o1 + 2.0 * (o2 + o3) + o4)
        V = V + h6v * (v1 + 2.0 * (v2 + v3) + v4)
    # The R0 part of dR/dt is constant: its integral is exact.
    Om = _sym(Om) + (np.diff(t)[:, None, None]) * Rblk

    ii = IntervalIntegrals(
        Phi=np.ascontiguousarray(Z[:, :, :n]),
        Gamma=np.ascontiguousarray(Z[:, :, n:]),
        Qk=np.ascontiguousarray(Om[:, :n, :n]),
        Mk=np.ascontiguousarray(Om[:, :n, n:]),
        Rk=np.ascontiguousarray(Om[:, n:, n:]),
        Wk=_sym(W),
        Vk=V,
    )
    for name in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk"):
        X = getattr(ii, name)
        if not np.all(np.isfinite(X)):
            raise NumericalError(f"design: interval integral {name} has non-finite entries")
        X.setflags(write=False)
    return ii
