"""One member (U, h) of the RK4 map: the request for it (``_Request``), its evaluation
(``_Eval``) and a start's cache (``_Traj``), so that asking twice for one point costs once.

N intervals, s substeps, L = N s steps, W = N m + 1 parameters w = (U.ravel(), h).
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
    S_nodes: NDArray | None = None  # (L+1, n, W)

    @property
    def x_end(self) -> NDArray:
        return self.nodes[-1]


@dataclass
class _Request:
    traj: "_Traj"
    U: NDArray
    h: float
    jac: bool = False
    nodes: bool = False


class _Traj:
    """Per-start memory: the last evaluation and the last one with sensitivities."""

    def __init__(self) -> None:
        self.last: _Eval | None = None
        self.ref: _Eval | None = None

    def cached(self, U: NDArray, h: float) -> _Eval | None:
        for e in (self.last, self.ref):
            if e is not None and e.h == h and e.U.shape == U.shape and np.array_equal(e.U, U):
                return e
        return None

    def store(self, e: _Eval) -> None:
        self.last = e
        if e.S_end is not None:
            self.ref = e
