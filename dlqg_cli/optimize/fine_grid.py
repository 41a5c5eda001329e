"""Finishing a time-optimal run, and carrying a coarse optimum to the requested grid.

:func:`_finish_time` polishes the end point of any time-optimal run with
Newton's KKT step and classifies it (feasible, converged, its KKT residual);
:func:`_fine_job` is the solver job that takes one distinct coarse optimum
of :mod:`.starts` to the final grid: through its switching structure
(:mod:`.switching`) when it is bang-bang, then Newton's step on all inputs
from the smoothed and, near a grid node, the sharp input of the switch times
(:func:`_sharp_newton`), with the BFGS SQP on all inputs only if that fails.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .kkt import _kkt_residual
from .problem import _Candidate
from .solve import _KKT_TOL, _polish
from .sqp import _STALLED, _newton, _sqp
from .switching import _SwitchNLP, _Switching, _refine
from .trajectory import _Traj
from .transcription import _Context, _NonFinite, _Point, _TimeNLP, _bound_scale, _terminal_tol


def _finish_time(point: _Point, nlp: _TimeNLP, cand: _Candidate, z: NDArray, ctx: _Context) -> _Candidate:
    """Polish, evaluate and classify the end point of a time-optimal run."""
    try:
        zn, ok, steps = _newton(point, nlp, z, nlp.objective, nlp.gradient)
        cand.iterations += steps
        # after an unconverged Newton step, the Gauss-Newton polish of the terminal equality:
        # without it the IBM robot under gravity 1 m/s^2 loses its converged bang-bang start
        # and ends at t_f = 2.07 s (an ascent start) instead of 1.67 s
        z = zn if ok else _polish(point, nlp, zn)
        ev = point.at(z, False)
    except _NonFinite:
        cand.message += "; the trajectory overflowed"
        cand.overflowed = True
        return cand
    miss = np.abs(ev.x_end - ctx.xf)
    err = float(np.max(miss))
    bviol = float(-np.min(nlp.cin(ev) * _bound_scale(nlp), initial=0.0)) if nlp.brows else 0.0
    cand.z = z
    cand.nodes = ev.nodes
    cand.t_f = nlp.t_f(z)
    cand.objective = cand.t_f
    cand.terminal_error = err
    cand.bound_violation = bviol
    tol = ctx.problem.terminal_tol
    cand.feasible = bool(np.all(miss <= _terminal_tol(ctx, ev.nodes))) and bviol <= max(tol, 1e-9)
    cand.kkt = _kkt_residual(nlp, point.at(z, True), z, nlp.gradient(z))
    if not ok and cand.kkt > _KKT_TOL:
        cand.message += "; Newton's KKT step did not converge"
    cand.converged = cand.feasible and cand.status in (0, 8, _STALLED) and cand.kkt <= _KKT_TOL
    if not cand.feasible:
        cand.least_violation = ev.x_end - ctx.xf
    return cand


def _direct_newton(ctx: _Context, nlp: _TimeNLP, traj: _Traj, z0: NDArray,
                   cand: _Candidate, kind: str, how: str) -> _Candidate:
    """Newton's KKT step on all inputs from ``z0`` (an input from switch times), classified."""
    point = _Point(ctx.engine.evaluate, traj, nlp.unpack, nodes=ctx.bounded_states)
    direct = _Candidate(kind=kind, N=nlp.N, z=None, nlp=nlp, iterations=cand.iterations, status=0,
                        message=f"{how}, then Newton's KKT step on all inputs")
    return _finish_time(point, nlp, direct, z0, ctx)


# Relative t_f by which Newton's step from the sharp input must beat the one from the smoothed
# input to replace it: when both reach the same optimum their t_f agree to ~2e-13 (Newton stops
# at steps of 1e-11 in the scaled variables; IBM robot, N = 600), so ties keep the smoothed one.
_SHARP_GAIN = 1e-10


def _sharp_newton(ctx: _Context, nlp: _TimeNLP, traj: _Traj, z_sharp: NDArray,
                  cand: _Candidate, kind: str, msg: str, smoothed: _Candidate) -> _Candidate:
    """Newton's KKT step from the exact bang-bang input of the switch times, when it differs
    from the smoothed one; the better of the two certified results (``smoothed`` on a tie).

    A switch within ``_Switching.width / 2`` of a grid node has its smoothing ramp straddle
    the node, so the smoothed input leaves *two* intervals inside the bounds for it, where
    the bang-bang optimum on the grid has at most one. On that active set the interval
    pair spans a direction of nearly zero curvature (moving input from one interval of the
    switch to the other), the projected Hessian comes out indefinite (least eigenvalue
    -4e-9 on the IBM robot at N = 800) and Newton's step stops where it started: a KKT residual of 1.3e-6 at
    N = 800 (three such switches), 6e-7 and 5e-7 just below the certificate at N = 700
    and 900, with t_f 4e-8 and 2e-8 above the grid's optimum. Without this start N = 800
    does not converge even through the full-input SQP, and N = 1400 and 1600 converge
    2.8e-8 and 1.7e-8 above it. The sharp input (one interval
    per switch, at the time-weighted mean of the two levels) has the optimum's active set.
    The smoothed start is kept too: at a switch on a node (double integrator, even N) the
    optimum is a vertex whose bound multipliers vanish, which Newton reaches from the two
    free intervals of the smoothed input, while from the sharp one (no free interval) it
    ends 2.5e-11 above it, certified as well (the certificate is first-order)."""
    sharp = _direct_newton(ctx, nlp, traj, z_sharp, cand, kind,
                           f"switch times ({msg}), exact bang-bang input")
    if not sharp.converged:
        best = smoothed
    elif not smoothed.converged:
        best = sharp
    else:
        best = sharp if sharp.t_f < smoothed.t_f * (1.0 - _SHARP_GAIN) else smoothed
    best.iterations = sharp.iterations
    return best


