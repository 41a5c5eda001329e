"""A small dense SQP for ``min f(z) s.t. ceq(z) = 0, cin(z) >= 0, lo <= z <= hi`` (numpy only).

Each iteration solves a convex QP in the step ``d`` (:func:`~dlqg_cli.optimize.qp._qp`) built from
the exact constraint Jacobians of the transcription, then backtracks on the L1 exact-penalty merit
(:func:`_line_search`). The QP is always feasible: as in Kraft's SLSQP the linearised constraints
are relaxed by ``(1 - delta)``, ``delta`` in [0, 1] penalised, so an inconsistent linearisation
gives a step that reduces the violation instead.

Two Hessians of the Lagrangian: :func:`_sqp` updates a damped BFGS matrix and finds the active set
from a guess (the coarse grid, the switch times: a few unknowns); :func:`_newton` takes forward
differences of the exact Jacobians in the variables off their bounds (Newton's method on the KKT
conditions) and finishes a solve to round-off on all N m inputs. :mod:`.kkt` certifies the result.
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
    """The values (with ``jac``, derivatives) at one point and the violations ``ve = |ceq|``, ``vi = max(-cin, 0)``."""

    def __init__(self, point: _Point, nlp: Any, z: NDArray, fun: Callable, grad: Callable, jac: bool):
        self.point, self.nlp, self.z, self.fun, self.grad = point, nlp, z, fun, grad
        ev = point.at(z, jac)
        self.f = float(fun(z, ev))
        self.ce = np.asarray(nlp.ceq(ev), float)
        self.ci = np.asarray(nlp.cin(ev, z), float) if nlp.brows else np.zeros(0)
        if not (np.isfinite(self.f) and np.all(np.isfinite(self.ce)) and np.all(np.isfinite(self.ci))):
            raise _NonFinite()
        self.ve, self.vi = np.abs(self.ce), np.maximum(-self.ci, 0.0)
        if jac:
            self.g = np.asarray(grad(z, ev), float)
            self.Je = nlp.jeq(ev, z)
            self.Ji = nlp.jin(ev, z) if nlp.brows else np.zeros((0, z.size))

    def at(self, z: NDArray, jac: bool) -> _State:
        """The state of the same problem at ``z``."""
        return _State(self.point, self.nlp, z, self.fun, self.grad, jac)

    def cmax(self) -> float:
        return float(max(np.max(self.ve, initial=0.0), np.max(self.vi, initial=0.0)))

    def merit(self, we: NDArray, wi: NDArray) -> float:
        return self.f + float(we @ self.ve) + float(wi @ self.vi)


def _sqp(point: _Point, nlp: Any, z0: NDArray, fun: Callable, grad: Callable, *, maxiter: int,
         ftol: float, emit: Callable, tag: dict) -> tuple[NDArray, int, int, str]:
    """SQP from ``z0``; returns (z, status, iterations, message).

    Status 0: the predicted decrease ``|g'd|`` below ``ftol`` (relative) at a point satisfying the
    constraints to ``ftol``; ``_STALLED``: feasible, the objective unchanged at round-off over four
    iterations; 8: the line search found no decrease (at round-off); 4: the linearised constraints
    stayed inconsistent (a local least violation); 9: the iteration limit. A start whose trajectory
    overflows raises ``_NonFinite``; overflowing trial points are backtracked from."""
    lo, hi = np.asarray(nlp.lo, float), np.asarray(nlp.hi, float)
    nz = lo.size
    s = _State(point, nlp, np.clip(np.asarray(z0, float), lo, hi), fun, grad, True)
    B = np.eye(nz)
    we, wi = np.zeros(s.ce.size), np.zeros(s.ci.size)
    history: list[float] = []
    for it in range(1, int(maxiter) + 1):
        d, delta, lam_e, lam_i, _ = _step(_Hessian(np.zeros(nz), np.arange(nz), B), s, lo, hi)
        viol, gd = float(s.ve.sum() + s.vi.sum()), float(s.g @ d)
        if viol <= ftol and abs(gd) <= ftol * max(1.0, abs(s.f)):
            return s.z, 0, it - 1, "optimal: predicted decrease and violation below optimality_tol"
        # no step and the relaxation at its bound: the QP found no way to reduce the violation
        if delta >= 1.0 - 1e-8 and np.max(np.abs(d), initial=0.0) <= 1e-12 and viol > ftol:
            return s.z, 4, it - 1, "the linearised constraints are inconsistent (a local least violation)"
        # Powell's weights: at least the multipliers, decreasing only slowly
        we = np.maximum(np.abs(lam_e), 0.5 * (we + np.abs(lam_e)))
        wi = np.maximum(np.abs(lam_i), 0.5 * (wi + np.abs(lam_i)))
        penalty = (1.0 - delta) * float(we @ s.ve + wi @ s.vi)
        if gd - penalty >= 0.0 and viol > 0.0:  # weights too small for this step to descend
            scale = (gd + 1e-12) / max(penalty, 1e-300)
            we, wi = we * 2 * scale + 1e-12, wi * 2 * scale + 1e-12
        new = _line_search(s, d, delta, we, wi, lo, hi)
        if new is None:  # 8 near feasibility (Newton's step takes over), 9 far from it
            return s.z, 8 if viol <= 1e-8 else 9, it, "the line search found no decrease of the merit"
        yv = (new.g - new.Je.T @ lam_e - new.Ji.T @ lam_i) - (s.g - s.Je.T @ lam_e - s.Ji.T @ lam_i)
        B = _bfgs(B, new.z - s.z, yv, s.z)
        s = new
        sc = nlp.ctx.x_scale if s.ce.size == nlp.ctx.x_scale.size else 1.0  # back to state units
        vmax = max(float(np.max(s.ve * sc, initial=0.0)), float(np.max(s.vi, initial=0.0)))
        emit({**tag, "iteration": it, "t_f": nlp.t_f(s.z), "objective": s.f, "violation": vmax})
        history.append(s.f)
        if (len(history) > 4 and vmax <= 1e-12 * max(1.0, np.max(nlp.ctx.x_scale))
                and abs(history[-1] - history[-4]) <= 1e-14 * max(1.0, abs(s.f))):
            return s.z, _STALLED, it, "stopped: feasible and the objective stalled at round-off"
    return s.z, 9, int(maxiter), "iteration limit reached"


def _newton(point: _Point, nlp: Any, z: NDArray, fun: Callable, grad: Callable) -> tuple[NDArray, bool, int]:
    """The SQP with the exact Hessian (:func:`_hessian`) from near the optimum to round-off in at most 12
    steps; returns (z, converged, steps), converged when a step and the constraints are at round-off with
    the Hessian positive definite on every working set's null space (a minimum, not a saddle)."""
    lo, hi = np.asarray(nlp.lo, float), np.asarray(nlp.hi, float)
    z = np.where(hi - z <= 1e-9, hi, np.where(z - lo <= 1e-9, lo, z))
    s = _State(point, nlp, z, fun, grad, True)
    lam_e, lam_i = _multipliers(s, lo, hi)
    for it in range(12):
        H = _hessian(s, lam_e, lam_i, lo, hi)
        if H is None:  # a perturbed trajectory overflowed: no Newton step here
            return s.z, False, it
        d, delta, lam_e, lam_i, convex = _step(H, s, lo, hi)
        if not convex:
            return s.z, False, it
        # round-off: steps of 1e-11 of the O(1) scaled unknowns move t_f below the 1e-10 the
        # results are reproduced to, and 1e-12 is the scaled terminal residual's floor
        small = float(np.max(np.abs(d), initial=0.0)) <= 1e-11 * max(1.0, float(np.max(np.abs(s.z))))
        if small and s.cmax() <= 1e-12:  # the last step, at round-off, is still taken
            zt = np.clip(s.z + d, lo, hi)
            try:
                return (zt if s.at(zt, False).cmax() <= 1e-12 else s.z), True, it + 1
            except _NonFinite:
                return s.z, True, it
        # an exact penalty needs weights above |lambda|: twice, and positive when lambda = 0
        rho = 2.0 * float(np.max(np.abs(np.concatenate([lam_e, lam_i])), initial=0.0)) + 1e-8
        new = _line_search(s, d, delta, np.full(s.ve.size, rho), np.full(s.vi.size, rho), lo, hi)
        if new is None:
            return s.z, False, it + 1
        if small and new.cmax() <= 1e-12 and np.array_equal(new.z, np.clip(s.z + d, lo, hi)):
            return new.z, True, it + 1
        s = new
    return s.z, False, 12


