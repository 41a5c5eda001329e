"""Gradients by one adjoint (reverse) sweep through the RK4 map, and the L-BFGS-B solver using them.

The SQP and Newton's step need the dense Jacobian of ``x_L`` (with state bounds, of every node) in
the N m inputs; an objective of the final state alone (the quadratic cost, its running cost an extra
state) needs only ``d phi(x_L) / dU = sum_l Bu_l' lambda_{l+1}``, ``lambda_l = A_l' lambda_{l+1}``,
``lambda_L = d phi / dx_L``, from the engine's exact step Jacobians ``A_l``, ``Bu_l``: O(N s n^2)
memory and work. :func:`_lbfgs_fixed` minimises it under the input bounds, certified by the
projected gradient.
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Callable

import numpy as np
from numpy.typing import NDArray

from .engine import _Engine, _Eval, _Request
from .kkt import _projected_gradient_residual
from .problem import _Candidate
from .solve import _KKT_TOL
from .transcription import _NLP, _Context


def _input_gradient(engine: _Engine, ev: _Eval, lam: NDArray) -> NDArray:
    """Gradient (N, m) of ``lam' x_L`` w.r.t. ``ev.U``; ``lam`` (n,): d phi / d x_L; ``ev`` from
    ``engine``, without sensitivities."""
    N, m = ev.U.shape
    Us = np.repeat(ev.U, engine.s, axis=0)[None]
    A, Bu, _ = engine._step_maps(ev.stages[:, None], ev.ks[:, None], Us, np.array([ev.h]))
    lam_next = np.empty((N * engine.s, engine.n))  # lambda_{l+1} for l = 0 .. N s - 1
    lam_next[-1] = lam
    for l in reversed(range(1, N * engine.s)):
        lam_next[l - 1] = A[0, l].T @ lam_next[l]
    g = np.einsum("lij,li->lj", Bu[0], lam_next)  # Bu_l' lambda_{l+1}
    return g.reshape(N, engine.s, m).sum(axis=1)


_ACTIVE_TOL = 1e-9  # a variable within this of a bound is on it (the certificate's and the polish's)

# L-BFGS-B reruns from the polished point while the certificate fails: its stall test can stop
# before the active bounds settle (a bound active on part of the horizon: KKT 8e-6 after one run)
_RESTARTS = 3


def _lbfgs_fixed(ctx: _Context, nlp: _NLP, z: NDArray,
                 terminal: Callable[[NDArray], tuple[float, NDArray]], *, kind: str) -> _Candidate:
    """Minimise ``phi(x_L)`` over the scaled inputs z of ``nlp`` (no terminal constraint) from ``z`` (N m,)
    in the bounds, with adjoint gradients, the one start of ``kind``; ``terminal``: ``x_L -> (phi, d phi / d x_L)``."""
    from scipy.optimize import minimize  # the optimiser's one scipy import on this path

    last: dict = {"key": None}  # the last point evaluated (one at a time: memory O(N))
    iterations = itertools.count(1)
    start = _Candidate(kind=kind, N=nlp.N, nlp=nlp, t_f=nlp.T_f)  # its progress tag now, its result at the end
    tag = start.tag("optimize")

    def value_and_gradient(z: NDArray) -> tuple[float, NDArray]:
        if last["key"] != (key := z.tobytes()):
            ev = ctx.engine.evaluate([_Request(*nlp.unpack(z))])[0]
            if not np.all(np.isfinite(ev.nodes)):
                phi, g = np.inf, np.zeros_like(z)
            else:
                phi, lam = terminal(ev.x_end)
                g = _input_gradient(ctx.engine, ev, lam).ravel() * nlp.col
            last.update(key=key, phi=phi, g=g, ev=ev)
        return last["phi"], last["g"]

    def callback(zk: NDArray) -> None:
        ctx.emit({**tag, "iteration": next(iterations), "objective": value_and_gradient(zk)[0]})

    # ftol/gtol at round-off: the KKT certificate below, not L-BFGS-B's test, decides convergence
    options = {"maxiter": max(int(ctx.problem.max_iterations), 20 * nlp.nz), "maxfun": 40 * max(nlp.nz, 50),
               "ftol": 1e-16, "gtol": 1e-13, "maxcor": 30}
    its = 0
    for _ in range(_RESTARTS):
        res = minimize(value_and_gradient, z, jac=True, method="L-BFGS-B", bounds=list(zip(nlp.lo, nlp.hi)),
                       callback=callback, options=options)
        # L-BFGS-B stops when f stalls at round-off, gradient ~1e-8, inputs off by 2e-7: Newton-CG
        z, polish_its, kkt = _newton_cg_polish(value_and_gradient, np.asarray(res.x, dtype=float), nlp.lo, nlp.hi)
        its += int(res.nit) + polish_its
        phi = value_and_gradient(z)[0]
        if kkt <= _KKT_TOL:
            break
    ev, feasible = last["ev"], bool(np.isfinite(phi))
    return dataclasses.replace(
        start, z=z, objective=float(phi), iterations=its, message=str(res.message), kkt=kkt, feasible=feasible,
        converged=feasible and kkt <= _KKT_TOL,
        terminal_error=float(np.max(np.abs(ev.x_end[: ctx.n] - ctx.xf))) if ctx.xf is not None else 0.0)


def _newton_cg_polish(fg: Callable[[NDArray], tuple[float, NDArray]], z: NDArray, lo: NDArray, hi: NDArray
                      ) -> tuple[NDArray, int, float]:
    """Up to 6 Newton steps on the variables off their bounds by conjugate gradients, Hessian-vector
    products from adjoint-gradient differences of length 1e-4 (scaled variables are O(1); exact
    for a linear plant, whose gradient is affine). A step is kept only if it lowers the
    projected-gradient residual (f is flat to round-off here). Returns (z, gradient evaluations, residual)."""
    evals = 0
    _, g = fg(z)
    best = _projected_gradient_residual(z, g, lo, hi, _ACTIVE_TOL)
    for _ in range(6):
        free = ~(((hi - z <= _ACTIVE_TOL) & (g < 0)) | ((z - lo <= _ACTIVE_TOL) & (g > 0)))
        if best <= 1e-15 or not free.any():
            break
        # conjugate gradients on H d = -g over the free variables
        d = np.zeros_like(z)
        r = -np.where(free, g, 0.0)
        p, rr = r.copy(), float(r @ r)
        stop = (1e-14 * float(np.sqrt(rr))) ** 2
        for _ in range(200):
            eps = 1e-4 / np.max(np.abs(p))  # p != 0: first r, whose max |r| makes best > 1e-15
            Hp = np.where(free, (fg(z + eps * p)[1] - g) / eps, 0.0)
            evals += 1
            pHp = float(p @ Hp)
            if not pHp > 0:  # not positive definite along p: keep what we have
                break
            alpha = rr / pHp
            d += alpha * p
            r -= alpha * Hp
            rr_new = float(r @ r)
            if rr_new <= stop:
                break
            p, rr = r + (rr_new / rr) * p, rr_new
        znew = np.clip(z + d, lo, hi)
        _, gnew = fg(znew)
        evals += 1
        res = _projected_gradient_residual(znew, gnew, lo, hi, _ACTIVE_TOL)
        if not res < best:
            break
        z, g, best = znew, gnew, res
    return z, evals, best
