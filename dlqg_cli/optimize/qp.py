"""The SQP's subproblem: a dense convex QP with bounds, by a primal active-set method.

``min y'Hy/2 + q'y s.t. E y = e, G y >= h, lo <= y <= hi`` from a feasible ``y``. The
bounds are held by fixing variables (a working set of bounds costs nothing), the
equalities and active inequalities by the null space of their rows in the free
variables. ``H`` is a :class:`_Hessian`: a diagonal plus one dense block, so that the
Newton finish on thousands of inputs, whose exact curvature lives in the few inputs
off their bounds, needs O(nz) memory, not O(nz^2).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


class _Hessian:
    """``diag(D)`` with the block ``Hb`` on the indices ``idx`` (D is zero there); a dense
    matrix when ``idx`` is every index."""

    def __init__(self, D: NDArray, idx: NDArray, Hb: NDArray):
        self.D = np.asarray(D, float).copy()
        self.idx = np.asarray(idx, dtype=int)
        self.Hb = Hb
        self.D[self.idx] = 0.0
        self.dense = None
        if self.idx.size == self.D.size:
            self.dense = np.zeros((self.D.size, self.D.size))
            self.dense[np.ix_(self.idx, self.idx)] = Hb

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
    """The QP from the feasible ``y``; returns (y, multipliers of E, multipliers of G (>= 0,
    zero when inactive), convex): convex is False when H was not positive definite on some
    working set's null space (there the step used H shifted to be so)."""
    convex = True
    n = y.size
    y = y.copy()
    at = np.where(y <= lo, -1, np.where(y >= hi, 1, 0))  # -1/+1: fixed on lower/upper bound
    at = _unfix_for_rank(E, at)
    W = [int(i) for i in np.flatnonzero(G @ y - h <= 0.0)] if G.shape[0] else []
    W = _independent(E[:, at == 0], G[:, at == 0], W)
    lam_e, lam_g = np.zeros(E.shape[0]), np.zeros(G.shape[0])
    gs = max(1.0, float(np.max(np.abs(q), initial=0.0)))
    at_min = False  # y minimises the QP on the working set: test the multipliers
    free = _Free(H, E, G, h)
    fac = None
    for _ in range(max_iter):
        F = free.update(at, y)
        AF = np.concatenate([free.EF, free.GF[W]])
        gy = H.dot(y) + q
        p = np.zeros(n)
        if not at_min:
            fac = _Factor(AF, qr=G.shape[0] > n)  # state bounds at every node: many working sets
            p[F], pd = fac.step(free.HF, gy[F])
            convex = convex and pd
            # a step below round-off of y: y is the minimum on this working set
            at_min = np.max(np.abs(p), initial=0.0) <= 1e-14 * max(1.0, float(np.max(np.abs(y), initial=0.0)))
        if at_min:
            A = np.concatenate([E, G[W]])
            lam = fac.multipliers(gy[F])  # (F, W) as when fac was made: a full step changes neither
            r = gy - A.T @ lam
            mu = np.where(at == -1, r, np.where(at == 1, -r, np.inf))  # >= 0 when the bound holds
            nu = lam[E.shape[0]:]
            jb = int(np.argmin(mu))
            jw = int(np.argmin(nu)) if nu.size else -1
            worst_b, worst_w = float(mu[jb]), float(nu[jw]) if nu.size else np.inf
            lam_e = lam[:E.shape[0]]
            lam_g = np.zeros(G.shape[0])
            lam_g[W] = nu
            # multipliers of the wrong sign by less than round-off of the gradient hold
            if min(worst_b, worst_w) >= -1e-12 * gs:
                return y, lam_e, lam_g, convex
            if worst_b <= worst_w:
                at[jb] = 0
            else:
                W.pop(jw)
            at_min = False
            continue
        # ratio test: the first bound or inactive inequality met along p
        alpha, block = 1.0, None
        # (optimize() runs under np.errstate(divide="ignore", invalid="ignore"): pF = 0 gives inf/nan here)
        pF = p[F]
        room = np.where(pF > 0, (hi[F] - y[F]) / pF, np.where(pF < 0, (lo[F] - y[F]) / pF, np.inf))
        if room.size and room.min() < alpha:
            j = int(np.argmin(room))
            alpha, block = max(float(room[j]), 0.0), ("bound", int(F[j]))
        if G.shape[0]:
            slack, Gp = free.slack_and_rate(y, p)
            # rows out of the working set that the step moves toward
            dec = Gp < -1e-14 * max(1.0, float(np.max(np.abs(p))))
            dec[W] = False
            if dec.any():
                rows = np.flatnonzero(dec)
                ratio = np.maximum(-slack[rows] / Gp[rows], 0.0)
                j = int(np.argmin(ratio))
                if ratio[j] < alpha:
                    alpha, block = float(ratio[j]), ("row", int(rows[j]))
        y = y + alpha * p
        at_min = block is None
        if block is not None and block[0] == "bound":
            j = block[1]
            at[j] = 1 if p[j] > 0 else -1
            y[j] = hi[j] if p[j] > 0 else lo[j]
        elif block is not None:
            W.append(block[1])
    return y, lam_e, lam_g, convex


# rows independent to 1e-12 (relative singular values): below it a row is round-off of the others
_RANK_TOL = 1e-12