def _multipliers(s: _State, lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray]:
    """Least-squares multipliers of the equalities and active state bounds in the variables off their bounds."""
    free, act = (s.z > lo) & (s.z < hi), s.ci <= 1e-10  # scaled state-bound values at round-off: active
    lam = np.linalg.lstsq(np.concatenate([s.Je, s.Ji[act]])[:, free].T, s.g[free], rcond=None)[0]  # empty: zeros
    lam_i = np.zeros(s.ci.size)
    lam_i[act] = lam[s.ce.size:]
    return lam[:s.ce.size], lam_i


def _hessian(s: _State, lam_e: NDArray, lam_i: NDArray, lo: NDArray, hi: NDArray) -> _Hessian | None:
    """The Hessian of the Lagrangian by forward differences of the exact Jacobians in the
    variables off their bounds (one batched evaluation), the identity in the others (their
    curvature matters only once the QP releases one); None when a perturbed trajectory overflowed."""
    z, point, nlp = s.z, s.point, s.nlp
    F = np.flatnonzero((z > lo) & (z < hi))
    eps = 1e-6 * np.maximum(1.0, np.abs(z[F]))
    eps = np.where(z[F] + eps <= hi[F], eps, -eps)
    gL = s.g - s.Je.T @ lam_e - s.Ji.T @ lam_i
    eng, N = nlp.ctx.engine, nlp.N
    batch = max(1, HESSIAN_BATCH_FLOATS // member_floats(eng.n, eng.m, N * eng.s, N * eng.m + 1, point.nodes))
    HF = np.empty((F.size, F.size))  # row j: the Lagrangian gradient's difference quotient along F[j]
    for k in range(0, F.size, batch):  # the perturbed evaluations, a batch at a time
        Fk = F[k:k + batch]
        zs = np.tile(z, (Fk.size, 1))
        zs[np.arange(Fk.size), Fk] += eps[k:k + batch]
        evs = point.evaluate([_Request(*nlp.unpack(zj), jac=True, nodes=point.nodes) for zj in zs])
        for j, zj, evj in zip(range(k, F.size), zs, evs):
            Je, Ji = nlp.jeq(evj, zj), nlp.jin(evj, zj)  # (no state bounds: no rows)
            HF[j] = (((np.asarray(s.grad(zj, evj)) - Je.T @ lam_e - Ji.T @ lam_i) - gL) / eps[j])[F]
    if not np.all(np.isfinite(HF)):
        return None
    return _Hessian(np.ones(z.size), F, 0.5 * (HF.T + HF))


def _bfgs(B: NDArray, step: NDArray, yv: NDArray, z: NDArray) -> NDArray:
    """Powell's damped BFGS update (positive definite by construction). Steps at round-off
    (below 1e-10 of z) carry noise, not curvature, and are skipped; a matrix whose curvature
    ran past 1e12 (a near-kink of the Lagrangian seen through a tiny step) restarts at I."""
    if np.max(np.abs(step)) <= 1e-10 * max(1.0, float(np.max(np.abs(z)))):
        return B
    Bs = B @ step
    sBs, sy = float(step @ Bs), float(step @ yv)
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
    nz, idx, Hb = s.z.size, B.idx, B.Hb
    if idx.size == nz:  # a dense matrix: delta's weight joins it as one more index (D is zero on idx)
        idx, Hb = np.arange(nz + 1), np.block([[Hb, np.zeros((nz, 1))], [np.zeros((1, nz)), _DELTA_WEIGHT]])
    H = _Hessian(np.append(B.D, _DELTA_WEIGHT), idx, Hb)
    # A d + (1 - delta) c = 0 and A_i d + c_i - delta c_i [violated rows] >= 0
    E = np.concatenate([s.Je, -s.ce[:, None]], axis=1)
    G = np.concatenate([s.Ji, -np.where(s.ci < 0.0, s.ci, 0.0)[:, None]], axis=1)
    ylo, yhi = np.append(lo - s.z, 0.0), np.append(hi - s.z, 1.0)  # the step within the bounds, delta in [0, 1]
    y0 = np.append(np.zeros(nz), 1.0)  # no step, fully relaxed: feasible
    y, lam_e, lam_i, convex = _qp(H, np.append(s.g, 0.0), E, -s.ce, G, -s.ci, ylo, yhi, y0,
                                  max_iter=5 * (nz + G.shape[0]) + 50)
    return y[:nz], float(y[nz]), lam_e, lam_i, convex


def _line_search(s: _State, d: NDArray, delta: float, we: NDArray, wi: NDArray, lo: NDArray,
                 hi: NDArray) -> _State | None:
    """Backtracking (Armijo, 1e-4) on the L1 merit along the QP step ``(d, delta)``: the accepted
    state with derivatives, or None. A rejected full step gets a second-order correction, the
    minimum-norm step in the free variables onto the linearised equalities and violated inequalities
    at the trial point (a full step along a curved constraint raises |ceq| at second order)."""
    slope = float(s.g @ d) - (1.0 - delta) * float(we @ s.ve + wi @ s.vi)
    phi0 = s.merit(we, wi)
    tol = 1e-15 * max(1.0, abs(phi0))  # merit round-off: a step that keeps it to the last bits

    def trial(z: NDArray) -> tuple[_State | None, float]:  # the state at z clipped, its merit; (None, inf): overflow
        try:
            t = s.at(np.clip(z, lo, hi), False)
            return t, t.merit(we, wi)
        except _NonFinite:
            return None, np.inf

    alpha = 1.0
    for k in range(20):
        t, phi = trial(s.z + alpha * d)
        if phi <= phi0 + 1e-4 * alpha * min(slope, 0.0) + tol:  # (t is None only if phi0 = inf)
            return None if t is None else s.at(t.z, True)
        if k == 0 and t is not None:  # the second-order correction from the rejected full step
            act = t.ci < 0.0
            A, r = np.concatenate([s.Je, s.Ji[act]]), np.concatenate([t.ce, t.ci[act]])
            soc, phi_c = trial(_correct(t.z, (t.z > lo) & (t.z < hi), A, r))
            if phi_c <= phi0 + 1e-4 * min(slope, 0.0) + tol:
                return s.at(soc.z, True)
        # a quadratic interpolation of the merit, safeguarded to [0.1, 0.5] of the step
        if np.isfinite(phi) and slope < 0.0:
            a = -slope * alpha**2 / (2.0 * (phi - phi0 - slope * alpha))
            alpha = float(np.clip(a, 0.1 * alpha, 0.5 * alpha))
        else:
            alpha *= 0.25
        if alpha * float(np.max(np.abs(d), initial=0.0)) <= 1e-15 * max(1.0, float(np.max(np.abs(s.z)))):
            break
    return None


def _correct(z: NDArray, free: NDArray, A: NDArray, r: NDArray) -> NDArray:
    """``z`` plus the minimum-norm step ``d`` in the ``free`` variables with ``r + A d = 0`` (least squares if
    inconsistent, no step if nothing is free): a Gauss-Newton correction onto linearised constraints."""
    zc = np.array(z, dtype=float)
    zc[free] += np.linalg.lstsq(A[:, free], -r, rcond=None)[0]
    return zc
