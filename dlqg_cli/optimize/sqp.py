"""A small dense SQP for ``min f(z) s.t. ceq(z) = 0, cin(z) >= 0, lo <= z <= hi`` (numpy only).

Each iteration solves a convex QP in the step ``d`` (:func:`~dlqg_cli.optimize.qp._qp`,
active set, the variable bounds held by fixing variables) built from the exact
constraint Jacobians of the transcription, then backtracks on the L1 exact-penalty
merit, trying a second-order correction when the full step is rejected. The QP is
always feasible: as in Kraft's SLSQP the linearised constraints are relaxed by
``(1 - delta)``, ``delta`` in [0, 1] penalised, so an inconsistent linearisation
gives a step that reduces the violation instead.

Two Hessians of the Lagrangian: :func:`_sqp` updates a damped BFGS matrix and finds
the active set from a guess (the coarse grid, the switch times: a few unknowns);
:func:`_newton` takes forward differences of the exact Jacobians in the variables
off their bounds, which makes it Newton's method on the KKT conditions, and
finishes a solve to round-off on all N m inputs. :mod:`.kkt` certifies the result.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from .engine import _Request
from .footprint import HESSIAN_BATCH_FLOATS, member_floats
from .qp import _Hessian, _qp
from .transcription import _NonFinite, _Point


_STALLED = 100  # our status: feasible, the objective stalled at round-off
_CONVERGED = (0, 8, _STALLED)  # the statuses whose end point Newton's finish may certify


# Weight of delta^2 / 2 in the QP (the unknowns and the constraints are scaled to order
# one): large enough that a consistent linearisation is followed (delta ~ 1e-8 of the
# multiplier terms), small enough to keep the reduced Hessian well conditioned.
_DELTA_WEIGHT = 1e8


class _State:
    """The problem's values (and, with ``jac``, derivatives) at one point."""

    def __init__(self, point: _Point, nlp: Any, z: NDArray, fun: Callable, grad: Callable, jac: bool):
        ev = point.at(z, jac)
        self.z = z
        self.f = float(fun(z, ev))
        self.ce = np.asarray(nlp.ceq(ev), float)
        self.ci = np.asarray(nlp.cin(ev, z), float) if nlp.brows else np.zeros(0)
        if not (np.isfinite(self.f) and np.all(np.isfinite(self.ce)) and np.all(np.isfinite(self.ci))):
            raise _NonFinite()
        if jac:
            self.g = np.asarray(grad(z, ev), float)
            self.Je = nlp.jeq(ev, z)
            self.Ji = nlp.jin(ev, z) if nlp.brows else np.zeros((0, z.size))

    def viol(self) -> tuple[NDArray, NDArray]:
        return np.abs(self.ce), np.maximum(-self.ci, 0.0)

    def cmax(self) -> float:
        ve, vi = self.viol()
        return float(max(np.max(ve, initial=0.0), np.max(vi, initial=0.0)))

    def merit(self, we: NDArray, wi: NDArray) -> float:
        ve, vi = self.viol()
        return self.f + float(we @ ve) + float(wi @ vi)


