"""Solvers at a fixed final time, shared by the fixed-T and the quadratic problems.

:func:`_run_fixed` chains the SQP (:mod:`.sqp`), the active-set Newton step and the KKT
check (inline, one start); :func:`_feasible_at` decides reachability at a
fixed t_f by least violation from several starts.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.typing import NDArray

from .problem import _Candidate
from .kkt import _kkt_residual
from .solve import _FEAS_TOL, _KKT_TOL, _least_violation, _polish
from .sqp import _STALLED, _newton, _sqp
from .trajectory import _Traj
from .transcription import _Context, _FixedNLP, _Point, _terminal_tol


def _run_fixed(ctx: _Context, nlp: _FixedNLP, z0: NDArray, objective: Callable, grad: Callable,
               tag: dict, kind: str) -> _Candidate:
    """SQP, then Newton's KKT step (and one SQP restart if that fails), inline."""
    P = ctx.problem
    point = _Point(ctx.engine.evaluate, _Traj(), nlp.unpack, nodes=ctx.bounded_states)
    cand = _Candidate(kind=kind, N=nlp.N, z=None, nlp=nlp)
    z = np.clip(z0, nlp.lo, nlp.hi)
    for attempt in range(2):
        z, status, nit, msg = _sqp(point, nlp, z, fun=objective, grad=grad, maxiter=P.max_iterations,
                                   ftol=P.optimality_tol, emit=ctx.emit, tag={**tag, "phase": "optimize"},
                                   with_eq=nlp.terminal)
        cand.iterations += nit
        cand.status, cand.message = status, msg
        zn, ok, steps = _newton(point, nlp, z, objective, grad)
        cand.iterations += steps
        if ok:
            z = zn
        elif nlp.terminal:
            z = _polish(point, nlp, zn, free_last=False)
        else:
            z = zn
        ev = point.at(z, True)
        cand.kkt = _kkt_residual(nlp, ev, z, grad(z, ev), with_eq=nlp.terminal)
        if cand.kkt <= _KKT_TOL:
            break
    cand.z = z
    cand.nodes = ev.nodes
    cand.t_f = nlp.T_f
    cand.objective = float(objective(z, ev))
    cand.terminal_error = float(np.max(np.abs(ev.x_end[: ctx.n] - ctx.xf))) if ctx.xf is not None else 0.0
    bviol = float(-np.min(nlp.cin(ev), initial=0.0)) if nlp.brows else 0.0
    cand.bound_violation = bviol
    reached = not nlp.terminal or bool(np.all(np.abs(ev.x_end[: ctx.n] - ctx.xf) <= _terminal_tol(ctx, ev.nodes)))
    cand.feasible = reached and bviol <= 1e-9
    # the SQP's "linearised constraints inconsistent" (4) comes from a degenerate linearisation
    # where the feasible set is one vertex (the least N of a fixed sample time at N T = t_f*):
    # a feasible point certified by the KKT test is the optimum all the same
    cand.converged = cand.feasible and cand.kkt <= _KKT_TOL and cand.status in (0, 4, 8, _STALLED)
    return cand


def _feasible_at(ctx: _Context, N: int, T_f: float, starts: list[NDArray],
                 u_scale: NDArray | None = None) -> tuple[bool, NDArray, float, int]:
    """Is x_final reachable on N intervals of total duration T_f? Least violation from several
    starts. Returns (feasible, best v, least violation (scaled), iterations)."""
    nlp = _FixedNLP(ctx, N, T_f, ctx.umax if u_scale is None else u_scale, terminal=True)
    res = [_least_violation(_Point(ctx.engine.evaluate, _Traj(), nlp.unpack, nodes=ctx.bounded_states),
                            nlp, v0, None) for v0 in starts]
    best = min(res, key=lambda r: r[1])
    its = sum(r[2] for r in res)
    return best[1] <= _FEAS_TOL, best[0], best[1], its
