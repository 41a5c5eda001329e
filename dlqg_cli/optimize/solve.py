"""The solve chain on a start's ``_Point``: :func:`_run` (the SQP of :mod:`.sqp`, then
:func:`_finish`: Newton's KKT step and the classification) and :func:`_least_violation` (the
least violation at a fixed t_f: reachability, the ascent starts).
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from .engine import _Eval
from .kkt import _kkt_residual
from .problem import _Candidate
from .sqp import _CONVERGED, _correct, _newton, _sqp
from .transcription import _NLP, _Context, _NonFinite, _Point, _terminal_tol


# First-order optimality accepted as convergence (relative to the objective gradient): Newton's
# step at a bang-bang vertex reaches round-off (1e-15) and the multiplier fit 1e-8 or better;
# 1e-6 still certifies a stationary point, not a stalled one.
_KKT_TOL = 1e-6
_FEAS_TOL = 1e-10  # scaled terminal error below which the least violation counts as feasible


def _least_violation(point: _Point, nlp: Any, v0: NDArray, tau: float | None) -> tuple[NDArray, float, int]:
    """Least violation at fixed t_f: projected Levenberg-Marquardt on the scaled terminal error
    and state-bound excess in the inputs ``v`` (the first ``nlp.nv`` unknowns), within their
    bounds; ``tau``: a free-time program's scaled t_f (None: fixed time). Its minimum-norm steps
    converge quadratically to a feasible point when there is one and stall at a local least
    violation otherwise, in at most 40 steps to 1e-11. Returns (v, max |residual|, iterations); an
    overflow at ``v0`` gives an infinite residual (``_NonFinite`` is never raised)."""
    nv = nlp.nv

    def z_of(v: NDArray) -> NDArray:
        return v if tau is None else np.concatenate([v, [tau]])

    def residual(ev: _Eval) -> tuple[NDArray, float]:  # the terminal error, the state bounds' excess; half its square
        r = np.concatenate([nlp.ceq(ev), np.minimum(nlp.cin(ev), 0.0)])  # (finite: point.at raises on an overflow)
        return r, 0.5 * float(r @ r)

    vlo, vhi = np.asarray(nlp.lo[:nv], float), np.asarray(nlp.hi[:nv], float)
    v = np.clip(np.asarray(v0, dtype=float), vlo, vhi)
    mu, stall, it = 1e-4, 0, 0
    try:
        ev = point.at(z_of(v), True)
    except _NonFinite:
        return v, math.inf, 1
    r, F = residual(ev)
    for it in range(1, 41):
        if np.max(np.abs(r), initial=0.0) <= 1e-11:
            break
        J = np.concatenate([nlp.jeq(ev)[:, :nv], nlp.jin(ev)[:, :nv] * (nlp.cin(ev) < 0.0)[:, None]])
        J = np.where(np.isfinite(J), J, 0.0)
        g = J.T @ r
        free = ~(((v >= vhi) & (g < 0)) | ((v <= vlo) & (g > 0)))  # not held by a bound
        Jf = J[:, free]
        scale = max(float(np.einsum("ij,ij->", Jf, Jf)) / max(Jf.shape[0], 1), 1e-300)
        wide = Jf.shape[0] <= Jf.shape[1]  # the smaller normal equations: in the rows' space or the columns'
        M, b = (Jf @ Jf.T, r) if wide else (Jf.T @ Jf, Jf.T @ r)
        for _ in range(12):  # the damping raised until a step lowers F
            y = np.linalg.solve(M + mu * scale * np.eye(M.shape[0]), b)
            vn = v.copy()
            vn[free] -= Jf.T @ y if wide else y
            vn = np.clip(vn, vlo, vhi)
            try:
                rn, Fn = residual(point.at(z_of(vn), False))
            except _NonFinite:
                Fn = math.inf
            if Fn < F:
                break
            mu *= 10.0
        else:
            break
        stall = stall + 1 if Fn > 0.9 * F else 0
        v, F, r = vn, Fn, rn
        mu = max(mu * 0.1, 1e-12)
        ev = point.at(z_of(v), True)  # its states known: never raises
        if stall >= 4:
            break
    return v, float(np.max(np.abs(r), initial=0.0)), it


def _polish(point: _Point, nlp: Any, z: NDArray) -> NDArray:
    """Up to four minimum-norm Gauss-Newton corrections of the terminal equality (down to 1e-14) in
    the variables off their bounds (by 1e-9), each kept only if it lowers the terminal error
    without raising a state bound's violation."""
    for _ in range(4):
        ev = point.at(z, True)
        c = nlp.ceq(ev)
        err = np.max(np.abs(c), initial=0.0)
        if not 1e-14 < err < math.inf:
            break
        znew = np.clip(_correct(z, (z - nlp.lo > 1e-9) & (nlp.hi - z > 1e-9), nlp.jeq(ev), c), nlp.lo, nlp.hi)
        evn = point.at(znew, False)  # an overflow here marks the start overflowed: it is retried shorter
        worse = np.min(nlp.cin(evn), initial=0.0) < np.min(nlp.cin(ev), initial=0.0) - 1e-12  # a bound's violation
        if worse or not np.max(np.abs(nlp.ceq(evn))) < err:  # (a NaN error lowers nothing)
            break
        z = znew
    return z