class _Free:
    """What depends only on the free variables ``F``, kept while no bound is fixed or
    released: the columns of H, E and G in F and the inequality values of the fixed
    variables. A step moves only free variables, so ``G y - h`` is ``G_F y_F`` plus
    a constant: two thin products per iteration instead of one through every column."""

    def __init__(self, H: _Hessian, E: NDArray, G: NDArray, h: NDArray):
        self.H, self.E, self.G, self.h = H, E, G, h
        self.key: bytes | None = None

    def update(self, at: NDArray, y: NDArray) -> NDArray:
        key = at.tobytes()
        if key != self.key:
            self.key = key
            self.F = F = np.flatnonzero(at == 0)
            fixed = np.flatnonzero(at != 0)
            self.HF = self.H.sub(F)
            self.EF = self.E[:, F]
            self.GF = np.ascontiguousarray(self.G[:, F])
            self.c = self.G[:, fixed] @ y[fixed] - self.h
        return self.F

    def slack_and_rate(self, y: NDArray, p: NDArray) -> tuple[NDArray, NDArray]:
        """``G y - h`` and ``G p`` (p is zero off F)."""
        out = self.GF @ np.stack([y[self.F], p[self.F]], axis=1)
        return out[:, 0] + self.c, out[:, 1]


class _Factor:
    """The null space of the working set's rows ``AF`` (k x nf) in the free variables and
    their least-squares multipliers: with ``qr``, from one QR factorisation of ``AF'``
    (about three times cheaper than the SVD) when the rows are independent; else, and
    without ``qr``, from the SVD. The QR serves the QPs with more inequality rows than
    unknowns (state bounds at every integration node: thousands of working sets per
    solve); the others take a few iterations and keep the SVD's iterates, from which
    Newton's finish of the IBM robot at N = 1000 takes 2 steps (9 from the switch times
    that the QR's round-off gives: a start 1e-15 elsewhere)."""

    def __init__(self, AF: NDArray, qr: bool = True):
        self.AF = AF
        k, nf = AF.shape
        self.qr = None
        if k == 0:
            self.Z = np.eye(nf)
            return
        if qr and k <= nf:
            Q, R = np.linalg.qr(AF.T, mode="complete")
            sv = np.linalg.svd(R[:k], compute_uv=False)  # AF's singular values, cheaply
            if sv.min() > _RANK_TOL * max(float(sv.max()), 1e-300):
                self.qr = (Q[:, :k], R[:k])
                self.Z = Q[:, k:]
                return
        _, sv, Vt = np.linalg.svd(AF, full_matrices=True)
        rank = int(np.sum(sv > _RANK_TOL * max(float(sv.max(initial=0.0)), 1e-300)))
        self.Z = Vt[rank:].T

    def step(self, HF: NDArray, gF: NDArray) -> tuple[NDArray, bool]:
        return _null_space_step(HF, gF, self.Z)

    def multipliers(self, gF: NDArray) -> NDArray:
        """``argmin |AF' lam - gF|``."""
        if self.AF.size == 0:
            return np.zeros(self.AF.shape[0])
        if self.qr is not None:
            Q1, R1 = self.qr
            return np.linalg.solve(R1, Q1.T @ gF)
        return np.linalg.lstsq(self.AF.T, gF, rcond=None)[0]


def _null_space_step(HF: NDArray, gF: NDArray, Z: NDArray) -> tuple[NDArray, bool]:
    """The step minimising ``p'HF p/2 + gF'p`` on the null space spanned by ``Z``'s columns
    (exactly zero when it is empty), and whether HF is positive definite there (else it is
    shifted to be)."""
    if Z.shape[1] == 0:
        return np.zeros(gF.size), True
    M = Z.T @ HF @ Z
    try:
        np.linalg.cholesky(M)
        pd = True
    except np.linalg.LinAlgError:
        ev = np.linalg.eigvalsh(M) if np.all(np.isfinite(M)) else np.zeros(1)
        # shifted to a least eigenvalue of 1e-8 of the largest: positive definite, and a
        # step along the direction of negative curvature bounded by the line search
        M = M + (max(-float(ev.min()), 0.0) + 1e-8 * max(1.0, float(np.abs(ev).max()))) * np.eye(M.shape[0])
        pd = False
    try:
        u = np.linalg.solve(M, -(Z.T @ gF))
    except np.linalg.LinAlgError:
        u = np.linalg.lstsq(M, -(Z.T @ gF), rcond=None)[0]
    return Z @ u, pd


def _residual(basis: list[NDArray], v: NDArray) -> NDArray:
    for b in basis:
        v = v - (b @ v) * b
    return v


def _grows(basis: list[NDArray], v: NDArray) -> bool:
    """Add ``v`` to the orthonormal ``basis`` if it is independent of it (to 1e-10, relative)."""
    r = _residual(basis, np.asarray(v, float))
    nr = float(np.linalg.norm(r))
    if nr > 1e-10 * max(float(np.linalg.norm(v)), 1e-300):
        basis.append(r / nr)
        return True
    return False


def _unfix_for_rank(E: NDArray, at: NDArray) -> NDArray:
    """Release fixed variables (the last, the relaxation, first) until the equality rows have
    full rank in the free ones, so that the working set starts linearly independent."""
    at = at.copy()
    if E.shape[0] == 0 or np.linalg.matrix_rank(E[:, at == 0]) >= E.shape[0]:
        return at
    basis: list[NDArray] = []
    for col in E[:, at == 0].T:
        _grows(basis, col)
    for j in np.flatnonzero(at != 0)[::-1]:
        if len(basis) >= E.shape[0]:
            break
        if _grows(basis, E[:, j]):
            at[j] = 0
    return at


def _independent(EF: NDArray, GF: NDArray, W: list[int]) -> list[int]:
    """The rows of ``W`` that, added in order to ``EF``'s, each raise the rank."""
    if not W:
        return W
    basis: list[NDArray] = []
    for row in EF:
        _grows(basis, row)
    return [i for i in W if _grows(basis, GF[i])]
