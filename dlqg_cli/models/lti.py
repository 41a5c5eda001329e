"""A linear time-invariant plant ``dx/dt = A x + B u``, ``y = C x``."""

from __future__ import annotations

from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .base import PlantModel, RowMap

__all__ = ["LTI"]


class LTI(PlantModel):
    """Linear plant with exact (constant) Jacobians.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    C : array_like, shape (p, n), optional
        Defaults to the identity (the full state is measured).
    state_names, input_names, output_names : sequence of str, optional
        Default x1.., u1.., y1...
    state_units, input_units, output_units : sequence of str, optional
        Default: none ("").
    """

    def __init__(
        self,
        A: ArrayLike,
        B: ArrayLike,
        C: ArrayLike | None = None,
        state_names: Sequence[str] | None = None,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        state_units: Sequence[str] | None = None,
        input_units: Sequence[str] | None = None,
        output_units: Sequence[str] | None = None,
    ):
        A = np.array(A, dtype=float)
        B = np.array(B, dtype=float)
        C = np.eye(A.shape[0]) if C is None else np.array(C, dtype=float)
        for M in (A, B, C):
            M.setflags(write=False)
        self.A, self.B, self.C = A, B, C
        # fixed-order products: a Monte-Carlo run must not depend on its batch (see RowMap)
        self._A, self._B, self._C = RowMap(A), RowMap(B), RowMap(C)
        self._rows = list(zip(A.tolist(), B.tolist()))  # for _f_floats
        self.n, self.m, self.p = A.shape[0], B.shape[1], C.shape[0]
        self.state_names = tuple(state_names or (f"x{i + 1}" for i in range(self.n)))
        self.input_names = tuple(input_names or (f"u{i + 1}" for i in range(self.m)))
        self.output_names = tuple(output_names or (f"y{i + 1}" for i in range(self.p)))
        self.state_units = tuple(state_units or ("",) * self.n)
        self.input_units = tuple(input_units or ("",) * self.m)
        self.output_units = tuple(output_units or ("",) * self.p)

    def f(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        return self._A(np.asarray(x)) + self._B(np.asarray(u))

    def _f_floats(self, x: list, u: list) -> tuple:
        """``f`` at one point on Python floats, summed as the compiled kernel sums (one
        accumulator over the rows of A then B, zeros included): its bits."""
        out = []
        for a_row, b_row in self._rows:
            acc = 0.0
            for a, xj in zip(a_row, x):
                acc += a * xj
            for b, uj in zip(b_row, u):
                acc += b * uj
            out.append(acc)
        return tuple(out)

    def g(self, x: NDArray, t: float) -> NDArray:
        return self._C(np.asarray(x))

    def dfdx(self, x, u, t):
        return np.broadcast_to(self.A, np.broadcast_shapes(np.shape(x)[:-1], np.shape(u)[:-1]) + self.A.shape)

    def dfdu(self, x, u, t):
        return np.broadcast_to(self.B, np.broadcast_shapes(np.shape(x)[:-1], np.shape(u)[:-1]) + self.B.shape)

    def dgdx(self, x, t):
        return np.broadcast_to(self.C, np.shape(x)[:-1] + self.C.shape)
