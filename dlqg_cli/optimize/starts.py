"""Robust time-optimal search on a fixed number of intervals (multistart and race).

See :func:`_time_fixed_N`: several starts on a coarse grid (bang-bang
guesses, a continuation in t_f, random bang-bang guesses), solved in
lock-step so that their model evaluations are batched
(:class:`~dlqg_cli.optimize.lockstep._Lockstep`), with an iteration budget
shared between them (:class:`_Race`), then each distinct coarse optimum
carried to the requested grid through its switching structure
(:func:`_fine_job`). Every start is recorded in ``OptimizeResult.starts``.
"""

from __future__ import annotations

import math
import threading
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from .problem import _Candidate
from .solve import _ABANDONED, _FEAS_TOL, _KKT_TOL, _STALLED, _kkt_residual, _least_violation, _newton_kkt, _polish, _slsqp
from .switching import _SwitchNLP, _Switching, _refine, _resample_nodes
from .trajectory import _Traj
from .transcription import _Context, _NonFinite, _Point, _TimeNLP, _bound_scale, _state_scale, _time_scale


def _bang_bang(N: int, v_lin: NDArray, m: int, flip: Sequence[int] = (), split: Sequence[float] | None = None) -> NDArray:
    """Accelerate-decelerate guess: each input at its bound with the sign of the
    linear minimum-norm input over the first part, reversed afterwards."""
    vl = v_lin.reshape(N, m)
    v = np.zeros((N, m))
    for i in range(m):
        frac = 0.5 if split is None else split[i]
        kc = frac * N
        first = vl[: max(1, int(round(kc))), i].sum()
        sign = 1.0 if first >= 0 else -1.0
        if i in flip:
            sign = -sign
        k = np.arange(N) + 0.5
        v[:, i] = np.where(k < kc, sign, -sign)
        if N % 2 == 1 and split is None:
            v[N // 2, i] = 0.0
    return v.ravel()


def _finish_time(point: _Point, nlp: _TimeNLP, cand: _Candidate, z: NDArray, ctx: _Context) -> _Candidate:
    """Polish, evaluate and classify the end point of a time-optimal run."""
    point.exact()
    ok = False
    try:
        if cand.status != _ABANDONED:  # an abandoned start is far from its optimum: no finishing
            zn, ok, steps = _newton_kkt(point, nlp, z, _tau_obj, _tau_grad)
            cand.iterations += steps
            z = zn if ok else _polish(point, nlp, zn)
        ev = point.at(z, False)
    except _NonFinite:
        cand.message += "; the trajectory overflowed"
        return cand
    err = float(np.max(np.abs(ev.x_end - ctx.xf)))
    bviol = float(-np.min(nlp.cin(ev) * _bound_scale(nlp), initial=0.0)) if nlp.brows else 0.0
    cand.z = z
    cand.nodes = ev.nodes
    cand.t_f = nlp.t_f(z)
    cand.objective = cand.t_f
    cand.terminal_error = err
    cand.bound_violation = bviol
    tol = ctx.problem.terminal_tol
    cand.feasible = err <= tol and bviol <= max(tol, 1e-9)
    cand.kkt = _kkt_residual(nlp, point.at(z, True), z, _unit(nlp.nz))
    if not ok and cand.kkt > _KKT_TOL and cand.status != _ABANDONED:
        cand.message += "; Newton's KKT step did not converge"
    cand.converged = cand.feasible and cand.status in (0, 8, _STALLED) and cand.kkt <= _KKT_TOL
    if not cand.feasible:
        cand.least_violation = ev.x_end - ctx.xf
    return cand


class _Race:
    """Iteration budget shared by the starts of one lock-step group.

    Once some start has converged after k iterations, the others may run to
    ``max(1.5 k, k + 10)`` iterations; a start still running then is abandoned
    (it is slower than the one that converged and rarely better). Reports
    take effect between lock-step rounds, so the outcome does not depend on
    thread scheduling."""

    def __init__(self) -> None:
        self.first: int | None = None
        self._pending: list[int] = []
        self._lock = threading.Lock()

    def report(self, iterations: int) -> None:
        with self._lock:
            self._pending.append(int(iterations))

    def commit(self) -> None:
        with self._lock:
            if self._pending:
                k = min(self._pending)
                self.first = k if self.first is None else min(self.first, k)
                self._pending.clear()

    def limit(self) -> float:
        if self.first is None:
            return math.inf
        return max(1.5 * self.first, self.first + 10)


def _time_job(ctx: _Context, nlp: _TimeNLP, kind: str, idx: int, z0: NDArray | None,
              v_feas: NDArray | None = None, t_feas: float | None = None,
              seed: NDArray | None = None, race: _Race | None = None):
    """A lock-step job: [continuation] -> SLSQP -> polish -> classification.

    With ``z0 = None`` the start is the *continuation*: a feasible input at
    the slow final time ``t_feas`` (lengthened by 1.5x until feasible), then
    ``t_f`` shortened by 15 % steps while feasibility can be restored, then
    SLSQP from the shortest feasible point."""
    P = ctx.problem

    def job(evaluate: Callable, emit: Callable) -> _Candidate:
        traj = _Traj(seed)
        point = _Point(evaluate, traj, nlp.unpack, nodes=ctx.bounded_states)
        cand = _Candidate(kind=kind, N=nlp.N, z=None, nlp=nlp)
        tag = {"start": idx, "kind": kind, "segments": nlp.N}
        zstart = z0
        try:
            if zstart is None:
                t = float(t_feas)
                v = np.array(v_feas, dtype=float)
                for attempt in range(8):
                    v, viol, nf = _least_violation(point, nlp, v, t / nlp.t_ref)
                    cand.iterations += nf
                    emit({**tag, "phase": "feasibility", "iteration": cand.iterations, "t_f": t,
                          "violation": viol})
                    if viol <= _FEAS_TOL:
                        break
                    t *= 1.5
                    v = np.clip(v / 1.5**2, -1.0, 1.0)  # about the same motion, slower
                else:
                    ev = point.at(np.concatenate([v, [t / nlp.t_ref]]), False, exact=True)
                    cand.least_violation = ev.x_end - ctx.xf
                    cand.terminal_error = float(np.max(np.abs(cand.least_violation)))
                    cand.t_f = t
                    cand.message = f"no feasible input found up to t_f = {t:.6g}"
                    return cand
                for _ in range(6):
                    tt = 0.85 * t
                    vv, viol, nf = _least_violation(point, nlp, np.clip(v / 0.85**2, -1.0, 1.0),
                                                    tt / nlp.t_ref, max_iter=12)
                    cand.iterations += nf
                    emit({**tag, "phase": "continuation", "iteration": cand.iterations, "t_f": tt,
                          "violation": viol})
                    if viol > _FEAS_TOL:
                        break
                    t, v = tt, vv
                zstart = np.concatenate([v, [t / nlp.t_ref]])
            z, status, nit, msg = _slsqp(point, nlp, zstart, fun=_tau_obj,
                                         grad=_tau_grad, maxiter=P.max_iterations,
                                         ftol=P.optimality_tol, emit=emit, tag={**tag, "phase": "optimize"},
                                         race=race, offset=cand.iterations)
            cand.status, cand.message = status, msg
            cand.iterations += nit
            cand = _finish_time(point, nlp, cand, z, ctx)
        except _NonFinite:
            cand.message = "the trajectory overflowed"
        if race is not None and cand.converged:
            race.report(cand.iterations)
        return cand

    return job


def _fine_job(ctx: _Context, nlp: _TimeNLP, coarse: _Candidate, idx: int, race: _Race):
    """A lock-step job on the final grid from a coarse solution.

    If the coarse input is bang-bang, its switching structure is carried over
    in *continuous* switch times (:class:`_Switching`) and those, with t_f,
    are optimised first (a few variables, so a few iterations); the result
    then starts SLSQP on all inputs, which confirms the structure (or moves
    off it) and is KKT-checked. Otherwise the coarse input is refined."""
    P = ctx.problem
    m = ctx.m
    vc = coarse.z[:-1].reshape(coarse.N, m)
    structure = _Switching.extract(vc, nlp.N)
    kind = f"{coarse.kind}>{'switching>' if structure is not None else ''}{nlp.N}"
    seed = _resample_nodes(coarse.nodes, nlp.N * ctx.s)

    def job(evaluate: Callable, emit: Callable) -> _Candidate:
        traj = _Traj(seed)
        cand = _Candidate(kind=kind, N=nlp.N, z=None, nlp=nlp)
        tag = {"start": idx, "kind": kind, "segments": nlp.N}
        try:
            z0 = None
            if structure is not None:
                snlp = _SwitchNLP(nlp, structure)
                spoint = _Point(evaluate, traj, snlp.unpack, nodes=ctx.bounded_states)
                zs, status, nit, msg = _slsqp(spoint, snlp, snlp.pack(np.concatenate(structure.sigma0), coarse.z[-1]),
                                              fun=_tau_obj, grad=_tau_grad,
                                              maxiter=P.max_iterations, ftol=P.optimality_tol, emit=emit,
                                              tag={**tag, "phase": "switching times"}, race=race)
                cand.iterations += nit
                z0 = snlp.to_time_z(zs)
            if z0 is None:
                z0 = np.concatenate([_refine(vc, nlp.N).ravel(), coarse.z[-1:]])
            point = _Point(evaluate, traj, nlp.unpack, nodes=ctx.bounded_states)
            z, status, nit, msg = _slsqp(point, nlp, z0, fun=_tau_obj, grad=_tau_grad,
                                         maxiter=P.max_iterations, ftol=P.optimality_tol, emit=emit,
                                         tag={**tag, "phase": "optimize"}, race=race, offset=cand.iterations)
            cand.status, cand.message = status, msg
            cand.iterations += nit
            cand = _finish_time(point, nlp, cand, z, ctx)
        except _NonFinite:
            cand.message = "the trajectory overflowed"
        if cand.converged:
            race.report(cand.iterations)
        return cand

    return job


def _tau_obj(z: NDArray, ev: Any = None) -> float:
    return float(z[-1])


def _tau_grad(z: NDArray, ev: Any = None) -> NDArray:
    return _unit(z.size)


def _unit(n: int) -> NDArray:
    e = np.zeros(n)
    e[-1] = 1.0
    return e


def _start_kinds(count: int, m: int) -> list[str]:
    kinds = ["bang-bang"]
    if m >= 2:
        kinds.append("bang-bang-mirrored")
    kinds.append("continuation")
    kinds += [f"random-{i + 1}" for i in range(max(0, count - len(kinds)))]
    return kinds[:count]


def _time_fixed_N(ctx: _Context, N: int) -> tuple[_Candidate, list[_Candidate]]:
    """Robust time-optimal solve on N intervals. Returns (best, every candidate).

    1. A coarse grid of ``Nc = max(4, ceil((n+1)/m) + 2)`` intervals (5 for the
       robot), or N itself when smaller.
    2. Final-time scale from the linearisation along the free motion
       (:func:`_time_scale`), constraint scale from probing inputs
       (:func:`_state_scale`).
    3. On the coarse grid, ``problem.starts`` starts in lock-step (one batched
       model evaluation per round for all of them): ``bang-bang``
       (accelerate-decelerate with the signs of the linear minimum-norm input),
       ``bang-bang-mirrored`` (second input reversed), ``continuation``
       (feasible at a slow t_f, then shortened by 15 % steps while feasibility
       can be restored), seeded ``random-k`` bang-bang guesses. Each runs
       SLSQP, Newton's KKT step and a KKT check; once one has converged the
       others get a bounded number of further iterations (:class:`_Race`).
    4. Each distinct converged coarse result (at most 3) is carried to N by its
       switching structure in continuous switch times (:class:`_Switching`),
       optimised in those few variables, then by SLSQP on all N m inputs and
       Newton's KKT step, in lock-step (:func:`_fine_job`).
    5. The best converged result on N wins (else the best feasible one).

    Doubling N keeps the coarse stage identical, and the fine problem starts
    from the same structure, so t_f does not increase with N (tested for N = 5,
    10, 20); a finer grid can always reproduce a coarser input, up to the RK4
    step-length change (~1e-7 here).
    """
    P = ctx.problem
    m = ctx.m
    Nc = min(N, _coarsest(ctx))
    t_lin, v_lin = _time_scale(ctx, Nc)
    ctx.x_scale = _state_scale(ctx, Nc, t_lin, v_lin)
    t_ref = t_lin
    rng = np.random.default_rng(P.seed)
    everything: list[_Candidate] = []
    t_bb = t_lin * math.sqrt(2.0 / 3.0)  # the double integrator's bang-bang time for this estimate

    nlp = _TimeNLP(ctx, Nc, t_ref)
    race = _Race()
    jobs = []
    for idx, kind in enumerate(_start_kinds(P.starts, m)):
        if kind == "continuation":
            jobs.append(_time_job(ctx, nlp, kind, idx, None, v_feas=v_lin, t_feas=t_lin, race=race))
            continue
        if kind == "bang-bang":
            v0, tb = _bang_bang(Nc, v_lin, m), t_bb
        elif kind == "bang-bang-mirrored":
            v0, tb = _bang_bang(Nc, v_lin, m, flip=(1,)), t_bb
        else:
            split = rng.uniform(0.3, 0.7, m)
            flip = tuple(np.flatnonzero(rng.random(m) < 0.5))
            v0, tb = _bang_bang(Nc, v_lin, m, flip=flip, split=split), t_bb * rng.uniform(0.8, 1.3)
        jobs.append(_time_job(ctx, nlp, kind, idx, np.concatenate([v0, [tb / t_ref]]), race=race))
    cands = ctx.lockstep.run(jobs, between_rounds=race.commit)
    everything += cands

    if Nc != N:
        feas = sorted([c for c in cands if c.converged], key=lambda c: c.t_f) or \
            sorted([c for c in cands if c.feasible], key=lambda c: c.t_f)
        distinct: list[_Candidate] = []
        for c in feas:
            if all(abs(c.t_f - d.t_f) > 1e-7 * d.t_f or np.max(np.abs(c.z - d.z)) > 1e-3 for d in distinct):
                distinct.append(c)
        distinct = distinct[:3]
        if distinct:
            nlpf = _TimeNLP(ctx, N, t_ref)
            race = _Race()
            jobs = [_fine_job(ctx, nlpf, c, idx, race) for idx, c in enumerate(distinct)]
            cands = ctx.lockstep.run(jobs, between_rounds=race.commit)
            everything += cands
    # no coarse start was feasible (e.g. an uncontrollable plant): nothing reached
    # the fine grid, and the least-violating coarse attempt explains the failure
    final = [c for c in cands if c.N == N] or cands
    good = [c for c in final if c.feasible]
    if not good:
        return min(final, key=lambda c: c.terminal_error), everything
    conv = [c for c in good if c.converged]
    best = min(conv or good, key=lambda c: c.t_f)
    return best, everything


def _coarsest(ctx: _Context) -> int:
    """Fewest intervals worth optimising on: enough inputs for n terminal conditions and t_f."""
    return max(4, math.ceil((ctx.n + 1) / ctx.m) + 2)