def _sqp(point: _Point, nlp: Any, z0: NDArray, fun: Callable, grad: Callable, *, maxiter: int,
         ftol: float, emit: Callable, tag: dict) -> tuple[NDArray, int, int, str]:
    """SQP from ``z0``; returns (z, status, iterations, message).

    Status 0: the predicted decrease ``|g'd|`` is below ``ftol`` (relative) at a point that
    satisfies the constraints to ``ftol``; ``_STALLED``: feasible and the objective unchanged
    at round-off over four iterations; 8: the line search found no decrease (at round-off);
    4: the linearised constraints stayed inconsistent (a local least violation); 9: the
    iteration limit. A start whose trajectory overflows raises ``_NonFinite``; trial points
    that overflow are backtracked from."""
    lo, hi = np.asarray(nlp.lo, float), np.asarray(nlp.hi, float)
    nz = lo.size
    s = _State(point, nlp, np.clip(np.asarray(z0, float), lo, hi), fun, grad, True)
    B = np.eye(nz)
    we, wi = np.zeros(s.ce.size), np.zeros(s.ci.size)
    history: list[float] = []
    x_scale = np.max(nlp.ctx.x_scale)
    for it in range(1, int(maxiter) + 1):
        d, delta, lam_e, lam_i, _ = _step(_Hessian(np.zeros(nz), np.arange(nz), B), s, lo, hi)
        ve, vi = s.viol()
        viol = float(ve.sum() + vi.sum())
        gd = float(s.g @ d)
        if viol <= ftol and abs(gd) <= ftol * max(1.0, abs(s.f)):
            return s.z, 0, it - 1, "optimal: predicted decrease and violation below optimality_tol"
        # no step and the relaxation at its bound: the QP found no way to reduce the violation
        if delta >= 1.0 - 1e-8 and np.max(np.abs(d), initial=0.0) <= 1e-12 and viol > ftol:
            return s.z, 4, it - 1, "the linearised constraints are inconsistent (a local least violation)"
        # Powell's weights: at least the multipliers, decreasing only slowly
        we = np.maximum(np.abs(lam_e), 0.5 * (we + np.abs(lam_e)))
        wi = np.maximum(np.abs(lam_i), 0.5 * (wi + np.abs(lam_i)))
        slope = gd - (1.0 - delta) * float(we @ ve + wi @ vi)
        if slope >= 0.0 and viol > 0.0:  # weights too small for this step to descend
            scale = (gd + 1e-12) / max((1.0 - delta) * float(we @ ve + wi @ vi), 1e-300)
            we, wi = we * 2 * scale + 1e-12, wi * 2 * scale + 1e-12
            slope = gd - (1.0 - delta) * float(we @ ve + wi @ vi)
        phi0 = s.merit(we, wi)
        new = _line_search(point, nlp, s, d, slope, phi0, we, wi, fun, grad, lo, hi)
        if new is None:  # 8 near feasibility (Newton's step takes over), 9 far from it
            status = 8 if viol <= 1e-8 else 9
            return s.z, status, it, "the line search found no decrease of the merit"
        new = _State(point, nlp, new.z, fun, grad, True)
        # damped BFGS update of the Lagrangian's Hessian (Powell): stays positive definite
        step = new.z - s.z
        yv = (new.g - new.Je.T @ lam_e - new.Ji.T @ lam_i) - (s.g - s.Je.T @ lam_e - s.Ji.T @ lam_i)
        B = _bfgs(B, step, yv, s.z)
        s = new
        ve, vi = s.viol()
        sc = nlp.ctx.x_scale if s.ce.size == nlp.ctx.x_scale.size else 1.0  # back to state units
        vmax = float(np.max(np.abs(s.ce) * sc, initial=0.0))
        vmax = max(vmax, float(np.max(vi, initial=0.0)))
        emit({**tag, "iteration": it, "t_f": nlp.t_f(s.z), "objective": s.f, "violation": vmax})
        history.append(s.f)
        if (len(history) > 4 and vmax <= 1e-12 * max(1.0, x_scale)
                and abs(history[-1] - history[-4]) <= 1e-14 * max(1.0, abs(s.f))):
            return s.z, _STALLED, it, "stopped: feasible and the objective stalled at round-off"
    return s.z, 9, int(maxiter), "iteration limit reached"


def _newton(point: _Point, nlp: Any, z: NDArray, fun: Callable, grad: Callable, iters: int = 12,
            active_tol: float = 1e-9) -> tuple[NDArray, bool, int]:
    """The SQP with the exact Hessian of the Lagrangian (:func:`_hessian`): Newton's method on
    the KKT conditions, from near the optimum to round-off. Returns (z, converged, steps).

    Converged: a step and the constraints at round-off with the Hessian positive definite on
    every working set's null space (a minimum, not a saddle)."""
    lo, hi = np.asarray(nlp.lo, float), np.asarray(nlp.hi, float)
    z = np.asarray(z, float)
    z = np.where(hi - z <= active_tol, hi, np.where(z - lo <= active_tol, lo, z))
    s = _State(point, nlp, z, fun, grad, True)
    lam_e, lam_i = _multipliers(s, lo, hi)
    for it in range(iters):
        H = _hessian(point, nlp, s, lam_e, lam_i, grad, lo, hi)
        if H is None:  # a perturbed trajectory overflowed: no Newton step here
            return s.z, False, it
        d, delta, lam_e, lam_i, convex = _step(H, s, lo, hi)
        if not convex:
            return s.z, False, it
        ve, vi = s.viol()
        cmax = s.cmax()
        # round-off: steps of 1e-11 of the O(1) scaled unknowns move t_f below the 1e-10 the
        # results are reproduced to, and 1e-12 is the scaled terminal residual's floor
        small = float(np.max(np.abs(d), initial=0.0)) <= 1e-11 * max(1.0, float(np.max(np.abs(s.z))))
        if small and cmax <= 1e-12:  # the last step, at round-off, is still taken
            zt = np.clip(s.z + d, lo, hi)
            try:
                last = _State(point, nlp, zt, fun, grad, False)
                return (zt if last.cmax() <= 1e-12 else s.z), True, it + 1
            except _NonFinite:
                return s.z, True, it
        # an exact penalty needs weights above |lambda|: twice, and positive when lambda = 0
        rho = 2.0 * float(np.max(np.abs(np.concatenate([lam_e, lam_i])), initial=0.0)) + 1e-8
        we, wi = np.full(ve.size, rho), np.full(vi.size, rho)
        slope = float(s.g @ d) - (1.0 - delta) * float(we @ ve + wi @ vi)
        new = _line_search(point, nlp, s, d, slope, s.merit(we, wi), we, wi, fun, grad, lo, hi)
        if new is None:
            return s.z, False, it + 1
        new = _State(point, nlp, new.z, fun, grad, True)
        ncmax = new.cmax()
        full = np.array_equal(new.z, np.clip(s.z + d, lo, hi))
        if full and small and ncmax <= 1e-12:
            return new.z, True, it + 1
        s = new
    return s.z, False, iters


