"""The discrete RK4 map, batched over problems and steps, with exact derivatives.

The exact derivatives of the map are :class:`~dlqg_cli.optimize.derivatives._RK4Derivatives`.

*Parallel-in-time evaluation.* Python overhead per model call, not
arithmetic, dominates: a sequential pass is ``4 N s`` calls of ``model.f``.
For a time-invariant model all ``N s`` RK4 steps are taken *at once* from
guessed node states (4 batched calls of ``model.f``) and the continuity
equations ``y_{l+1} = step(y_l)`` are solved by Newton's method, whose
correction ``dy_{l+1} = A_l dy_l + defect_l`` is solved by recursive doubling
(:func:`_affine_scan`). The guess is the previous trajectory advanced by its
exact sensitivities, so near a solution one or two sweeps reach round-off
(relative defect 1e-13); far from feasibility the defect accepted follows
the constraint violation (inexact Newton,
:meth:`~dlqg_cli.optimize.transcription._Point.relax`); a member that does
not converge is retried by a homotopy from its reference or integrated
sequentially. Time-varying models (``f`` that depends on ``t``; probed) are
integrated sequentially.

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
from .trajectory import _Eval, _Request, _Traj, _mv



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


def _affine_scan(A: NDArray, d: NDArray) -> NDArray:
    """Solve ``y_l = A_l y_{l-1} + d_l`` (``y_{-1} = 0``) for all l by recursive doubling.

    A (B,L,n,n), d (B,L,n) -> y (B,L,n) in ceil(log2 L) batched rounds.
    """
    A = A.copy()
    y = d.copy()
    L = y.shape[1]
    off = 1
    while off < L:
        y[:, off:] = y[:, off:] + _mv(A[:, off:], y[:, :-off])
        if 2 * off < L:
            A[:, off:] = A[:, off:] @ A[:, :-off]
        off *= 2
    return y


class _Engine(_RK4Derivatives):
    """Evaluates the RK4 map for many (U, h) at once.

    For a time-invariant model all ``L = N s`` RK4 steps of a member are
    taken at once from guessed node states (4 batched calls of ``model.f``)
    and the continuity equations ``y_{l+1} = step(y_l)`` are solved by
    Newton's method; its correction ``dy_{l+1} = A_l dy_l + defect_l`` is a
    linear recursion solved by recursive doubling (:func:`_affine_scan`).
    A member whose sweeps do not converge is integrated sequentially.

    Parameters
    ----------
    model : Model
    x0 : ndarray, shape (n,)
    substeps : int
    t0 : float
        Initial time.
    """

    max_sweeps = 12
    sweep_tol = 1e-13  # relative continuity defect that ends the Newton sweeps
    homotopy_max = 0.05  # largest first defect for which a failed Newton solve is retried by homotopy

    def __init__(self, model: Any, x0: NDArray, substeps: int, t0: float = 0.0):
        self.model = model
        self.x0 = np.asarray(x0, dtype=float)
        self.s = int(substeps)
        self.t0 = float(t0)
        self.n = int(model.n)
        self.m = int(model.m)
        self.time_invariant = _probe_time_invariance(model)
        #: Per-interval step weights by N (aperiodic instants): interval k of an N-interval member
        #: takes RK4 steps of ``w_k h``; an N not listed is equidistant (every weight 1).
        self.weights: dict[int, NDArray] = {}
        self.stats = {"sweeps": 0, "newton": 0, "sequential": 0, "evaluations": 0,
                      "jacobians": 0, "homotopy": 0}

    # -- RK4 steps ----------------------------------------------------------
    def step_weights(self, L: int) -> tuple[NDArray, NDArray] | None:
        """(w, C) of the L = N s steps: step l is ``w_l h`` long and starts at ``t0 + C_l h``; None if equidistant."""
        w = self.weights.get(L // self.s)
        if w is None:
            return None
        wl = np.repeat(np.asarray(w, dtype=float), self.s)
        return wl, np.concatenate([[0.0], np.cumsum(wl)[:-1]])

    def _steps(self, Y: NDArray, Us: NDArray, h: NDArray):
        """One RK4 step from every node: Y (B,L,n), Us (B,L,m), h (B,)."""
        f = self.model.f
        t = self.t0
        wc = self.step_weights(Us.shape[1])
        H = h[:, None, None] if wc is None else h[:, None, None] * wc[0][None, :, None]
        E, points, slopes = rk4_stages(f, Y, Us, H, t, t, t)
        return E, np.stack(points), np.stack(slopes)

    def _step_time(self, h: float, l: int, wc: tuple[NDArray, NDArray] | None = None) -> float:
        if wc is not None:
            return self.t0 + wc[1][l] * h
        k, j = divmod(l, self.s)
        return self.t0 + k * (self.s * h) + j * h

    def _sequential(self, Us: NDArray, h: NDArray):
        """Step-by-step integration (any model); returns nodes, stages, ks."""
        f = self.model.f
        B, L, _ = Us.shape
        n = self.n
        Y = np.empty((B, L + 1, n))
        st = np.empty((4, B, L, n))
        ks = np.empty((4, B, L, n))
        Y[:, 0] = self.x0
        wc = self.step_weights(L)
        wl = np.ones(L) if wc is None else wc[0]
        if self.time_invariant and B == 1:
            # unbatched arrays: a model call on shape (n,) is cheaper than on (1, n)
            hh = float(h[0])
            x = Y[0, 0]
            t = self.t0
            ys, ss, kk = [], [], []
            for l in range(L):
                x, points, slopes = rk4_stages(f, x, Us[0, l], hh if wc is None else hh * wl[l], t, t, t)
                ss.append(points)
                kk.append(slopes)
                ys.append(x)
            Y[0, 1:] = ys
            st[:, 0] = np.swapaxes(np.asarray(ss), 0, 1)
            ks[:, 0] = np.swapaxes(np.asarray(kk), 0, 1)
        elif self.time_invariant:
            hb = h[:, None]
            x = Y[:, 0]
            t = self.t0
            for l in range(L):
                x, points, slopes = rk4_stages(f, x, Us[:, l], hb if wc is None else hb * wl[l], t, t, t)
                for i in range(4):
                    st[i, :, l], ks[i, :, l] = points[i], slopes[i]
                Y[:, l + 1] = x
        else:
            for b in range(B):
                hh = float(h[b])
                x = Y[b, 0]
                for l in range(L):
                    u = Us[b, l]
                    t = self._step_time(hh, l, wc)
                    hl = hh if wc is None else hh * wl[l]
                    x, points, slopes = rk4_stages(f, x, u, hl, t, t + 0.5 * hl, t + hl)
                    st[:, b, l] = points
                    ks[:, b, l] = slopes
                    Y[b, l + 1] = x
        self.stats["sequential"] += B
        return Y, st, ks

    # -- Jacobians ---------------------------------------------------------
    def _newton(self, Us: NDArray, h: NDArray, Yg: NDArray, tol: NDArray):
        """Newton sweeps on the continuity equations from the guess Yg (B,L+1,n).

        A member whose defect does not at least halve per sweep is given up
        (it is then integrated sequentially). Chord steps (reusing the step
        Jacobians of the reference trajectory) were tried: they save model
        Jacobians but converge linearly, and the less accurate states cost
        SLSQP more iterations than they save (measured on the IBM robot)."""
        Y = np.array(Yg, dtype=float)
        Y[:, 0] = self.x0
        B = Y.shape[0]
        prev = np.full(B, np.inf)
        stalled = np.zeros(B, dtype=int)
        alive = np.ones(B, dtype=bool)
        err0 = None
        for sweep in range(self.max_sweeps):
            E, st, ks = self._steps(Y[:, :-1], Us, h)
            self.stats["sweeps"] += 1
            d = E - Y[:, 1:]
            err = np.max(np.abs(d) / (1.0 + np.abs(E)), axis=(1, 2))
            if err0 is None:
                err0 = err.copy()
            ok = err <= tol
            # give up on a member that blows up or stops contracting for two sweeps
            # (the first sweep always gets its Newton step: it may start from a crude guess)
            stalled = np.where(err < 0.5 * prev, 0, stalled + 1)
            alive &= ~ok & np.isfinite(err) & ((err < 0.5) | (sweep == 0)) & (stalled < 2)
            prev = np.minimum(prev, err)
            if not alive.any() or sweep == self.max_sweeps - 1:
                break
            idx = np.flatnonzero(alive)
            A, _, _ = self._step_maps(st[:, idx], ks[:, idx], Us[idx], h[idx], want_u=False)
            Y[idx, 1:] += _affine_scan(A, d[idx])
            self.stats["newton"] += 1
        nodes = np.concatenate([Y[:, :1], E], axis=1)
        self.last_err0 = err0
        return nodes, st, ks, ok, err

    def _homotopy(self, U: NDArray, h: NDArray, trajs: list[_Traj], tol: NDArray, pieces: int):
        """Reach (U, h) from each member's reference in ``pieces`` Newton solves."""
        refs = [t.ref for t in trajs]
        cur = np.stack([r.nodes for r in refs])
        U0 = np.stack([r.U for r in refs])
        h0 = np.array([r.h for r in refs])
        dU = (U - U0) / pieces
        dh = (h - h0) / pieces
        alive = np.ones(U.shape[0], dtype=bool)
        for j in range(1, pieces + 1):
            a = j / pieces
            Uj = U if j == pieces else U0 + a * (U - U0)
            hj = h if j == pieces else h0 + a * (h - h0)
            guess = cur + np.stack([t.delta(dU[b], float(dh[b]), self.s) for b, t in enumerate(trajs)])
            tj = tol if j == pieces else np.maximum(tol, 1e-8)
            cur, st, ks, ok, err = self._newton(np.repeat(Uj, self.s, axis=1), hj, guess, tj)
            alive &= ok
        return cur, st, ks, alive, err

    def states(self, U: NDArray, h: NDArray, guess: list[NDArray | None], sequential: bool = False,
               tol: NDArray | None = None, trajs: list[_Traj] | None = None):
        """Consistent node states for a batch (U (B,N,m), h (B,)).

        Newton from the guesses; members that fail and have a reference are
        retried by a homotopy from it (2, then 4 pieces); the rest are
        integrated sequentially. Returns nodes (B,L+1,n), stages, ks
        (4,B,L,n), which members were integrated sequentially and the final
        relative defects."""
        B, N, m = U.shape
        L = N * self.s
        Us = np.repeat(U, self.s, axis=1)
        nodes = np.empty((B, L + 1, self.n))
        st = np.empty((4, B, L, self.n))
        ks = np.empty_like(st)
        seq = np.ones(B, dtype=bool)
        err = np.zeros(B)
        if tol is None:
            tol = np.full(B, self.sweep_tol)
        if self.time_invariant and not sequential:
            Yg = np.stack([g if g is not None else np.broadcast_to(self.x0, (L + 1, self.n))
                           for g in guess])
            tol = np.maximum(tol, self.sweep_tol)
            Yn, stn, ksn, ok, errn = self._newton(Us, h, Yg, tol)
            nodes[ok], st[:, ok], ks[:, ok] = Yn[ok], stn[:, ok], ksn[:, ok]
            err[ok] = errn[ok]
            seq = ~ok
            # a guess far off (a long solver step) is not worth a homotopy
            near = np.isfinite(self.last_err0) & (self.last_err0 < self.homotopy_max)
            if trajs is not None:
                for pieces in (2, 4):
                    idx = np.flatnonzero(seq & near & np.array([t.ref is not None
                                                                and t.ref.U.shape == U.shape[1:]
                                                                for t in trajs]))
                    if not idx.size:
                        break
                    Yh, sth, ksh, okh, errh = self._homotopy(U[idx], h[idx], [trajs[i] for i in idx],
                                                             tol[idx], pieces)
                    self.stats["homotopy"] += int(okh.sum())
                    good = idx[okh]
                    nodes[good], st[:, good], ks[:, good] = Yh[okh], sth[:, okh], ksh[:, okh]
                    err[good] = errh[okh]
                    seq[good] = False
        if seq.any():
            idx = np.flatnonzero(seq)
            Ys, sts, kss = self._sequential(Us[idx], h[idx])
            nodes[idx], st[:, idx], ks[:, idx] = Ys, sts, kss
        return nodes, st, ks, seq, err

    # -- the request interface ------------------------------------------------
    def evaluate(self, requests: Sequence[_Request]) -> list[_Eval]:
        """Evaluate requests (any mix of N), batching the members of equal N."""
        out: list[_Eval | None] = [None] * len(requests)
        groups: dict[int, list[int]] = {}
        for i, r in enumerate(requests):
            groups.setdefault(r.U.shape[0], []).append(i)
        # trial points of line searches may overflow; that is detected, not warned about
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for members in groups.values():
                res = self._evaluate_group([requests[i] for i in members])
                for i, e in zip(members, res):
                    out[i] = e
        return out  # type: ignore[return-value]

    def _evaluate_group(self, reqs: list[_Request]) -> list[_Eval]:
        s = self.s
        results: list[_Eval | None] = [None] * len(reqs)
        todo = []
        for i, r in enumerate(reqs):
            cached = r.traj.cached(r.U, r.h, self.sweep_tol if r.tol is None else r.tol)
            if cached is not None and (not r.sequential or cached.sequential):
                results[i] = cached
            else:
                todo.append(i)
        for seqmode in (False, True):
            sel = [i for i in todo if reqs[i].sequential == seqmode]
            if not sel:
                continue
            U = np.stack([reqs[i].U for i in sel])
            h = np.array([reqs[i].h for i in sel], dtype=float)
            guess = [reqs[i].traj.predict(reqs[i].U, reqs[i].h, s) for i in sel]
            tol = np.array([self.sweep_tol if reqs[i].tol is None else reqs[i].tol for i in sel])
            nodes, st, ks, seq, err = self.states(U, h, guess, sequential=seqmode, tol=tol,
                                                  trajs=[reqs[i].traj for i in sel])
            for j, i in enumerate(sel):
                results[i] = _Eval(U=np.array(reqs[i].U, dtype=float), h=float(h[j]), nodes=nodes[j],
                                   stages=st[:, j], ks=ks[:, j], sequential=bool(seq[j]),
                                   tol=float(err[j]))
            self.stats["evaluations"] += len(sel)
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
            S, pre, Sn = self.sensitivities(st, ks, U, h, nodes=want_nodes)
            for j, i in enumerate(sel):
                results[i].S_end = S[j]
                results[i].pre = (pre[0][j], pre[1][j], pre[2][j])
                if want_nodes:
                    results[i].S_nodes = Sn[j]
        for i, r in enumerate(reqs):
            r.traj.store(results[i])
        return results  # type: ignore[return-value]