def _fine_job(ctx: _Context, nlp: _TimeNLP, coarse: _Candidate, idx: int):
    """A solver job on the final grid from a coarse solution.

    If the coarse input is bang-bang, its switching structure is carried over
    in *continuous* switch times (:class:`_Switching`) and those, with t_f,
    are optimised first (a few variables); from the result, Newton's KKT step
    on all inputs (O(N) per step: only the switching intervals are free)
    finishes and certifies it, from the smoothed input of the switch times and,
    when a switch's ramp straddles a node, also from the exact bang-bang input
    (:func:`_sharp_newton`). If that fails, the BFGS SQP on all inputs from the
    smoothed point confirms the structure or moves off it, and is KKT-checked.
    Otherwise the coarse input is refined."""
    P = ctx.problem
    m = ctx.m
    vc = coarse.z[:-1].reshape(coarse.N, m)
    f = ctx.fractions if ctx.fractions is not None and ctx.fractions.size == nlp.N + 1 else None
    structure = _Switching.extract(vc, nlp.N, f)
    kind = f"{coarse.kind}>{'switching>' if structure is not None else ''}{nlp.N}"

    def full(z0: NDArray, traj: _Traj, cand: _Candidate, note: str) -> _Candidate:
        """The BFGS SQP on all inputs from ``z0``, finished and classified."""
        point = _Point(ctx.engine.evaluate, traj, nlp.unpack, nodes=ctx.bounded_states)
        z, cand.status, nit, msg = _sqp(point, nlp, z0, fun=nlp.objective, grad=nlp.gradient,
                                        maxiter=P.max_iterations, ftol=P.optimality_tol, emit=ctx.emit,
                                        tag={"start": idx, "kind": kind, "segments": nlp.N, "phase": "optimize"})
        cand.message = msg + note
        cand.iterations += nit
        return _finish_time(point, nlp, cand, z, ctx)

    def job() -> _Candidate:
        traj = _Traj()
        cand = _Candidate(kind=kind, N=nlp.N, z=None, nlp=nlp)
        tag = {"start": idx, "kind": kind, "segments": nlp.N}
        try:
            z0 = None
            if structure is not None:
                snlp = _SwitchNLP(nlp, structure, r=nlp.N / coarse.N)  # z in coarse intervals
                sz0 = snlp.pack(np.concatenate(structure.sigma0), coarse.z[-1])
                spoint = _Point(ctx.engine.evaluate, traj, snlp.unpack, nodes=ctx.bounded_states)
                zs, status, nit, msg = _sqp(spoint, snlp, sz0, fun=snlp.objective, grad=snlp.gradient,
                                            maxiter=P.max_iterations, ftol=P.optimality_tol, emit=ctx.emit,
                                            tag={**tag, "phase": "switching times"})
                cand.iterations += nit
                z0 = snlp.to_time_z(zs)
                if status in (0, 8, _STALLED):
                    # Newton's KKT step on all inputs straight from the switch times (from the
                    # smoothed input and, where a switch is near a node, the sharp one); the SQP on
                    # all inputs (dense: O((N m)^2) memory, O((N m)^3) time per iteration) only
                    # if that fails (the optimum lies off the structure: double integrator with
                    # a coast arc on a velocity bound; configs/puma560.toml, where Newton's step
                    # from the switch times stops at a KKT residual of 4.6e-4)
                    direct = _direct_newton(ctx, nlp, traj, z0, cand, kind,
                                            f"switch times ({msg})")
                    cand.iterations = direct.iterations
                    z_sharp = snlp.to_time_z(zs, sharp=True)
                    if not np.array_equal(z_sharp, z0):
                        direct = _sharp_newton(ctx, nlp, traj, z_sharp, cand, kind, msg, direct)
                        cand.iterations = direct.iterations
                    if direct.converged:
                        return direct
            refined = np.concatenate([_refine(vc, nlp.N).ravel(), coarse.z[-1:]])
            cand = full(refined if z0 is None else z0, traj, cand, "")
        except _NonFinite:
            cand.message = "the trajectory overflowed"
            cand.overflowed = True
        return cand

    return job
