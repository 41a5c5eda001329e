"""Time-optimal search on a fixed number of intervals (:func:`_time_fixed_N`): starts on a
coarse grid, the coarse optimum carried to the requested grid (:func:`_fine`).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from .footprint import _coarsest
from .problem import _Candidate
from .solve import _FEAS_TOL, _finish, _least_violation, _run, _sqp_phase
from .sqp import _CONVERGED
from .switching import _SwitchNLP, _Switching
from .transcription import _NLP, _Context, _Point, _rk4_time_limit, _state_scale, _time_scale, _unreachable


def _bang_bang(N: int, v_lin: NDArray, m: int, flip: Sequence[int] = (),
               split: Sequence[float] | None = None) -> NDArray:
    """Accelerate-decelerate guess: each input at its bound with the sign of ``v_lin`` over the
    first part (``split``, default half), reversed afterwards."""
    vl = v_lin.reshape(N, m)
    kc = (np.full(m, 0.5) if split is None else np.asarray(split, dtype=float)) * N  # the switch, per input
    first = np.array([vl[: max(1, int(round(c))), i].sum() for i, c in enumerate(kc)])
    sign = np.where((first >= 0) != np.isin(np.arange(m), flip), 1.0, -1.0)
    v = np.where((np.arange(N) + 0.5)[:, None] < kc, sign, -sign)
    if N % 2 == 1 and split is None:
        v[N // 2] = 0.0
    return v.ravel()


def _stretch(v: NDArray, N: int, ratio: float = 1.0) -> NDArray:
    """An input (Nv, m) of duration t as a guess (N m,) on N intervals of duration t / ``ratio``, each taking the
    value at its midpoint: the same motion slowed down (input scaled by ratio^2, as for a double integrator)."""
    idx = np.minimum(((np.arange(N) + 0.5) * v.shape[0] / N).astype(int), v.shape[0] - 1)
    return np.clip(v[idx] * ratio ** 2, -1.0, 1.0).ravel()


# A start that overflows is retried at a shorter final time, where the same guess moves the
# plant less far: the IBM robot under gravity 1 m/s^2 overflows from its bang-bang guess at
# 3.2 s and converges from it at 1.9 s (else only the ascent converges, at 2.07 s, not 1.67 s).
_OVERFLOW_RETRIES = 3
_OVERFLOW_SHRINK = 0.6


def _time_start(ctx: _Context, nlp: _NLP, kind: str, idx: int, z0: NDArray) -> _Candidate:
    """One start from ``z0`` (:func:`~.solve._run`), retried at ``_OVERFLOW_SHRINK`` times its
    final time after an overflow, at most ``_OVERFLOW_RETRIES`` times."""
    shrink, iterations = 1.0, 0
    for retry in range(_OVERFLOW_RETRIES + 1):
        cand = _Candidate(kind=kind, N=nlp.N, nlp=nlp, start=idx, iterations=iterations)
        cand = _run(ctx, _Point(ctx, nlp), nlp, np.append(z0[:-1], z0[-1] * shrink), cand, nlp.objective, nlp.gradient)
        if retry:
            cand.message = f"retried at {shrink:.3g} x its final time after an overflow: {cand.message}"
        if not cand.overflowed:
            break
        shrink *= _OVERFLOW_SHRINK
        iterations = cand.iterations
    return cand


def _ascent_start(ctx: _Context, nlp: _NLP, v_feas: NDArray, t_feas: float) -> _Candidate:
    """The start that approaches t_f from below: the least violation at 0.1 ``t_feas`` from
    ``v_feas``, then t_f lengthened by 15 % steps (warm-started) up to 1.5 ``t_feas`` until
    x_final is reached, then :func:`~.solve._run`. The first feasible t_f is near the optimum
    even when slow motions are not easier (a pendulum swing-up, whose linearised ``t_feas`` is
    far too long). It begins at its shortest, so an overflow is not retried."""
    t_limit = _rk4_time_limit(ctx, nlp.N)
    point = _Point(ctx, nlp)
    cand = _Candidate(kind="ascent", N=nlp.N, nlp=nlp)
    t, v = 0.1 * t_feas, v_feas
    while True:
        v, viol, nf = _least_violation(point, nlp, v, t / nlp.t_ref)  # an overflow: viol = inf
        cand.iterations += nf
        ctx.emit({**cand.tag("ascent"), "iteration": cand.iterations, "t_f": t, "violation": viol})
        if viol <= _FEAS_TOL or not np.isfinite(viol) or 1.15 * t > min(1.5 * t_feas, t_limit):
            break
        t *= 1.15
    z = np.concatenate([v, [t / nlp.t_ref]])
    if viol <= _FEAS_TOL:
        return _run(ctx, point, nlp, z, cand, nlp.objective, nlp.gradient)
    # no feasible input: the least violation (at v, t, whose trajectory the point holds) explains why
    cand.t_f, cand.message = t, f"no feasible input found up to t_f = {t:.6g}"
    cand.overflowed = not np.isfinite(viol)
    if not cand.overflowed:
        cand.least_violation = point.at(z, False).x_end - ctx.xf
        cand.terminal_error = float(np.max(np.abs(cand.least_violation)))
    return cand


# Coarse grids tried by _time_fixed_N before it gives up: Nc, 2 Nc, 4 Nc, 8 Nc (capped at N).
# The pendulum swing-up and the IBM robot with state bounds converge only on 2 Nc.
_COARSE_LEVELS = 4


def _coarse_starts(ctx: _Context, Nc: int, rng: np.random.Generator, ascent: bool = False) -> list[_Candidate]:
    """The starts on Nc intervals, in order until one converges: ``bang-bang`` (:func:`_bang_bang`
    from the linear minimum-norm input), ``bang-bang-mirrored`` (the second input reversed),
    seeded ``random-k`` bang-bang guesses; with ``ascent`` (the finer grids, where the others
    would repeat their failure at more cost) an ascent only. Sets ``ctx.x_scale`` for this grid."""
    m = ctx.m
    t_lin, v_lin = _time_scale(ctx, Nc)
    ctx.x_scale = _state_scale(ctx, Nc, t_lin, v_lin)
    nlp = _NLP(ctx, Nc, t_ref=t_lin)
    if ascent:
        return [_ascent_start(ctx, nlp, _bang_bang(Nc, v_lin, m), float(t_lin))]
    t_bb = t_lin * math.sqrt(2.0 / 3.0)  # the double integrator's bang-bang time for this estimate
    count = ctx.problem.starts
    kinds = ["bang-bang"] + (["bang-bang-mirrored"] if m >= 2 else [])
    kinds += [f"random-{i + 1}" for i in range(count - len(kinds))]
    cands: list[_Candidate] = []
    for idx, kind in enumerate(kinds[:count]):
        flip = (1,) if kind == "bang-bang-mirrored" else ()
        split, tb = None, t_bb
        if kind.startswith("random"):
            split = rng.uniform(0.3, 0.7, m)
            flip = tuple(np.flatnonzero(rng.random(m) < 0.5))
            tb = t_bb * rng.uniform(0.8, 1.3)
        z0 = np.concatenate([_bang_bang(Nc, v_lin, m, flip, split), [tb / t_lin]])
        cands.append(_time_start(ctx, nlp, kind, idx, z0))
        if cands[-1].converged:
            break
    return cands


def _time_fixed_N(ctx: _Context, N: int) -> _Candidate:
    """Robust time-optimal solve on N intervals; returns the best, every candidate recorded in ``ctx.records``.

    The :func:`_coarse_starts` on the coarsest grid (:func:`~.footprint._coarsest`, at most N), then while
    none reaches x_final an ascent on grids twice as fine (``_COARSE_LEVELS``): a structure with
    several switches (a swing-up) may not fit on the coarsest. The converged coarse result (else
    the fastest feasible) is carried to N by :func:`_fine`. Best: the fastest converged on N,
    else the fastest feasible, else the least violating attempt. The coarse stage does not
    depend on N, and a finer grid can reproduce a coarser input (up to the RK4 step-length
    change), so t_f does not increase with N."""
    rng = np.random.default_rng(ctx.problem.seed)
    everything: list[_Candidate] = []
    Nc = min(N, _coarsest(ctx.n, ctx.m))
    for level in range(_COARSE_LEVELS):
        cands = _coarse_starts(ctx, Nc, rng, ascent=level > 0)
        everything += cands
        if Nc >= N or any(c.feasible for c in cands):
            break
        Nc = min(2 * Nc, N)

    good = [c for c in cands if c.converged] or [c for c in cands if c.feasible]
    if Nc != N and good:  # carried to N: the one candidate there is the result, feasible or not
        good = [_fine(ctx, N, min(good, key=lambda c: c.t_f))]
        everything += good
    ctx.records += [c.record() for c in everything]
    if not good:  # the least-violating attempt explains the failure: on N when any ran there
        return min([c for c in everything if c.N == N] or everything, key=lambda c: c.terminal_error)
    return min(good, key=lambda c: c.t_f)


def _time_optimal(ctx: _Context, N: int, where: str) -> _Candidate:
    """:func:`_time_fixed_N`'s best, or ``NumericalError`` if no start reaches x_final (``where`` names the
    grid: ``"with segments = 20"``)."""
    best = _time_fixed_N(ctx, N)
    if not best.feasible:
        within = " within the state bounds" if ctx.bounded_states else ""
        raise _unreachable(ctx, where, best.least_violation, "no start reached it (", f" left{within})")
    return best


def _fine(ctx: _Context, N: int, coarse: _Candidate) -> _Candidate:
    """The solve on N intervals from a coarse solution (the final time scaled alike).

    A bang-bang coarse input keeps its structure in *continuous* switch times
    (:class:`_Switching`): those and t_f are optimised (the smoothed input), then Newton's KKT
    step on all inputs (O(N) per step) finishes from the exact bang-bang input of those switch
    times, whose only intervals off the bounds hold a switch: the grid optimum's active set.
    (From the smoothed input, a ramp straddling a node frees two intervals for one switch, along
    which the projected Hessian is indefinite: IBM robot N = 800, KKT 1.3e-6.) If that fails,
    the BFGS SQP on all inputs from the smoothed input (dense: O((N m)^2) memory) finds an
    optimum off the structure (a coast arc on a velocity bound: configs/puma560.toml, where
    Newton's step stops at KKT 4.6e-4). A coarse input that is not bang-bang starts that SQP
    sampled at the fine intervals' midpoints."""
    nlp = _NLP(ctx, N, t_ref=coarse.nlp.t_ref)
    vc = coarse.z[:-1].reshape(coarse.N, ctx.m)
    structure = _Switching.extract(vc, N, ctx.fractions)
    kind = f"{coarse.kind}>{'switching>' if structure is not None else ''}{N}"
    point = _Point(ctx, nlp)
    cand = _Candidate(kind=kind, N=N, nlp=nlp)
    if structure is None:
        z0 = np.concatenate([_stretch(vc, N), coarse.z[-1:]])  # within the bounds: resampled only
        return _run(ctx, point, nlp, z0, cand, nlp.objective, nlp.gradient)
    snlp = _SwitchNLP(nlp, structure, r=N / coarse.N)  # z in coarse intervals
    z0 = np.concatenate([np.concatenate(structure.sigma0) / snlp.r, coarse.z[-1:]])
    zs = _sqp_phase(ctx, _Point(ctx, snlp), snlp, z0, cand, snlp.objective, snlp.gradient, "switching times")
    if zs is not None and cand.status in _CONVERGED:  # _run below sets cand's message (and status) anew
        direct = _Candidate(kind=kind, N=N, nlp=nlp, iterations=cand.iterations, status=0,
                            message=f"switch times ({cand.message}), then Newton's KKT step on all inputs")
        direct = _finish(ctx, point, nlp, direct, snlp.to_time_z(zs, sharp=True), nlp.objective, nlp.gradient)
        if direct.converged:
            return direct
        cand.iterations = direct.iterations
    return cand if zs is None else _run(ctx, point, nlp, snlp.to_time_z(zs), cand, nlp.objective, nlp.gradient)
