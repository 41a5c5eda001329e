"""A small dense SQP for ``min f(z) s.t. ceq(z) = 0, cin(z) >= 0, lo <= z <= hi`` (numpy only).

Each iteration solves a convex QP in the step ``d`` built from the exact constraint
Jacobians of the transcription and a damped-BFGS Hessian of the Lagrangian
(:func:`_qp`, a primal active-set method that keeps the variable bounds as fixed
variables), then backtracks on the L1 exact-penalty merit with Powell's
constraint weights, trying a second-order correction when the full step is
rejected. The QP is always feasible: as in Kraft's SLSQP the linearised
constraints are relaxed by ``(1 - delta)`` with ``delta`` in [0, 1] penalised,
so inconsistent linearisations give a step that reduces the violation instead.

The problems it serves have few unknowns (a coarse grid, switch times) and are
solved to the active set and a few digits; Newton's step on the KKT conditions
(:mod:`.newton`) finishes them to round-off and :mod:`.kkt` certifies them.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from .transcription import _NonFinite, _Point


_STALLED = 100  # our status: feasible, the objective stalled at round-off


# Weight of delta^2 / 2 in the QP (the unknowns and the constraints are scaled to order
# one): large enough that a consistent linearisation is followed (delta ~ 1e-8 of the
# multiplier terms), small enough to keep the reduced Hessian well conditioned.
_DELTA_WEIGHT = 1e8


def _qp(H: NDArray, q: NDArray, E: NDArray, e: NDArray, G: NDArray, h: NDArray,
        lo: NDArray, hi: NDArray, y: NDArray, max_iter: int) -> tuple[NDArray, NDArray, NDArray]:
    """``min y'Hy/2 + q'y s.t. E y = e, G y >= h, lo <= y <= hi`` from the feasible ``y``
    (H positive definite): primal active set, the bounds held by fixing variables.

    Returns (y, multipliers of E, multipliers of G (>= 0, zero when inactive))."""
    n = y.size
    y = y.copy()
    at = np.where(y <= lo, -1, np.where(y >= hi, 1, 0))  # -1/+1: fixed on lower/upper bound
    at = _unfix_for_rank(E, at)
    W: list[int] = [int(i) for i in np.flatnonzero(G @ y - h <= 0.0)] if G.shape[0] else []
    W = _independent(E[:, at == 0], G[:, at == 0], W)
    lam_e, lam_g = np.zeros(E.shape[0]), np.zeros(G.shape[0])
    gs = max(1.0, float(np.max(np.abs(q), initial=0.0)))
    at_min = False  # y minimises the QP on the working set: test the multipliers
    for _ in range(max_iter):
        F = np.flatnonzero(at == 0)
        A = np.concatenate([E, G[W]])
        AF = A[:, F]
        gy = H @ y + q
        p = np.zeros(n)
        if not at_min:
            p[F] = _null_space_step(H[np.ix_(F, F)], gy[F], AF)
            at_min = np.max(np.abs(p), initial=0.0) <= 1e-14 * max(1.0, float(np.max(np.abs(y), initial=0.0)))
        if at_min:
            lam = np.linalg.lstsq(AF.T, gy[F], rcond=None)[0] if AF.size else np.zeros(A.shape[0])
            r = gy - A.T @ lam
            mu = np.where(at == -1, r, np.where(at == 1, -r, np.inf))  # >= 0 when the bound holds
            nu = lam[E.shape[0]:]
            jb = int(np.argmin(mu))
            jw = int(np.argmin(nu)) if nu.size else -1
            worst_b = float(mu[jb])
            worst_w = float(nu[jw]) if nu.size else np.inf
            lam_e = lam[:E.shape[0]]
            lam_g = np.zeros(G.shape[0])
            lam_g[W] = nu
            if min(worst_b, worst_w) >= -1e-12 * gs:
                return y, lam_e, lam_g
            if worst_b <= worst_w:
                at[jb] = 0
            else:
                W.pop(jw)
            at_min = False
            continue
        # ratio test: the first bound or inactive inequality met along p
        alpha, block = 1.0, None
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(p[F] > 0, (hi[F] - y[F]) / p[F], np.where(p[F] < 0, (lo[F] - y[F]) / p[F], np.inf))
        if room.size and room.min() < alpha:
            j = int(np.argmin(room))
            alpha, block = max(float(room[j]), 0.0), ("bound", int(F[j]))
        if G.shape[0]:
            out = np.setdiff1d(np.arange(G.shape[0]), W)
            Gp = G[out] @ p
            dec = Gp < -1e-14 * max(1.0, float(np.max(np.abs(p))))
            if dec.any():
                ratio = np.maximum((h[out][dec] - G[out][dec] @ y) / Gp[dec], 0.0)
                j = int(np.argmin(ratio))
                if ratio[j] < alpha:
                    alpha, block = float(ratio[j]), ("row", int(out[dec][j]))
        y = y + alpha * p
        at_min = block is None
        if block is not None and block[0] == "bound":
            j = block[1]
            at[j] = 1 if p[j] > 0 else -1
            y[j] = hi[j] if p[j] > 0 else lo[j]
        elif block is not None:
            W.append(block[1])
    return y, lam_e, lam_g


def _null_space_step(HF: NDArray, gF: NDArray, AF: NDArray) -> NDArray:
    """The step minimising ``p'HF p/2 + gF'p`` on ``AF p = 0`` (exactly zero when AF's rows fix p)."""
    if AF.shape[0] == 0:
        return _solve(HF, -gF)
    _, sv, Vt = np.linalg.svd(AF, full_matrices=True)
    rank = int(np.sum(sv > 1e-12 * max(float(sv.max(initial=0.0)), 1e-300)))
    Z = Vt[rank:].T
    if Z.shape[1] == 0:
        return np.zeros(gF.size)
    return Z @ _solve(Z.T @ HF @ Z, -(Z.T @ gF))


def _solve(M: NDArray, b: NDArray) -> NDArray:
    """``M x = b``, by least squares when M is singular to working precision."""
    try:
        return np.linalg.solve(M, b)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(M, b, rcond=None)[0]


def _unfix_for_rank(E: NDArray, at: NDArray) -> NDArray:
    """Release fixed variables (the last, delta, first) until the equality rows have full rank
    in the free ones, so that the working set starts linearly independent."""
    at = at.copy()
    if E.shape[0] == 0:
        return at
    basis = _orthonormal(E[:, at == 0].T)
    for j in np.flatnonzero(at != 0)[::-1]:
        if len(basis) >= E.shape[0]:
            break
        r = E[:, j] - sum(((b @ E[:, j]) * b for b in basis), np.zeros(E.shape[0]))
        if np.linalg.norm(r) > 1e-10 * max(np.linalg.norm(E[:, j]), 1e-300):
            basis.append(r / np.linalg.norm(r))
            at[j] = 0
    return at


def _orthonormal(vectors: NDArray) -> list[NDArray]:
    basis: list[NDArray] = []
    for v in vectors:
        r = v - sum(((b @ v) * b for b in basis), np.zeros(v.size))
        if np.linalg.norm(r) > 1e-10 * max(np.linalg.norm(v), 1e-300):
            basis.append(r / np.linalg.norm(r))
    return basis


def _independent(EF: NDArray, GF: NDArray, W: list[int]) -> list[int]:
    """The rows of ``W`` that, added in order to ``EF``'s, each raise the rank."""
    basis = _orthonormal(EF)
    keep = []
    for i in W:
        r = GF[i] - sum(((b @ GF[i]) * b for b in basis), np.zeros(GF.shape[1]))
        if np.linalg.norm(r) > 1e-10 * max(np.linalg.norm(GF[i]), 1e-300):
            basis.append(r / np.linalg.norm(r))
            keep.append(i)
    return keep


class _State:
    """The problem's values (and, with ``jac``, derivatives) at one point."""

    def __init__(self, point: _Point, nlp: Any, z: NDArray, fun: Callable, grad: Callable,
                 with_eq: bool, jac: bool):
        ev = point.at(z, jac)
        self.z = z
        self.f = float(fun(z, ev))
        self.ce = np.asarray(nlp.ceq(ev), float) if with_eq else np.zeros(0)
        self.ci = np.asarray(nlp.cin(ev, z), float) if nlp.brows else np.zeros(0)
        if not (np.isfinite(self.f) and np.all(np.isfinite(self.ce)) and np.all(np.isfinite(self.ci))):
            raise _NonFinite()
        if jac:
            self.g = np.asarray(grad(z, ev), float)
            self.Je = nlp.jeq(ev, z) if with_eq else np.zeros((0, z.size))
            self.Ji = nlp.jin(ev, z) if nlp.brows else np.zeros((0, z.size))

    def viol(self) -> tuple[NDArray, NDArray]:
        return np.abs(self.ce), np.maximum(-self.ci, 0.0)

    def merit(self, we: NDArray, wi: NDArray) -> float:
        ve, vi = self.viol()
        return self.f + float(we @ ve) + float(wi @ vi)


def _sqp(point: _Point, nlp: Any, z0: NDArray, fun: Callable, grad: Callable, *, maxiter: int,
         ftol: float, emit: Callable, tag: dict, with_eq: bool = True) -> tuple[NDArray, int, int, str]:
    """SQP from ``z0``; returns (z, status, iterations, message).

    Status 0: the predicted decrease ``|g'd|`` is below ``ftol`` (relative) at a point that
    satisfies the constraints to ``ftol``; ``_STALLED``: feasible and the objective unchanged
    at round-off over four iterations; 8: the line search found no decrease (at round-off);
    4: the linearised constraints stayed inconsistent (a local least violation); 9: the
    iteration limit. A start whose trajectory overflows raises ``_NonFinite``; trial points
    that overflow are backtracked from."""
    lo, hi = np.asarray(nlp.lo, float), np.asarray(nlp.hi, float)
    nz = lo.size
    s = _State(point, nlp, np.clip(np.asarray(z0, float), lo, hi), fun, grad, with_eq, True)
    B = np.eye(nz)
    we, wi = np.zeros(s.ce.size), np.zeros(s.ci.size)
    history: list[float] = []
    x_scale = np.max(nlp.ctx.x_scale)
    for it in range(1, int(maxiter) + 1):
        d, delta, lam_e, lam_i = _step(B, s, lo, hi)
        ve, vi = s.viol()
        viol = float(ve.sum() + vi.sum())
        gd = float(s.g @ d)
        if viol <= ftol and abs(gd) <= ftol * max(1.0, abs(s.f)):
            return s.z, 0, it - 1, "optimal: predicted decrease and violation below optimality_tol"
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
        new = _line_search(point, nlp, s, d, slope, phi0, we, wi, fun, grad, with_eq, lo, hi)
        if new is None:
            status = 8 if viol <= 1e-8 * max(1.0, x_scale) else 9
            return s.z, status, it, "the line search found no decrease of the merit"
        new = _State(point, nlp, new.z, fun, grad, with_eq, True)
        # damped BFGS update of the Lagrangian's Hessian (Powell): stays positive definite
        step = new.z - s.z
        yv = (new.g - new.Je.T @ lam_e - new.Ji.T @ lam_i) - (s.g - s.Je.T @ lam_e - s.Ji.T @ lam_i)
        B = _bfgs(B, step, yv, s.z)
        s = new
        ve, vi = s.viol()
        vmax = float(np.max(np.abs(s.ce) * _row_scale(nlp, s.ce.size), initial=0.0))
        vmax = max(vmax, float(np.max(vi, initial=0.0)))
        emit({**tag, "iteration": it, "t_f": nlp.t_f(s.z), "objective": s.f, "violation": vmax})
        history.append(s.f)
        if (len(history) > 4 and vmax <= 1e-12 * max(1.0, x_scale)
                and abs(history[-1] - history[-4]) <= 1e-14 * max(1.0, abs(s.f))):
            return s.z, _STALLED, it, "stopped: feasible and the objective stalled at round-off"
    return s.z, 9, int(maxiter), "iteration limit reached"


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


def _row_scale(nlp: Any, size: int) -> NDArray:
    """The scale that turns the scaled terminal residual back into state units."""
    sc = np.asarray(nlp.ctx.x_scale, float)
    return sc if sc.size == size else np.ones(size)


def _step(B: NDArray, s: _State, lo: NDArray, hi: NDArray) -> tuple[NDArray, float, NDArray, NDArray]:
    """The QP step (d, delta, equality and inequality multipliers) at ``s``."""
    nz = s.z.size
    viol_i = s.ci < 0.0
    H = np.zeros((nz + 1, nz + 1))
    H[:nz, :nz] = B
    H[nz, nz] = _DELTA_WEIGHT
    q = np.concatenate([s.g, [0.0]])
    # A d + (1 - delta) c = 0 and A_i d + c_i - delta c_i [violated rows] >= 0
    E = np.concatenate([s.Je, -s.ce[:, None]], axis=1)
    G = np.concatenate([s.Ji, -np.where(viol_i, s.ci, 0.0)[:, None]], axis=1)
    ylo = np.concatenate([lo - s.z, [0.0]])
    yhi = np.concatenate([hi - s.z, [1.0]])
    y0 = np.zeros(nz + 1)
    y0[nz] = 1.0
    y, lam_e, lam_i = _qp(H, q, E, -s.ce, G, -s.ci, ylo, yhi, y0, max_iter=5 * (nz + G.shape[0]) + 50)
    return y[:nz], float(y[nz]), lam_e, lam_i


def _line_search(point: _Point, nlp: Any, s: _State, d: NDArray, slope: float, phi0: float,
                 we: NDArray, wi: NDArray, fun: Callable, grad: Callable, with_eq: bool,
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
            t = _State(point, nlp, zt, fun, grad, with_eq, False)
            phi = t.merit(we, wi)
        except _NonFinite:
            t, phi = None, np.inf
        if phi <= phi0 + 1e-4 * alpha * min(slope, 0.0) + tol:
            return t
        if k == 0 and t is not None:
            soc = _second_order(point, nlp, s, t, fun, grad, with_eq, lo, hi)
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
                  with_eq: bool, lo: NDArray, hi: NDArray) -> _State | None:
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
        return _State(point, nlp, zc, fun, grad, with_eq, False)
    except _NonFinite:
        return None
