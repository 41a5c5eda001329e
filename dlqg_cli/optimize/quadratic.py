"""Fixed final time: the quadratic cost with an optional terminal constraint, and the solve
(:func:`_run_fixed`) and reachability test (:func:`_feasible_at`) the fixed-T problem shares.

The running cost is integrated by RK4 as an extra state after the plant's (``_QuadModel``):
the same stages and steps as the state, fourth-order accurate, and for a linear plant
exactly quadratic in the inputs.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from ..errors import NumericalError
from .adjoint import _lbfgs_fixed
from .engine import _Eval, _Request, _probe_time_invariance
from .problem import _Candidate
from .solve import _FEAS_TOL, _least_violation, _run
from .transcription import _NLP, _Context, _Point, _state_scale, _unreachable


def _run_fixed(ctx: _Context, nlp: _NLP, z0: NDArray, objective: Callable, grad: Callable, kind: str) -> _Candidate:
    """The SQP and Newton's KKT step from ``z0`` (:func:`~dlqg_cli.optimize.solve._run`), the one start of ``kind``."""
    cand = _run(ctx, _Point(ctx, nlp), nlp, z0, _Candidate(kind=kind, N=nlp.N, nlp=nlp), objective, grad)
    if cand.overflowed:
        raise _horizon_overflow(cand)
    return cand


def _horizon_overflow(cand: _Candidate) -> NumericalError:
    """The error for a fixed-horizon solve that met a trajectory beyond the floating-point range."""
    return NumericalError(f"trajectory: the {cand.kind} solve on {cand.N} intervals over {cand.nlp.T_f:g} s met a "
                          "trajectory beyond the floating-point range (the plant grows too fast over the "
                          "horizon, or the inputs drive it there); try a shorter horizon, a smaller "
                          "trajectory.u_max or more trajectory.substeps")


def _feasible_at(ctx: _Context, N: int, T_f: float, starts: list[NDArray],
                 u_scale: NDArray | None = None) -> tuple[bool, NDArray, float, int]:
    """Is x_final reachable on N intervals of total duration T_f? Least violation from several
    starts. Returns (feasible, best v, least violation (scaled), iterations)."""
    nlp = _NLP(ctx, N, t_f=T_f, u_scale=u_scale)
    res = [_least_violation(_Point(ctx, nlp), nlp, v0, None) for v0 in starts]
    best = min(res, key=lambda r: r[1])
    return best[1] <= _FEAS_TOL, best[0], best[1], sum(r[2] for r in res)


