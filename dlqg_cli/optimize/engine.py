"""The discrete RK4 map, batched over problems, with exact derivatives.

The exact derivatives of the map are :class:`~dlqg_cli.optimize.derivatives._RK4Derivatives`.
A model with compiled kernels (the built-in ones,
:func:`~dlqg_cli.models.compiled.kernels_of`) is integrated by one compiled
loop (:func:`~dlqg_cli.optimize.rk4map.rk4_map`, also with the quadratic
running cost of a model that declares ``quadrature``); any other model by the
numpy RK4 of :mod:`dlqg_cli.integrate`, step by step, vectorised over the
members of a batch. Either way the states are the sequential RK4 map itself
(no iteration, no tolerance). Aperiodic instants: ``weights`` (interval k's
RK4 steps are w_k h long, in both paths and in the derivatives w.r.t. h).

Layout: B members (problems evaluated together), N intervals, s substeps,
L = N s RK4 steps, W = N m + 1 parameters w = (U.ravel(), h). Node arrays
are (B, L+1, n); stage points and slopes are (4, B, L, n) (stage axis first
so that each stage's Jacobians are contiguous for matmul).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from ..integrate import rk4_stages
from .derivatives import _RK4Derivatives
from .trajectory import _Eval, _Request

_NO_WEIGHTS = np.zeros(0)  # the compiled map's "equidistant steps"


def _probe_time_invariance(model: Any) -> bool:
    """Whether ``model.f`` ignores ``t`` (an explicit ``time_invariant`` attribute wins).

    The probe evaluates ``f`` at random points at four times and compares the
    results bit for bit.
    """
    flag = getattr(model, "time_invariant", None)
    if flag is not None:
        return bool(flag)
    rng = np.random.default_rng(12345)
    x = rng.standard_normal((3, model.n)) * 0.3
    u = rng.standard_normal((3, model.m)) * 0.3
    f0 = np.asarray(model.f(x, u, 0.0))
    for t in (0.7390851332, -3.14159, 123.456):
        if not np.array_equal(np.asarray(model.f(x, u, t)), f0):
            return False
    return True


def _compiled_kernels(model: Any):
    """The compiled kernels of ``model.f``, or None; numba is imported only for a model that has them.

    A built-in model's own class (a subclass may redefine ``f``), or a model
    with ``compiled_kernels``; an output map around either integrates its plant."""
    from ..models.base import LinearOutput
    from ..models.lti import LTI
    from ..models.two_link import TwoLink

    plant = model
    while type(plant) is LinearOutput:
        plant = plant.plant
    builtin = type(plant) in (LTI, TwoLink)
    if not builtin and (isinstance(plant, (LTI, TwoLink, LinearOutput))
                        or not callable(getattr(plant, "compiled_kernels", None))):
        return None
    from ..models.compiled import kernels_of

    return kernels_of(plant)


class _Engine(_RK4Derivatives):
    """Evaluates the RK4 map for many (U, h) at once.

    Parameters
    ----------
    model : Model
    x0 : ndarray, shape (n,)
    substeps : int
    t0 : float
        Initial time.
    """

    def __init__(self, model: Any, x0: NDArray, substeps: int, t0: float = 0.0):
        self.model = model
        self.x0 = np.asarray(x0, dtype=float)
        self.s = int(substeps)
        self.t0 = float(t0)
        self.n = int(model.n)
        self.m = int(model.m)
        self.time_invariant = _probe_time_invariance(model)
        # a running cost appended as a quadrature state: (plant, Qx, Ru, x_ref, u_ref)
        quad = getattr(model, "quadrature", None)
        self.kernels = _compiled_kernels(model if quad is None else quad[0])
        if self.kernels is not None:
            from .rk4map import rk4_map

            self._rk4_map = rk4_map
            # writable copies: numba's signature takes writable arrays, the problem freezes its own
            self._cost = tuple(np.array(a, dtype=float) for a in quad[1:]) if quad is not None else \
                (np.zeros((0, 0)), np.zeros((0, 0)), np.zeros(0), np.zeros(0))
        #: Step weights w (N,) by N: interval k's steps are ``w_k h``; an N not listed is equidistant.
        self.weights: dict[int, NDArray] = {}
        self.stats = {"compiled": self.kernels is not None, "evaluations": 0, "jacobians": 0}

    def step_weights(self, L: int) -> tuple[NDArray, NDArray] | None:
        """(w, C) of the L = N s steps: step l is ``w_l h`` long and starts at ``t0 + C_l h``; None if equidistant."""
        w = self.weights.get(L // self.s)
        if w is None:
            return None
        wl = np.repeat(np.asarray(w, dtype=float), self.s)
        return wl, np.concatenate([[0.0], np.cumsum(wl)[:-1]])

    def _step_time(self, h: float, l: int, wc: tuple[NDArray, NDArray] | None = None) -> float:
        if wc is not None:
            return self.t0 + wc[1][l] * h
        k, j = divmod(l, self.s)
        return self.t0 + k * (self.s * h) + j * h

    def states(self, U: NDArray, h: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Nodes (B,L+1,n), stage points and slopes (4,B,L,n) of a batch (U (B,N,m), h (B,))."""
        Us = np.ascontiguousarray(np.repeat(U, self.s, axis=1), dtype=float)
        h = np.ascontiguousarray(h, dtype=float)
        B, L, _ = Us.shape
        n = self.n
        Y = np.empty((B, L + 1, n))
        st = np.empty((4, B, L, n))
        ks = np.empty((4, B, L, n))
        wc = self.step_weights(L)
        if self.kernels is not None:
            # equidistant: empty weights, the loop's own t0 + (l // s) s h + (l % s) h, bit for bit
            w, c = (_NO_WEIGHTS, _NO_WEIGHTS) if wc is None else wc
            self._rk4_map(self.kernels.f, self.kernels.f_params, self.x0, Us, h, self.t0, self.s, w, c,
                          *self._cost, Y, st, ks)
            return Y, st, ks
        f = self.model.f
        Y[:, 0] = self.x0
        wl = np.ones(L) if wc is None else wc[0]  # h * 1.0 is h: the equidistant map bit for bit
        if self.time_invariant and B == 1:
            # unbatched arrays: a model call on shape (n,) is cheaper than on (1, n)
            hh, x, t = float(h[0]), Y[0, 0], self.t0
            for l in range(L):
                x, points, slopes = rk4_stages(f, x, Us[0, l], hh * wl[l], t, t, t)
                st[:, 0, l], ks[:, 0, l] = points, slopes
                Y[0, l + 1] = x
            return Y, st, ks
        if self.time_invariant:
            hb = h[:, None]
            x = Y[:, 0]
            t = self.t0
            for l in range(L):
                x, points, slopes = rk4_stages(f, x, Us[:, l], hb * wl[l], t, t, t)
                for i in range(4):
                    st[i, :, l], ks[i, :, l] = points[i], slopes[i]
                Y[:, l + 1] = x
            return Y, st, ks
        for b in range(B):
            hh = float(h[b])
            x = Y[b, 0]
            for l in range(L):
                t = self._step_time(hh, l, wc)
                hl = hh if wc is None else hh * wl[l]
                x, points, slopes = rk4_stages(f, x, Us[b, l], hl, t, t + 0.5 * hl, t + hl)
                st[:, b, l] = points
                ks[:, b, l] = slopes
                Y[b, l + 1] = x
        return Y, st, ks

    def evaluate(self, requests: Sequence[_Request]) -> list[_Eval]:
        """Evaluate requests (any mix of N), batching the members of equal N."""
        out: list[_Eval | None] = [None] * len(requests)
        groups: dict[int, list[int]] = {}
        for i, r in enumerate(requests):
            groups.setdefault(r.U.shape[0], []).append(i)
        # trial points of line searches may overflow; that is detected, not warned about
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for members in groups.values():
                for i, e in zip(members, self._evaluate_group([requests[i] for i in members])):
                    out[i] = e
        return out  # type: ignore[return-value]

    def _evaluate_group(self, reqs: list[_Request]) -> list[_Eval]:
        results: list[_Eval | None] = [r.traj.cached(r.U, r.h) for r in reqs]
        todo = [i for i, e in enumerate(results) if e is None]
        if todo:
            U = np.stack([reqs[i].U for i in todo])
            h = np.array([reqs[i].h for i in todo], dtype=float)
            nodes, st, ks = self.states(U, h)
            for j, i in enumerate(todo):
                results[i] = _Eval(U=np.array(reqs[i].U, dtype=float), h=float(h[j]), nodes=nodes[j],
                                   stages=st[:, j], ks=ks[:, j])
            self.stats["evaluations"] += len(todo)
        need = [i for i, r in enumerate(reqs)
                if ((r.jac or r.nodes) and results[i].S_end is None) or (r.nodes and results[i].S_nodes is None)]
        for want_nodes in (False, True):
            sel = [i for i in need if bool(reqs[i].nodes) == want_nodes]
            if not sel:
                continue
            st = np.stack([results[i].stages for i in sel], axis=1)
            ks = np.stack([results[i].ks for i in sel], axis=1)
            U = np.stack([results[i].U for i in sel])
            h = np.array([results[i].h for i in sel])
            S, Sn = self.sensitivities(st, ks, U, h, nodes=want_nodes)
            for j, i in enumerate(sel):
                results[i].S_end = S[j]
                if want_nodes:
                    results[i].S_nodes = Sn[j]
        for i, r in enumerate(reqs):
            r.traj.store(results[i])
        return results  # type: ignore[return-value]
