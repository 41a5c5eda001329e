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
predictor: ``u_k`` may not depend on ``y_k``). A controller that uses ``y_k``
(the current estimator, docs/mathematics.md 5.8) also has
``state = controller.measure(k, state, y)``, called with ``y_k`` before ``input``.
With a computation delay the engine applies ``u_k`` from ``t_k + delay`` on; in open loop ``input`` is not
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

__all__ = ["SampleController", "LinearCompensator", "TimedCompensator", "builtin_controller"]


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


class TimedCompensator(LinearCompensator):
    """The compensator of docs/mathematics.md 5.8: a computation delay, either estimator.

    The state is ``(dxhat, du_prev, dxu)``: the predicted estimate ``dxhat_k``, the
    applied ``du_{k-1}`` (zero before the first) and the estimate the input uses::

        dxu_k       = dxhat_k + K_k (dy_k - C_k dxhat_k)     (current; predictor: dxhat_k)
        u_k         = u0_k - L_k dxu_k - Lu_k du_{k-1}
        dxhat_{k+1} = (Phi_k - H_k C_k) dxhat_k + Gamma1_k du_{k-1} + Gamma2_k du_k + H_k dy_k

    (``H_k = Phi_k K_k`` for the current estimator: the last line is ``Phi_k dxu_k +
    Gamma1_k du_{k-1} + Gamma2_k du_k``).
    """

    def __init__(self, comp: Compensator):
        super().__init__(comp)
        N, m = comp.N, comp.m
        zero = np.zeros((m, m))
        self.Lu = [RowMap(comp.Lu[k] if comp.Lu is not None else zero) for k in range(N)]
        G2 = comp.Gamma2 if comp.Gamma2 is not None else comp.Gamma
        self.G = [RowMap(G2[k]) for k in range(N)]
        self.G1 = None if comp.Gamma1 is None else [RowMap(comp.Gamma1[k]) for k in range(N)]
        self.current = comp.estimator == "current"
        if self.current:
            self.K = [RowMap(comp.K[k]) for k in range(N)]
            self.C = [RowMap(comp.C[k]) for k in range(N)]

    def start(self, runs: int):
        dxhat = np.tile(self.comp.dxhat0, (runs, 1))
        return dxhat, np.zeros((runs, self.comp.m)), dxhat

    def measure(self, k: int, state, y: NDArray):
        dxhat, dup, _ = state
        if not self.current:
            return dxhat, dup, dxhat
        innov = y - self.comp.y_nominal[k]
        innov -= self.C[k](dxhat)
        dxu = self.K[k](innov)
        dxu += dxhat
        return dxhat, dup, dxu

    def input(self, k: int, state) -> NDArray:
        _, dup, dxu = state
        u = self.L[k](dxu)
        u += self.Lu[k](dup)
        np.subtract(self.comp.u_nominal[k], u, out=u)
        return u

    def estimate(self, k: int, state) -> NDArray:
        return self.x_samples[k] + state[2]

    def update(self, k: int, state, y: NDArray, u: NDArray):
        dxhat, dup, _ = state
        du = u - self.comp.u_nominal[k]
        nxt = self.A[k](dxhat)
        if self.G1 is not None:
            nxt += self.G1[k](dup)
        nxt += self.G[k](du)
        nxt += self.H[k](y - self.comp.y_nominal[k])
        return nxt, du, nxt


def builtin_controller(comp: Compensator) -> LinearCompensator:
    """The built-in compensator for ``comp``: :class:`TimedCompensator` where it is timed."""
    return TimedCompensator(comp) if comp.timed else LinearCompensator(comp)
