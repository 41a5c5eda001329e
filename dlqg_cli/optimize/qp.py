"""The SQP's subproblem ``min y'Hy/2 + q'y s.t. E y = e, G y >= h, lo <= y <= hi``, convex and
dense, by a primal active-set method from a feasible ``y``.

Bounds are held by fixing variables (free of cost), equalities and active inequalities by
the null space of their rows in the free variables. ``H`` (:class:`_Hessian`) is a diagonal
plus one dense block: Newton's finish on thousands of inputs, curved only in the few off
their bounds, needs O(nz) memory, not O(nz^2).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class _Hessian:
    """``diag(D)`` with the block ``Hb`` on the increasing indices ``idx`` (D zero there), dense (Hb) if idx is all."""

    def __init__(self, D: NDArray, idx: NDArray, Hb: NDArray):
        self.D, self.idx, self.Hb = np.array(D, float), np.asarray(idx, dtype=int), Hb
        self.D[self.idx] = 0.0
        self.dense = np.ascontiguousarray(Hb, dtype=float) if self.idx.size == self.D.size else None

    def dot(self, y: NDArray) -> NDArray:
        if self.dense is not None:
            return self.dense @ y
        out = self.D * y
        out[self.idx] += self.Hb @ y[self.idx]
        return out

    def sub(self, F: NDArray) -> NDArray:
        """The principal submatrix on the indices ``F``."""
        if self.dense is not None:
            return self.dense[np.ix_(F, F)]
        M = np.diag(self.D[F])
        _, a, b = np.intersect1d(F, self.idx, assume_unique=True, return_indices=True)
        M[np.ix_(a, a)] += self.Hb[np.ix_(b, b)]
        return M


def _qp(H: _Hessian, q: NDArray, E: NDArray, e: NDArray, G: NDArray, h: NDArray,
        lo: NDArray, hi: NDArray, y: NDArray, max_iter: int) -> tuple[NDArray, NDArray, NDArray, bool]:
    """Returns (y, multipliers of E, of G (>= 0, zero when inactive), convex); convex is False when
    H was not positive definite on some working set's null space (the step there shifted it)."""
    convex = True
    at = np.where(y <= lo, -1, np.where(y >= hi, 1, 0))  # -1/+1: fixed on lower/upper bound
    W = np.flatnonzero(G @ y - h <= 0.0).tolist()
    lam_e, lam_g = np.zeros(E.shape[0]), np.zeros(G.shape[0])
    gs = max(1.0, float(np.max(np.abs(q), initial=0.0)))
    at_min = False  # y minimises the QP on the working set: test the multipliers
    key = None
    for _ in range(max_iter):
        if at.tobytes() != key:  # a bound fixed or released: the free variables' columns anew
            key = at.tobytes()
            F, fixed = np.flatnonzero(at == 0), np.flatnonzero(at != 0)
            HF, EF, GF = H.sub(F), E[:, F], np.ascontiguousarray(G[:, F])
            c = G[:, fixed] @ y[fixed] - h  # G y - h = GF yF + c: steps move only free variables
        AF = np.concatenate([EF, GF[W]])
        gy = H.dot(y) + q
        p = np.zeros(y.size)
        if not at_min:
            Z, qr = _null_space(AF, G.shape[0] > y.size)
            p[F], pd = _null_space_step(HF, gy[F], Z)
            convex = convex and pd
            # a step below round-off of y: y is the minimum on this working set
            at_min = np.max(np.abs(p), initial=0.0) <= 1e-14 * max(1.0, float(np.max(np.abs(y), initial=0.0)))
        if at_min:  # (F, W) as when Z, qr were made: a full step changes neither
            lam = (np.linalg.solve(qr[1], qr[0].T @ gy[F]) if qr is not None
                   else np.linalg.lstsq(AF.T, gy[F], rcond=None)[0])
            r = gy - np.concatenate([E, G[W]]).T @ lam
            mu = np.where(at == -1, r, np.where(at == 1, -r, np.inf))  # >= 0 when the bound holds
            nu = lam[E.shape[0]:]
            worst_b, worst_w = float(mu.min()), float(np.min(nu, initial=np.inf))
            lam_e, lam_g = lam[:E.shape[0]], np.zeros(G.shape[0])
            lam_g[W] = nu
            # multipliers of the wrong sign by less than round-off of the gradient hold
            if min(worst_b, worst_w) >= -1e-12 * gs:
                return y, lam_e, lam_g, convex
            if worst_b <= worst_w:
                at[np.argmin(mu)] = 0
            else:
                W.pop(int(np.argmin(nu)))
            at_min = False
            continue
        # ratio test: the first bound or inactive inequality met along p (a zero pF or Gp gives
        # inf/nan: optimize() runs under np.errstate(divide="ignore", invalid="ignore"))
        alpha, bound, row = 1.0, None, None
        pF = p[F]
        room = np.where(pF > 0, (hi[F] - y[F]) / pF, np.where(pF < 0, (lo[F] - y[F]) / pF, np.inf))
        if np.min(room, initial=np.inf) < alpha:
            alpha, bound = max(float(room.min()), 0.0), int(F[np.argmin(room)])
        out = GF @ np.stack([y[F], pF], axis=1)
        slack, Gp = out[:, 0] + c, out[:, 1]
        dec = Gp < -1e-14 * max(1.0, float(np.max(np.abs(p))))  # rows the step moves toward
        dec[W] = False
        ratio = np.where(dec, np.maximum(-slack / Gp, 0.0), np.inf)
        if np.min(ratio, initial=np.inf) < alpha:
            alpha, bound, row = float(ratio.min()), None, int(np.argmin(ratio))
        y = y + alpha * p
        at_min = bound is None and row is None
        if bound is not None:
            at[bound], y[bound] = (1, hi[bound]) if p[bound] > 0 else (-1, lo[bound])
        elif row is not None:
            W.append(row)
    return y, lam_e, lam_g, convex