def _run(ctx: _Context, point: _Point, nlp: _NLP, z0: NDArray, cand: _Candidate, fun: Callable,
         grad: Callable) -> _Candidate:
    """The SQP from ``z0`` (:func:`_sqp_phase`), then :func:`_finish`; a start that overflows is
    marked ``overflowed`` (neither raises ``_NonFinite``)."""
    z = _sqp_phase(ctx, point, nlp, z0, cand, fun, grad, "optimize")
    return cand if z is None else _finish(ctx, point, nlp, cand, z, fun, grad)


def _sqp_phase(ctx: _Context, point: _Point, nlp: Any, z0: NDArray, cand: _Candidate, fun: Callable,
               grad: Callable, phase: str) -> NDArray | None:
    """:func:`~.sqp._sqp` from ``z0``, its status, message and iterations recorded in ``cand``, its
    progress events tagged ``phase``; None (``cand`` marked ``overflowed``) when the trajectory overflows."""
    P = ctx.problem
    try:
        z, cand.status, nit, cand.message = _sqp(point, nlp, z0, fun=fun, grad=grad, maxiter=P.max_iterations,
                                                 ftol=P.optimality_tol, emit=ctx.emit, tag=cand.tag(phase))
    except _NonFinite:
        cand.message, cand.overflowed = "the trajectory overflowed", True
        return None
    cand.iterations += nit
    return z


def _finish(ctx: _Context, point: _Point, nlp: _NLP, cand: _Candidate, z: NDArray, fun: Callable,
            grad: Callable) -> _Candidate:
    """Newton's KKT step from ``z``, then the end point classified in ``cand``: feasible (x_final
    to :func:`_terminal_tol`, the state bounds to ``terminal_tol``), its KKT residual, converged.

    After an unconverged Newton step the Gauss-Newton polish of the terminal equality: without it
    the IBM robot under gravity 1 m/s^2 loses its converged bang-bang start and ends at t_f =
    2.07 s (an ascent start) instead of 1.67 s."""
    try:
        zn, ok, steps = _newton(point, nlp, z, fun, grad)
        cand.iterations += steps
        z = zn if ok else _polish(point, nlp, zn)
        ev = point.at(z, True)
    except _NonFinite:
        cand.message, cand.overflowed = cand.message + "; the trajectory overflowed", True
        return cand
    n, tol = ctx.n, ctx.problem.terminal_tol
    miss = np.abs(ev.x_end[:n] - ctx.xf) if ctx.xf is not None else np.zeros(n)
    scale = np.repeat(ctx.x_scale[[i for i, _, _ in nlp.brows]], nlp.N * ctx.s)  # the bounds' excess in state units
    cand.bound_violation = float(-np.min(nlp.cin(ev) * scale, initial=0.0)) if nlp.brows else 0.0
    cand.z, cand.t_f = z, nlp.t_f(z)
    cand.objective = cand.t_f if nlp.free_time else float(fun(z, ev))
    cand.terminal_error = float(np.max(miss))
    reached = not nlp.terminal or bool(np.all(miss <= _terminal_tol(ctx, ev.nodes)))
    cand.feasible = reached and cand.bound_violation <= max(tol, 1e-9)
    cand.kkt = _kkt_residual(nlp, ev, z, grad(z, ev))
    if not ok and cand.kkt > _KKT_TOL:
        cand.message += "; Newton's KKT step did not converge"
    cand.converged = cand.feasible and cand.status in _CONVERGED and cand.kkt <= _KKT_TOL
    if not cand.feasible and nlp.terminal:
        cand.least_violation = ev.x_end[:n] - ctx.xf
    return cand