def _multipliers(s: _State, lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray]:
    """Least-squares multipliers of the equalities and the active state bounds in the
    variables off their bounds."""
    free = (s.z > lo) & (s.z < hi)
    act = np.flatnonzero(s.ci <= 1e-10)  # scaled state-bound values at round-off: active
    A = np.concatenate([s.Je, s.Ji[act]])
    lam = np.linalg.lstsq(A[:, free].T, s.g[free], rcond=None)[0] if A.size and free.any() else np.zeros(A.shape[0])
    lam_i = np.zeros(s.ci.size)
    lam_i[act] = lam[s.ce.size:]
    return lam[:s.ce.size], lam_i


def _hessian(point: _Point, nlp: Any, s: _State, lam_e: NDArray, lam_i: NDArray, grad: Callable,
             lo: NDArray, hi: NDArray) -> _Hessian | None:
    """The Hessian of the Lagrangian by forward differences of the exact Jacobians in the
    variables off their bounds (one batched evaluation), the identity in the others (their
    curvature matters only once the QP releases one); None when a perturbed trajectory overflowed."""
    z = s.z
    F = np.flatnonzero((z > lo) & (z < hi))
    if F.size == 0:
        return _Hessian(np.ones(z.size), F, np.zeros((0, 0)))
    eps = 1e-6 * np.maximum(1.0, np.abs(z[F]))
    eps = np.where(z[F] + eps <= hi[F], eps, -eps)
    gL = s.g - s.Je.T @ lam_e - s.Ji.T @ lam_i
    eng, N = nlp.ctx.engine, nlp.N
    batch = max(1, HESSIAN_BATCH_FLOATS // member_floats(eng.n, eng.m, N * eng.s, N * eng.m + 1, point.nodes))
    cols = []
    for k in range(0, F.size, batch):  # the perturbed evaluations, a batch at a time
        zs = []
        for j, e in zip(F[k:k + batch], eps[k:k + batch]):
            zs.append(z.copy())
            zs[-1][j] += e
        evs = point.evaluate([_Request(*nlp.unpack(zj), jac=True, nodes=point.nodes) for zj in zs])
        for zj, evj, e in zip(zs, evs, eps[k:k + batch]):
            Je = nlp.jeq(evj, zj)
            Ji = nlp.jin(evj, zj) if nlp.brows else s.Ji
            cols.append(((np.asarray(grad(zj, evj)) - Je.T @ lam_e - Ji.T @ lam_i) - gL) / e)
    HF = np.array(cols)[:, F].T
    if not np.all(np.isfinite(HF)):
        return None
    return _Hessian(np.ones(z.size), F, 0.5 * (HF + HF.T))


def _bfgs(B: NDArray, step: NDArray, yv: NDArray, z: NDArray) -> NDArray:
    """Powell's damped BFGS update (positive definite by construction). Steps at round-off
    (below 1e-10 of z) carry noise, not curvature, and are skipped; a matrix whose curvature
    ran past 1e12 (a near-kink of the Lagrangian seen through a tiny step) restarts at I."""
    if np.max(np.abs(step)) <= 1e-10 * max(1.0, float(np.max(np.abs(z)))):
        return B
    Bs = B @ step
    sBs = float(step @ Bs)
    sy = float(step @ yv)
    if sy < 0.2 * sBs:
        theta = 0.8 * sBs / (sBs - sy)
        yv = theta * yv + (1.0 - theta) * Bs
        sy = float(step @ yv)
    B = B + np.outer(yv, yv) / sy - np.outer(Bs, Bs) / sBs
    if not np.all(np.isfinite(B)) or float(np.max(np.diag(B))) > 1e12:
        return np.eye(B.shape[0])
    return B


def _step(B: _Hessian, s: _State, lo: NDArray, hi: NDArray) -> tuple[NDArray, float, NDArray, NDArray, bool]:
    """The QP step (d, delta, equality and inequality multipliers, convex) at ``s``."""
    nz = s.z.size
    viol_i = s.ci < 0.0
    small = B.idx.size == nz  # a dense matrix: delta's weight joins it as one more index
    H = _Hessian(np.concatenate([B.D, [_DELTA_WEIGHT]]), np.arange(nz + 1) if small else B.idx,
                 np.block([[B.Hb, np.zeros((nz, 1))], [np.zeros((1, nz)), _DELTA_WEIGHT]]) if small else B.Hb)
    q = np.concatenate([s.g, [0.0]])
    # A d + (1 - delta) c = 0 and A_i d + c_i - delta c_i [violated rows] >= 0
    E = np.concatenate([s.Je, -s.ce[:, None]], axis=1)
    G = np.concatenate([s.Ji, -np.where(viol_i, s.ci, 0.0)[:, None]], axis=1)
    ylo = np.concatenate([lo - s.z, [0.0]])
    yhi = np.concatenate([hi - s.z, [1.0]])
    y0 = np.zeros(nz + 1)
    y0[nz] = 1.0
    y, lam_e, lam_i, convex = _qp(H, q, E, -s.ce, G, -s.ci, ylo, yhi, y0, max_iter=5 * (nz + G.shape[0]) + 50)
    return y[:nz], float(y[nz]), lam_e, lam_i, convex


def _line_search(point: _Point, nlp: Any, s: _State, d: NDArray, slope: float, phi0: float,
                 we: NDArray, wi: NDArray, fun: Callable, grad: Callable,
                 lo: NDArray, hi: NDArray) -> _State | None:
    """Backtracking (Armijo, 1e-4) on the L1 merit; a second-order correction when the full
    step is rejected: the minimum-norm step in the free variables back onto the linearised
    equalities and violated inequalities at the trial point (a full step along a curved
    constraint raises |ceq| at second order and the merit would reject it)."""
    tol = 1e-15 * max(1.0, abs(phi0))  # merit round-off: a step that keeps it to the last bits
    alpha = 1.0
    for k in range(20):
        zt = np.clip(s.z + alpha * d, lo, hi)
        try:
            t = _State(point, nlp, zt, fun, grad, False)
            phi = t.merit(we, wi)
        except _NonFinite:
            t, phi = None, np.inf
        if phi <= phi0 + 1e-4 * alpha * min(slope, 0.0) + tol:
            return t
        if k == 0 and t is not None:
            soc = _second_order(point, nlp, s, t, fun, grad, lo, hi)
            if soc is not None and soc.merit(we, wi) <= phi0 + 1e-4 * min(slope, 0.0) + tol:
                return soc
        # a quadratic interpolation of the merit, safeguarded to [0.1, 0.5] of the step
        if np.isfinite(phi) and slope < 0.0:
            a = -slope * alpha**2 / (2.0 * (phi - phi0 - slope * alpha))
            alpha = float(np.clip(a, 0.1 * alpha, 0.5 * alpha))
        else:
            alpha *= 0.25
        if alpha * float(np.max(np.abs(d), initial=0.0)) <= 1e-15 * max(1.0, float(np.max(np.abs(s.z)))):
            break
    return None


def _second_order(point: _Point, nlp: Any, s: _State, t: _State, fun: Callable, grad: Callable,
                  lo: NDArray, hi: NDArray) -> _State | None:
    free = (t.z > lo) & (t.z < hi)
    rows = [s.Je]
    c = [t.ce]
    act = t.ci < 0.0
    if act.any():
        rows.append(s.Ji[act])
        c.append(t.ci[act])
    A = np.concatenate(rows)
    if A.shape[0] == 0 or not free.any():
        return None
    dc = np.linalg.lstsq(A[:, free], -np.concatenate(c), rcond=None)[0]
    zc = t.z.copy()
    zc[free] += dc
    zc = np.clip(zc, lo, hi)
    try:
        return _State(point, nlp, zc, fun, grad, False)
    except _NonFinite:
        return None