_RANK_TOL = 1e-12  # rows independent to 1e-12 (relative singular values), else round-off of the others


def _null_space(AF: NDArray, qr: bool) -> tuple[NDArray, tuple[NDArray, NDArray] | None]:
    """A basis Z of the null space of ``AF`` (k x nf), and ``(Q1, R1)`` of ``AF' = Q1 R1`` when
    ``qr`` and the rows are independent: a third of the SVD's cost, for the thousands of working
    sets of state bounds. The others keep the SVD's round-off (IBM N = 1000: Newton's 2 steps)."""
    k, nf = AF.shape
    if k == 0:
        return np.eye(nf), None
    if qr and k <= nf:
        Q, R = np.linalg.qr(AF.T, mode="complete")
        sv = np.linalg.svd(R[:k], compute_uv=False)  # AF's singular values, cheaply
        if sv.min() > _RANK_TOL * max(float(sv.max()), 1e-300):
            return Q[:, k:], (Q[:, :k], R[:k])
    _, sv, Vt = np.linalg.svd(AF, full_matrices=True)
    return Vt[int(np.sum(sv > _RANK_TOL * max(float(sv.max(initial=0.0)), 1e-300))):].T, None


def _null_space_step(HF: NDArray, gF: NDArray, Z: NDArray) -> tuple[NDArray, bool]:
    """The step minimising ``p'HF p/2 + gF'p`` in the span of ``Z`` (zero if empty), and whether HF
    is positive definite there (else it is shifted to be)."""
    M = Z.T @ HF @ Z
    try:
        np.linalg.cholesky(M)
        pd = True
    except np.linalg.LinAlgError:
        ev = np.linalg.eigvalsh(M) if np.all(np.isfinite(M)) else np.zeros(1)
        # least eigenvalue 1e-8 of the largest: positive definite; the line search bounds the step
        M = M + (max(-float(ev.min()), 0.0) + 1e-8 * max(1.0, float(np.abs(ev).max()))) * np.eye(M.shape[0])
        pd = False
    return Z @ np.linalg.solve(M, -(Z.T @ gF)), pd  # M positive definite now: solve never finds it singular
