"""The per-sample controller the numpy engine drives, and the built-in one.

The numpy engine asks a controller, at every sample ``k`` and for a batch of
runs at once, for the input to hold over ``[t_k, t_{k+1})`` and then tells it
the measurement and the input actually applied (after saturation). Any object
with these four methods can take the built-in compensator's place, e.g. a
compiled C implementation of it (``dlqg export``) checked against
``dlqg simulate`` by running the same seed::

    state = controller.start(runs)             # batch state for `runs` runs (any object)
    u     = controller.input(k, state)          # (runs, m): u_k requested
    xhat  = controller.estimate(k, state)       # (runs, n): the state estimate at t_k
    state = controller.update(k, state, y, u)   # after y_k (runs, p) and the applied u_k (runs, m)

``input`` is called before ``update`` at the same ``k`` (a one-step-ahead
predictor: ``u_k`` may not depend on ``y_k``); in open loop ``input`` is not
called and ``u_k`` is the nominal. ``estimate`` is called at ``k = 0 .. N``
for the stored runs only. To keep results independent of the chunk size, a
controller must treat every run (row) independently and without BLAS
reductions over the batch (see :class:`~dlqg_cli.models.base.RowMap`).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ..models.base import RowMap
from .inputs import Compensator

__all__ = ["SampleController", "LinearCompensator"]


@runtime_checkable
class SampleController(Protocol):
    """What the numpy engine needs of a controller (see the module docstring)."""

    def start(self, runs: int) -> Any: ...

    def input(self, k: int, state: Any) -> NDArray: ...

    def estimate(self, k: int, state: Any) -> NDArray: ...

    def update(self, k: int, state: Any, y: NDArray, u: NDArray) -> Any: ...


class LinearCompensator:
    """The digital compensator of docs/mathematics.md 5.4 as a :class:`SampleController`.

    The state is ``dxhat`` (shape ``(runs, n)``)::

        u_k         = u0_k - L_k dxhat_k
        dxhat_{k+1} = (Phi_k - H_k C_k) dxhat_k + Gamma_k (u_k - u0_k) + H_k (y_k - y0_k)
                      (+ estimate_shift when k + 1 is the compensator's shift_sample)
    """

    def __init__(self, comp: Compensator):
        self.comp = comp
        N = comp.N
        self.L = [RowMap(comp.L[k]) for k in range(N)]
        self.A = [RowMap(comp.Phi[k] - comp.H[k] @ comp.C[k]) for k in range(N)]
        self.G = [RowMap(comp.Gamma[k]) for k in range(N)]
        self.H = [RowMap(comp.H[k]) for k in range(N)]
        self.x_samples = comp.x_nominal[:: comp.substeps]
        self.shift = None  # (k0, c): dxhat_k0 += c, the estimate about the nominal from t_k0 on
        if comp.shift_sample is not None:
            self.shift = (comp.shift_sample, comp.estimate_shift)
            self.x_samples = self.x_samples.copy()
            self.x_samples[comp.shift_sample] -= comp.estimate_shift

    def start(self, runs: int) -> NDArray:
        return np.tile(self.comp.dxhat0, (runs, 1))

    def input(self, k: int, state: NDArray) -> NDArray:
        u = self.L[k](state)
        np.subtract(self.comp.u_nominal[k], u, out=u)
        return u

    def estimate(self, k: int, state: NDArray) -> NDArray:
        return self.x_samples[k] + state

    def update(self, k: int, state: NDArray, y: NDArray, u: NDArray) -> NDArray:
        nxt = self.A[k](state)
        nxt += self.G[k](u - self.comp.u_nominal[k])
        nxt += self.H[k](y - self.comp.y_nominal[k])
        if self.shift is not None and k + 1 == self.shift[0]:
            nxt += self.shift[1]
        return nxt
