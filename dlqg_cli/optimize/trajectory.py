"""One member's trajectory of the RK4 map, the request for it, and the per-start cache.

A *member* is one (U, h) evaluated by :class:`~dlqg_cli.optimize.engine._Engine`
(possibly batched with others). ``_Request`` asks for it, ``_Eval`` holds
the nodes, the RK4 stage points and slopes and, once asked for, the
sensitivities; ``_Traj`` remembers a start's last evaluation and the last
one with sensitivities, from which the engine predicts the next trajectory
(the Newton guess of the parallel-in-time evaluation).

Layout: N intervals, s substeps, L = N s RK4 steps, W = N m + 1 parameters
w = (U.ravel(), h). Nodes are (L+1, n); stage points and slopes (4, L, n).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


def _mv(M: NDArray, v: NDArray) -> NDArray:
    """Batched matrix-vector product ``M @ v`` over leading axes."""
    return np.einsum("...ij,...j->...i", M, v)


@dataclass
class _Eval:
    """One member's trajectory for one (U, h), with derivatives once requested."""

    U: NDArray  # (N, m)
    h: float
    nodes: NDArray  # (L+1, n)
    stages: NDArray  # (4, L, n)
    ks: NDArray  # (4, L, n)
    S_end: NDArray | None = None  # (n, W): the final state w.r.t. w
    pre: tuple[NDArray, NDArray, NDArray] | None = None  # inner-node maps (N,s,...)
    S_nodes: NDArray | None = None  # (L+1, n, W)
    sequential: bool = False
    tol: float = 0.0  # relative continuity defect of the nodes (0: sequential, exact)

    @property
    def x_end(self) -> NDArray:
        return self.nodes[-1]

    def samples(self, s: int) -> NDArray:
        return self.nodes[::s]


@dataclass
class _Request:
    traj: "_Traj"
    U: NDArray
    h: float
    jac: bool = False
    nodes: bool = False
    sequential: bool = False
    tol: float | None = None  # accepted relative continuity defect (None: round-off)


class _Traj:
    """Per-start memory: the last evaluation (a cache) and the last one with
    sensitivities (the reference from which the next trajectory is predicted)."""

    def __init__(self, seed: NDArray | None = None) -> None:
        self.last: _Eval | None = None
        self.ref: _Eval | None = None
        self.seed = seed  # a guess of the nodes for the first evaluation

    def cached(self, U: NDArray, h: float, tol: float) -> _Eval | None:
        for e in (self.last, self.ref):
            if (e is not None and e.h == h and e.U.shape == U.shape and e.tol <= tol
                    and np.array_equal(e.U, U)):
                return e
        return None

    def predict(self, U: NDArray, h: float, s: int) -> NDArray | None:
        """First-order prediction of the nodes from the reference, else the last nodes."""
        r = self.ref
        if r is None or r.U.shape != U.shape:
            if self.last is not None and self.last.U.shape == U.shape:
                return self.last.nodes
            if self.seed is not None and self.seed.shape[0] == U.shape[0] * s + 1:
                return self.seed
            return None
        return r.nodes + self.delta(U - r.U, h - r.h, s)

    def delta(self, dU: NDArray, dh: float, s: int) -> NDArray:
        """Node increment (L+1, n) of the reference's linearisation for (dU, dh).

        The sampling-instant increments follow the interval maps forward,
        ``dX_{k+1} = A_k dX_k + B_k dU_k + c_k dh`` (O(N n^2))."""
        r = self.ref
        N = dU.shape[0]
        PA, PB, Pc = r.pre
        d = _mv(PB[:, -1], dU) + Pc[:, -1] * dh  # (N, n)
        Ak = PA[:, -1]
        dX = np.zeros((N + 1, d.shape[1]))
        for k in range(N):
            dX[k + 1] = Ak[k] @ dX[k] + d[k]
        inner = _mv(PA, dX[:N, None, :]) + _mv(PB, dU[:, None, :]) + Pc * dh  # (N, s, n)
        out = np.zeros_like(r.nodes)
        out[1:] = inner.reshape(N * s, -1)
        return out

    def store(self, e: _Eval) -> None:
        self.last = e
        if e.S_end is not None:
            self.ref = e
