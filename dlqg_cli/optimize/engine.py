"""The RK4 map, batched over members (U, h), with its exact derivatives.

The states come from :func:`~dlqg_cli.optimize.rk4map.rk4_map` over a model's compiled kernels
(:func:`_compiled_kernels` says which models and lengths), else from the numpy RK4 of :mod:`dlqg_cli.integrate`:
either way the sequential RK4 map itself, no tolerance. The step Jacobians differentiate that discrete scheme
(``dfdx``, ``dfdu`` at the stage points; for a time-varying model d/dh also takes df/dt by central differences).
``t_f`` enters only through ``h = t_f / (N s)``; aperiodic ``weights`` make interval k's steps ``w_k h`` long.

B members, N intervals, s substeps, L = N s steps, W = N m + 1 parameters w = (U.ravel(), h). Nodes (B, L+1, n);
stage points and slopes (4, B, L, n), stage axis first so each stage's Jacobians are contiguous for matmul.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import NDArray

from ..integrate import rk4_floats, rk4_stages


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
    """One member to evaluate; ``known``: an evaluation of the same (U, h) whose states are reused."""

    U: NDArray
    h: float
    jac: bool = False
    nodes: bool = False
    known: _Eval | None = None


_STAGE_C = (0.0, 0.5, 0.5, 1.0)  # stage time offsets in units of h


def _probe_time_invariance(model: Any) -> bool:
    """Whether ``model.f`` ignores ``t``: its ``time_invariant`` attribute, else ``f`` at four times, bit for bit."""
    flag = getattr(model, "time_invariant", None)
    if flag is not None:
        return bool(flag)
    rng = np.random.default_rng(12345)
    x, u = rng.standard_normal((3, model.n)) * 0.3, rng.standard_normal((3, model.m)) * 0.3
    f0 = np.asarray(model.f(x, u, 0.0))
    return all(np.array_equal(np.asarray(model.f(x, u, t)), f0) for t in (0.7390851332, -3.14159, 123.456))


_COMPILE_ABOVE_STEPS = 250  # RK4 steps of a trajectory: at most this many do not repay numba's start-up
_FLOAT_TERMS = 40  # n (n + m) up to which a built-in model's f is cheap on Python floats (the robot's 24)


def _plant(model: Any) -> tuple[Any, str]:
    """The plant inside output maps, and its kind: ``"floats"`` (a built-in model's own class,
    small enough to run on Python floats), ``"builtin"`` (a larger one), ``"derived"`` (a
    subclass of one, or of an output map: it may redefine ``f``) or ``"other"``."""
    from ..models.base import LinearOutput
    from ..models.lti import LTI
    from ..models.two_link import TwoLink

    while type(model) is LinearOutput:
        model = model.plant
    if type(model) in (LTI, TwoLink):
        return model, "floats" if model.n * (model.n + model.m) <= _FLOAT_TERMS else "builtin"
    return model, "derived" if isinstance(model, (LTI, TwoLink, LinearOutput)) else "other"


def _compiled_kernels(model: Any, steps: int | None):
    """The compiled kernels of ``model.f``, or None (then numba is not imported): a built-in model's, or those
    of another model with ``compiled_kernels``; never a subclass of a built-in model or of an output map (it may
    redefine ``f``).

    A built-in model small enough for Python floats (:func:`_plant`) skips them for trajectories of at most
    ``_COMPILE_ABOVE_STEPS`` steps (``steps``; None: unknown): its ``f`` costs microseconds a point, and such a
    solve takes less than numba's start-up in a fresh process (~0.8 s). A larger plant's ``f`` costs more
    (12-state 6-input LTI, N = 25: 3.3 s on floats, 0.4 s compiled; PUMA, N = 20: 3.4 s in numpy, 0.9 s compiled)."""
    plant, kind = _plant(model)
    short = steps is not None and steps <= _COMPILE_ABOVE_STEPS
    if kind == "derived" or (kind == "floats" and short) or (kind == "other" and not callable(
            getattr(plant, "compiled_kernels", None))):
        return None
    from ..models.compiled import kernels_of

    return kernels_of(plant)


class _Engine:
    """Evaluates the RK4 map of ``model`` from ``x0`` (n,) at ``t0``, ``substeps`` steps an interval
    (a trajectory at most ``steps``), for many (U, h) at once."""

    def __init__(self, model: Any, x0: NDArray, substeps: int, t0: float = 0.0, steps: int | None = None):
        self.model = model
        self.x0, self.t0, self.s = np.asarray(x0, dtype=float), float(t0), int(substeps)
        self.n, self.m = int(model.n), int(model.m)
        self.time_invariant = _probe_time_invariance(model)
        # a quadrature of the running cost, (plant, Qx, Ru, x_ref, u_ref), has no float path: it keeps the compiled loop
        quad = getattr(model, "quadrature", None)
        self.kernels = _compiled_kernels(model if quad is None else quad[0], steps if quad is None else None)
        plant, kind = _plant(model)
        # a built-in plant's f at one point on Python floats, the compiled kernels' bits (rk4_floats
        # does rk4_stages's arithmetic): every member of a batch integrated alone gives its bits
        self._f_floats = getattr(plant, "_f_floats", None) if kind == "floats" and self.time_invariant else None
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

    def _step_times(self, h: float, L: int, wc: tuple[NDArray, NDArray] | None) -> list[float]:
        """Start times of the L steps of one member (step length h): ``t0 + (l // s) s h + (l % s) h``
        (IEEE arithmetic: the compiled loop's, bit for bit), or ``t0 + C_l h`` with weights."""
        if wc is not None:
            return (self.t0 + wc[1] * h).tolist()
        l = np.arange(L)
        return (self.t0 + (l // self.s) * (self.s * h) + (l % self.s) * h).tolist()

    def states(self, U: NDArray, h: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Nodes (B,L+1,n), stage points and slopes (4,B,L,n) of a batch (U (B,N,m), h (B,))."""
        Us = np.repeat(U, self.s, axis=1)  # a new C-ordered array, float as evaluate's U and h
        B, L, _ = Us.shape
        Y = np.empty((B, L + 1, self.n))
        st, ks = np.empty((4, B, L, self.n)), np.empty((4, B, L, self.n))  # stage points, slopes
        wc = self.step_weights(L)
        if self.kernels is not None:
            from .rk4map import rk4_map

            # empty weights: the loop computes its equidistant times as _step_times does, bit for bit
            w, c = (np.zeros(0), np.zeros(0)) if wc is None else wc
            rk4_map(self.kernels.f, self.kernels.f_params, self.x0, Us, h, self.t0, self.s, w, c,
                    *self._cost, Y, st, ks)
            return Y, st, ks
        wl = (np.ones(L) if wc is None else wc[0]).tolist()  # h * 1.0 is h: the equidistant map bit for bit
        # a time-invariant model steps the whole batch at once (one member unbatched: f on (n,) is cheaper than
        # on (1, n)), a built-in one member by member on Python floats, a time-varying one each member at its own times
        batched = self.time_invariant and B > 1 and self._f_floats is None
        for b in [slice(None)] if batched else range(B):
            hb = h[:, None] if batched else float(h[b])
            times = [self.t0] * L if self.time_invariant else self._step_times(hb, L, wc)
            Y[b, 0] = self.x0
            run = []  # (state, stage points, slopes) of each step
            x, Ub = (self.x0.tolist(), Us[b].tolist()) if self._f_floats is not None else (Y[b, 0], None)
            for l in range(L):
                hl, t = hb * wl[l], times[l]
                if Ub is not None:
                    run.append(rk4_floats(self._f_floats, x, Ub[l], hl))
                else:
                    ts = (t, t, t) if self.time_invariant else (t, t + 0.5 * hl, t + hl)
                    run.append(rk4_stages(self.model.f, x, Us[b, l], hl, *ts))
                x = run[-1][0]
            for out, part in zip((Y[b, 1:], st[:, b], ks[:, b]), zip(*run)):
                out[...] = np.moveaxis(np.array(part), 0, -2)  # one copy per member, not per step
        return Y, st, ks

    def _stage_jacobians(self, st: NDArray, Us: NDArray, h: NDArray):
        """dfdx (4,B,L,n,n), dfdu (4,B,L,n,m) at the stage points, and for a time-varying model df/dt
        (4,B,L,n) by central differences (else None)."""
        model = self.model
        if self.time_invariant:
            Ub = np.broadcast_to(Us, st.shape[:-1] + (self.m,))
            return np.asarray(model.dfdx(st, Ub, self.t0)), np.asarray(model.dfdu(st, Ub, self.t0)), None
        _, B, L, n = st.shape
        wc = self.step_weights(L)
        J, Ju, ft = np.empty(st.shape + (n,)), np.empty(st.shape + (self.m,)), np.empty(st.shape)
        for b in range(B):
            hh = float(h[b])
            for l, t in enumerate(self._step_times(hh, L, wc)):
                hl = hh if wc is None else hh * wc[0][l]
                for i, c in enumerate(_STAGE_C):
                    x, u, ti = st[i, b, l], Us[b, l], t + c * hl
                    J[i, b, l] = model.dfdx(x, u, ti)
                    Ju[i, b, l] = model.dfdu(x, u, ti)
                    dt = 1e-6 * max(1.0, abs(ti))
                    ft[i, b, l] = (np.asarray(model.f(x, u, ti + dt)) - np.asarray(model.f(x, u, ti - dt))) / (2.0 * dt)
        return J, Ju, ft

    def _step_maps(self, st, ks, Us, h):
        """Jacobians of every RK4 step: A (B,L,n,n), Bu (B,L,n,m) and c (B,L,n) = d/dh."""
        J, Ju, ft = self._stage_jacobians(st, Us, h)
        # step l is w_l h long from t0 + C_l h (d/dh through both); w = 1 (h * 1.0 is h): bit for bit
        w, C = self.step_weights(st.shape[2]) or (np.ones(st.shape[2]), np.arange(st.shape[2], dtype=float))
        h3 = h[:, None, None, None] * w[None, :, None, None]
        _, J2, J3, J4 = J

        def chain(D: NDArray) -> NDArray:  # d(step) from the stages' own dfdx or dfdu, each through those before it
            D2 = D[1] + (0.5 * h3) * (J2 @ D[0])
            D3 = D[2] + (0.5 * h3) * (J3 @ D2)
            D4 = D[3] + h3 * (J4 @ D3)
            return (h3 / 6.0) * (D[0] + 2.0 * (D2 + D3) + D4)

        A, Bu = chain(J), chain(Ju)
        A += np.eye(self.n)  # in place: no second (B, L, n, n) array
        # d(step)/dh: stage i is f(y + c_i h k_{i-1}) (at time t0 + (l + c_i) h)
        w2 = w[None, :, None]
        h2 = h[:, None, None] * w2
        k1, k2, k3, k4 = (w2 * k for k in ks)  # dH/dh = w: the slopes' share scales
        if ft is None:
            d2 = _mv(J2, 0.5 * k1)
            d3 = _mv(J3, 0.5 * k2 + (0.5 * h2) * d2)
            d4 = _mv(J4, k3 + h2 * d3)
            dsum = 2.0 * (d2 + d3) + d4
        else:
            g = [ft[i] * (C + c * w)[None, :, None] for i, c in enumerate(_STAGE_C)]  # at t0 + (C_l + c_i w_l) h
            d2 = _mv(J2, 0.5 * k1 + (0.5 * h2) * g[0]) + g[1]  # d k1 / dh: g[0] alone
            d3 = _mv(J3, 0.5 * k2 + (0.5 * h2) * d2) + g[2]
            d4 = _mv(J4, k3 + h2 * d3) + g[3]
            dsum = g[0] + 2.0 * (d2 + d3) + d4
        return A, Bu, (k1 + 2.0 * (k2 + k3) + k4) / 6.0 + (h2 / 6.0) * dsum

    def sensitivities(self, st, ks, U, h, nodes: bool):
        """S_end (B, n, W): the final state w.r.t. w; with ``nodes`` also S_nodes (B, L+1, n, W), else None.

        Without ``nodes`` a backward sweep over the interval maps gives S_end in O(N n m) memory;
        every node's sensitivities (state bounds) are O(N^2 n m) (robot N = 2000: 256 MB)."""
        B, N, m = U.shape
        n, s = self.n, self.s
        # each step map of interval k, composed in place with the interval's steps before it
        PA, PB, Pc = (a.reshape((B, N, s) + a.shape[2:]) for a in self._step_maps(st, ks, np.repeat(U, s, axis=1), h))
        for j in range(1, s):
            Aj = PA[:, :, j]  # step j's own map until its composite is written last
            PB[:, :, j] += Aj @ PB[:, :, j - 1]
            Pc[:, :, j] += _mv(Aj, Pc[:, :, j - 1])
            PA[:, :, j] = Aj @ PA[:, :, j - 1]
        Ak, Bk, ck = PA[:, :, -1], PB[:, :, -1], Pc[:, :, -1]
        W = N * m + 1
        self.stats["jacobians"] += B
        if not nodes:
            # Phi_k = d x_N / d x_{k+1}: x_N depends on u_k through Phi_k B_k, on h through sum Phi_k c_k
            S_end = np.zeros((B, n, W))
            Phi = np.broadcast_to(np.eye(n), (B, n, n)).copy()
            for k in range(N - 1, -1, -1):
                S_end[:, :, k * m:(k + 1) * m] = Phi @ Bk[:, k]
                S_end[:, :, -1] += _mv(Phi, ck[:, k])
                Phi = Phi @ Ak[:, k]
            return S_end, None
        S = np.zeros((B, N + 1, n, W))
        for k in range(N):
            S[:, k + 1, :, : k * m] = Ak[:, k] @ S[:, k, :, : k * m]
            S[:, k + 1, :, k * m : (k + 1) * m] = Bk[:, k]
            S[:, k + 1, :, -1] = _mv(Ak[:, k], S[:, k, :, -1]) + ck[:, k]
        inner = PA @ S[:, :N, None]  # (B,N,s,n,W)
        for k in range(N):
            inner[:, k, :, :, k * m : (k + 1) * m] += PB[:, k]
        inner[..., -1] += Pc
        S_nodes = np.concatenate([S[:, :1], inner.reshape(B, N * s, n, W)], axis=1)
        return S[:, -1], S_nodes

    def evaluate(self, requests: Sequence[_Request]) -> list[_Eval]:
        """The states no cache holds, then the sensitivities asked for, one batch each: the requests of one
        call share N and ``nodes`` (every caller's are one start's points)."""
        evs: list[Any] = [r.known for r in requests]
        # trial points of line searches may overflow; that is detected, not warned about
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            if sel := [i for i, e in enumerate(evs) if e is None]:
                U = np.stack([requests[i].U for i in sel]).astype(float)
                h = np.array([requests[i].h for i in sel], dtype=float)
                nodes, st, ks = self.states(U, h)
                for j, i in enumerate(sel):
                    evs[i] = _Eval(U=U[j], h=float(h[j]), nodes=nodes[j], stages=st[:, j], ks=ks[:, j])
                self.stats["evaluations"] += len(sel)
            if group := [e for e, r in zip(evs, requests)
                         if ((r.jac or r.nodes) and e.S_end is None) or (r.nodes and e.S_nodes is None)]:
                S, Sn = self.sensitivities(np.stack([e.stages for e in group], axis=1),
                                           np.stack([e.ks for e in group], axis=1), np.stack([e.U for e in group]),
                                           np.array([e.h for e in group]), nodes=bool(requests[0].nodes))
                for j, e in enumerate(group):  # S_nodes stays None without nodes (set only with S_end)
                    e.S_end, e.S_nodes = S[j], None if Sn is None else Sn[j]
        return evs