class _QuadModel:
    """The plant with the running cost L(x, u) of problem ``P`` appended as a quadrature state; the
    plant states' arithmetic is untouched."""

    def __init__(self, model: Any, P: Any):
        n, m = int(model.n), int(model.m)
        self.model = model
        self.n, self.m = n + 1, m
        self.Qx = P.Qx if P.Qx is not None else np.zeros((n, n))
        self.Ru = P.Ru if P.Ru is not None else np.zeros((m, m))
        self.x_ref = P.x_ref if P.x_ref is not None else (P.x_final if P.x_final is not None else np.zeros(n))
        self.u_ref = P.u_ref if P.u_ref is not None else np.zeros(m)
        self.time_invariant = _probe_time_invariance(model)
        self.quadrature = (model, self.Qx, self.Ru, self.x_ref, self.u_ref)  # the compiled RK4 map's

    def f(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        xs = x[..., :-1]
        dx = np.asarray(self.model.f(xs, u, t))
        ex, eu = xs - self.x_ref, u - self.u_ref
        L = np.einsum("...i,ij,...j->...", ex, self.Qx, ex) + np.einsum("...i,ij,...j->...", eu, self.Ru, eu)
        # broadcast for x and u of other batch shapes (the numpy RK4 calls it per step)
        return np.concatenate([dx, np.broadcast_to(L, dx.shape[:-1])[..., None]], axis=-1)

    def dfdx(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        xs = x[..., :-1]
        J = self._with_cost_row(self.model.dfdx(xs, u, t), 2.0 * (xs - self.x_ref) @ self.Qx)
        return np.concatenate([J, np.zeros(J.shape[:-1] + (1,))], axis=-1)  # nothing depends on the quadrature

    def dfdu(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        return self._with_cost_row(self.model.dfdu(x[..., :-1], u, t), 2.0 * (u - self.u_ref) @ self.Ru)

    @staticmethod
    def _with_cost_row(D: Any, row: NDArray) -> NDArray:
        """The plant's Jacobian D (..., n, k) above the running cost's derivative ``row`` (..., k): (..., n + 1, k)."""
        return np.concatenate([np.asarray(D), row[..., None, :]], axis=-2)


# Up to this many inputs (N m) the SQP and Newton's step on dense sensitivities (64 inputs of
# the IBM robot: 0.3 s, L-BFGS-B needs 10x more iterations); above it, without terminal
# constraint or state bounds, adjoint gradients and L-BFGS-B in O(N) memory (N = 400, 4
# states: 185 s and 22 GB dense, 5 s and 92 MB adjoint, the same cost to 1e-15).
_DENSE_MAX_INPUTS = 64


# Seeded random feasibility starts beside the reference input, which (often u = 0) can be a
# point where x_final does not move with the inputs to first order (a unicycle's sideways
# position needs a speed and a turn): least squares cannot leave it, other starts can.
_RANDOM_FEASIBILITY_STARTS = 4


def _quadratic(ctx: _Context) -> _Candidate:
    """Fixed final time, quadratic cost (:class:`~.problem.OptimizeProblem`), optional terminal constraint;
    ``ctx`` integrates a :class:`_QuadModel`."""
    P = ctx.problem
    n, m = ctx.n, ctx.m
    T_f = float(P.final_time)
    N = int(P.segments) if P.segments is not None else int(round(T_f / P.sample_time))
    Fx = P.Fx if P.Fx is not None else np.zeros((n, n))
    x_ref, u_ref = ctx.engine.model.x_ref, ctx.engine.model.u_ref  # the _QuadModel's
    x_T = ctx.xf if ctx.xf is not None else x_ref
    u_scale = np.where(np.isfinite(ctx.umax), ctx.umax, np.maximum(1.0, np.abs(u_ref)))
    v0 = np.tile(u_ref / u_scale, N)  # the reference input
    ctx.x_scale = _state_scale(ctx, N, T_f, v0, u_unit=u_scale)
    nlp = _NLP(ctx, N, t_f=T_f, u_scale=u_scale, terminal=bool(P.terminal_constraint))
    v0 = np.clip(v0, nlp.lo, nlp.hi)
    its, ok = 0, True
    if nlp.terminal:
        # the reference input, and zero when it differs, then seeded random starts within half the bounds
        first = [v0, np.zeros_like(v0)] if np.any(v0 != 0.0) else [v0]
        ok, v0, viol, its = _feasible_at(ctx, N, T_f, first, u_scale)
        if not ok:
            rng = np.random.default_rng(P.seed)
            half = np.where(np.isfinite(nlp.hi), 0.5 * nlp.hi, 0.5)
            randoms = [rng.uniform(-half, half) for _ in range(_RANDOM_FEASIBILITY_STARTS)]
            ok, v1, viol1, its1 = _feasible_at(ctx, N, T_f, randoms, u_scale)
            its += its1
            if viol1 < viol:
                v0, viol = v1, viol1
    ev0 = ctx.engine.evaluate([_Request(v0.reshape(N, m) * u_scale, nlp.h)])[0]
    if not ok:
        err = ev0.x_end[:n] - ctx.xf if np.isfinite(viol) and np.all(np.isfinite(ev0.x_end)) else None
        raise _unreachable(ctx, f"in final_time {T_f:g} s", err, after=" with u at its bounds")

    def psi(xL: NDArray) -> float:
        """Psi(x(t_f)) + int L dt from the augmented final state."""
        e = xL[:n] - x_T
        return float(e @ Fx @ e + xL[n])

    # the objective relative to the start's, unless it vanishes there (e.g. at the references)
    J0 = abs(psi(ev0.x_end))
    J0 = J0 if np.isfinite(J0) and J0 > 1e-300 else 1.0

    def dcost(z: NDArray, ev: _Eval) -> NDArray:
        e = ev.x_end[:n] - x_T
        g = (2.0 * Fx @ e) @ ev.S_end[:n, : nlp.nv] + ev.S_end[n, : nlp.nv]
        return g * nlp.col / J0

    def terminal_cost(xL: NDArray) -> tuple[float, NDArray]:
        return psi(xL) / J0, np.concatenate([2.0 * Fx @ (xL[:n] - x_T), [1.0]]) / J0

    if not nlp.terminal and not ctx.bounded_states and nlp.nz > _DENSE_MAX_INPUTS:
        cand = _lbfgs_fixed(ctx, nlp, v0, terminal_cost, kind="quadratic")
        if not np.isfinite(cand.objective):  # its end point's trajectory overflowed
            raise _horizon_overflow(cand)
    else:
        cand = _run_fixed(ctx, nlp, v0, lambda z, ev: psi(ev.x_end) / J0, dcost, kind="quadratic")
    cand.objective *= J0
    cand.iterations += its
    ctx.records.append(cand.record())
    return cand
