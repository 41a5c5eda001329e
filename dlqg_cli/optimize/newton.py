"""The active-set Newton step on the KKT conditions that finishes a solve to round-off.

:func:`_newton_kkt` runs on a ``_Point`` (inside a solver job) after SLSQP
has found the active set: SLSQP's BFGS Hessian leaves the objective creeping,
a few exact-Jacobian Newton steps end it.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from .trajectory import _Eval, _Request, _Traj
from .transcription import _NonFinite, _Point


def _newton_kkt(point: _Point, nlp: Any, z: NDArray, objective: Callable[[NDArray, _Eval], float],
                grad: Callable[[NDArray, _Eval], NDArray], iters: int = 12,
                active_tol: float = 1e-9, ineq_tol: float = 1e-10) -> tuple[NDArray, bool, int]:
    """Primal active-set Newton on the KKT conditions, to round-off.

    Variables in the active set stay on their bound; on the free ones,
    Newton's method on ``grad L = 0, ceq = 0`` (``L = f - lambda' ceq``,
    active state bounds treated as equalities) with the Hessian of L by
    forward differences of the exact Jacobians (one batched evaluation of
    ``|free|`` perturbed points per step), a ratio test that stops a step at
    the first bound it meets (that variable joins the active set), and
    backtracking on the exact-penalty merit ``f + rho |ceq|_1``. Near
    stationarity a bound whose multiplier has the wrong sign is released.
    SLSQP's BFGS Hessian leaves t_f creeping for many iterations once the
    active set is nearly right; a few of these steps finish it.

    A state bound counts as active (an equality) when its scaled value is
    below ``ineq_tol``; the active bounds that are linearly dependent on the
    equalities and on earlier active bounds in the free variables are left
    out (a state riding its bound over many nodes gives many dependent
    rows), so that the Newton system stays regular.

    Returns (z, converged, steps): converged when the step and the
    constraint are at round-off, no bound asks to be released and the
    projected Hessian is positive definite (a minimum, not a saddle)."""
    z = np.array(z, dtype=float)
    lo, hi = nlp.lo, nlp.hi
    at_hi = hi - z <= active_tol
    at_lo = (z - lo <= active_tol) & ~at_hi
    z = np.where(at_hi, hi, np.where(at_lo, lo, z))
    ok = False
    steps = 0
    flat = 0  # consecutive full steps at round-off that are not yet below the step test
    for it in range(iters):
        ev = point.at(z, True)
        c = nlp.ceq(ev)
        J = nlp.jeq(ev, z)
        act = None
        free = ~(at_hi | at_lo)
        F = np.flatnonzero(free)
        nF = F.size
        if nlp.brows:
            cin = nlp.cin(ev, z)
            act = np.flatnonzero(cin <= ineq_tol)
            if act.size:
                Jin = nlp.jin(ev, z)
                act = act[_independent_rows(J[:, F], Jin[act][:, F])]
                c = np.concatenate([c, cin[act]])
                J = np.concatenate([J, Jin[act]])
        g = grad(z, ev)
        if nF == 0 or nF < J.shape[0]:
            break
        JF = J[:, F]
        lam, *_ = np.linalg.lstsq(JF.T, g[F], rcond=None)
        # release the bound whose multiplier has the wrong sign, once nearly stationary
        r = g - J.T @ lam
        gs = max(1.0, float(np.max(np.abs(g))))
        viol_c = float(np.max(np.abs(c), initial=0.0))
        if float(np.max(np.abs(r[F]), initial=0.0)) < 1e-6 * gs and viol_c < 1e-8:
            wrong = np.where(at_hi, r, 0.0) + np.where(at_lo, -r, 0.0)  # > 0: wants to move inside
            j = int(np.argmax(wrong))
            if wrong[j] > 1e-9 * gs:
                at_hi[j] = at_lo[j] = False
                continue
        # forward-difference Hessian of the Lagrangian on the free variables
        eps = 1e-6 * np.maximum(1.0, np.abs(z[F]))
        eps = np.where(z[F] + eps <= hi[F], eps, -eps)
        reqs, zs = [], []
        for jj, j in enumerate(F):
            zj = z.copy()
            zj[j] += eps[jj]
            tr = _Traj()
            tr.ref = ev  # predicted from the unperturbed trajectory
            U, h = nlp.unpack(zj)
            reqs.append(_Request(tr, U, h, jac=True, nodes=point.nodes))
            zs.append(zj)
        evs = point.evaluate(reqs)
        H = np.empty((nF, nF))
        for jj, (zj, evj) in enumerate(zip(zs, evs)):
            Jj = nlp.jeq(evj, zj)
            if act is not None and act.size:
                Jj = np.concatenate([Jj, nlp.jin(evj, zj)[act]])
            dL = (grad(zj, evj) - g) - (Jj - J).T @ lam
            H[:, jj] = dL[F] / eps[jj]
        H = 0.5 * (H + H.T)
        if not np.all(np.isfinite(H)):  # a perturbed trajectory overflowed: no Newton step here
            break
        # a minimum needs H positive definite on the null space of JF
        _, sv, Vt = np.linalg.svd(JF)
        rank = int(np.sum(sv > 1e-12 * max(sv.max(initial=0.0), 1e-300)))
        Z = Vt[rank:].T
        if Z.shape[1] and np.linalg.eigvalsh(Z.T @ H @ Z).min() <= 0:
            break
        mJ = JF.shape[0]
        K = np.block([[H, -JF.T], [JF, np.zeros((mJ, mJ))]])
        rhs = np.concatenate([-g[F], -c])
        sol, *_ = np.linalg.lstsq(K, rhs, rcond=None)
        d = sol[:nF]
        lam_new = sol[nF:]
        steps += 1
        # ratio test: the first bound met along d
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(d > 0, (hi[F] - z[F]) / d, np.where(d < 0, (lo[F] - z[F]) / d, np.inf))
        jb = int(np.argmin(room))
        amax = float(min(1.0, room[jb]))
        # backtracking on the exact-penalty merit f + rho |ceq|_1
        rho = 2.0 * float(np.max(np.abs(lam_new), initial=0.0)) + 1e-8
        f0 = float(objective(z, ev))
        viol0 = c if not nlp.brows else np.concatenate([nlp.ceq(ev), np.minimum(cin, 0.0)])  # as for phi below
        phi0 = f0 + rho * float(np.sum(np.abs(viol0)))
        slope = float(g[F] @ d) - rho * float(np.sum(np.abs(c)))
        alpha = amax
        accepted = False

        def trial(zt: NDArray, evt: _Eval, step: float) -> tuple[NDArray, bool]:
            """The merit's constraint rows at a trial point (every state bound, active or not: a step
            must not jump over one), and whether the merit decreases enough for a step of ``step``."""
            ct = nlp.ceq(evt)
            if nlp.brows:
                ct = np.concatenate([ct, np.minimum(nlp.cin(evt, zt), 0.0)])
            if not np.all(np.isfinite(ct)):
                return ct, False
            phi = float(objective(zt, evt)) + rho * float(np.sum(np.abs(ct)))
            return ct, phi <= phi0 + 1e-4 * step * min(slope, 0.0) + 1e-15 * max(1.0, abs(f0))

        for _ in range(10):
            znew = z.copy()
            znew[F] += alpha * d
            if alpha == amax and amax < 1.0:
                znew[F[jb]] = hi[F[jb]] if d[jb] > 0 else lo[F[jb]]
            znew = np.clip(znew, lo, hi)
            evn = point.at(znew, False)
            cn, accepted = trial(znew, evn, alpha)
            if accepted:
                break
            if alpha == 1.0 and amax == 1.0 and np.all(np.isfinite(cn)):
                # A full step along a curved constraint raises |ceq| at second order and
                # the merit rejects it (Maratos effect: Newton crept at alpha = 1/16 for 12
                # steps, IBM robot N = 170); the second-order correction, a minimum-norm
                # step back onto the linearised constraints at the trial point, restores
                # the full step's fast convergence.
                soc = _second_order_correction(point, nlp, znew, evn, JF, F, act)
                if soc is not None:
                    cc, accepted = trial(*soc, 1.0)
                    if accepted:
                        (znew, evn), cn = soc, cc
                        break
            alpha *= 0.5
        if not accepted:
            # at round-off the merit test cannot pass (many active rows each at 1e-15): a step
            # that small from a point that satisfies the constraints is convergence
            ok = bool(np.max(np.abs(d)) <= 1e-11 * max(1.0, float(np.max(np.abs(z[F]))))
                      and np.max(np.abs(c), initial=0.0) <= 1e-12)
            break
        if alpha == amax and amax < 1.0:
            (at_hi if d[jb] > 0 else at_lo)[F[jb]] = True
        z = znew
        if alpha == 1.0 and np.max(np.abs(d)) <= 1e-11 * max(1.0, float(np.max(np.abs(z[F])))) \
                and np.max(np.abs(cn), initial=0.0) <= 1e-12:
            ok = True
            break
        # Along a direction of nearly zero curvature (projected Hessian eigenvalue 1e-7: IBM robot,
        # N = 800) round-off in the gradient makes steps of 1e-9 that the test above never
        # passes, although the point is stationary to round-off and the steps change neither
        # the objective nor the constraints: twice in a row, that is convergence.
        if (alpha == 1.0 and float(np.max(np.abs(r[F]), initial=0.0)) <= 1e-12 * gs and viol_c <= 1e-12
                and np.max(np.abs(cn), initial=0.0) <= 1e-12
                and abs(float(objective(znew, evn)) - f0) <= 1e-15 * max(1.0, abs(f0))):
            flat += 1
            if flat >= 2:
                ok = True
                break
        else:
            flat = 0
    return z, ok, steps


def _second_order_correction(point: _Point, nlp: Any, z: NDArray, ev: _Eval, JF: NDArray, F: NDArray,
                             act: NDArray | None) -> tuple[NDArray, _Eval] | None:
    """``z`` moved in the free variables ``F`` by the minimum-norm solution of
    ``JF dz = -c(z)`` (the equalities and active state bounds that ``JF`` (k, |F|) holds,
    evaluated at the trial point ``z``); (z, its evaluation), or None when the corrected
    point leaves the variable bounds or overflows."""
    c = nlp.ceq(ev)
    if act is not None and act.size:
        c = np.concatenate([c, nlp.cin(ev, z)[act]])
    dc, *_ = np.linalg.lstsq(JF, -c, rcond=None)
    zc = z.copy()
    zc[F] += dc
    if np.any(zc < nlp.lo) or np.any(zc > nlp.hi):
        return None
    try:
        return zc, point.at(zc, False)
    except _NonFinite:
        return None


def _independent_rows(base: NDArray, rows: NDArray, rtol: float = 1e-9) -> NDArray:
    """Indices of ``rows`` (k, nF) that, added in order to the rows of ``base``,
    each raise the rank (Gram-Schmidt against what was kept; relative tolerance ``rtol``)."""
    basis: list[NDArray] = []

    def residual(r: NDArray) -> NDArray:
        for q in basis:
            r = r - (q @ r) * q
        return r

    for b in base:  # the equalities come first and are always kept
        r = residual(np.asarray(b, dtype=float))
        nr = float(np.linalg.norm(r))
        if nr > rtol * max(float(np.linalg.norm(b)), 1e-300):
            basis.append(r / nr)
    keep = []
    for i, row in enumerate(rows):
        r = residual(np.asarray(row, dtype=float))
        nr = float(np.linalg.norm(r))
        if nr > rtol * max(float(np.linalg.norm(row)), 1e-300):
            basis.append(r / nr)
            keep.append(i)
    return np.array(keep, dtype=int)
