"""Time-optimal search on a fixed number of intervals (:func:`_time_fixed_N`).

Starts on a coarse grid (bang-bang guesses, random bang-bang guesses, an ascent
in t_f), tried in that order until one converges, then the coarse optimum
carried to the requested grid through its switching structure (:func:`_fine`).
Every start is recorded in ``OptimizeResult.starts``.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from .problem import _Candidate
from .solve import _FEAS_TOL, _finish, _least_violation, _run
from .sqp import _CONVERGED, _sqp
from .switching import _SwitchNLP, _Switching
from .transcription import _NLP, _Context, _NonFinite, _Point, _rk4_time_limit, _state_scale, _time_scale


def _bang_bang(N: int, v_lin: NDArray, m: int, flip: Sequence[int] = (), split: Sequence[float] | None = None) -> NDArray:
    """Accelerate-decelerate guess: each input at its bound with the sign of ``v_lin`` over the
    first part (``split``, default half), reversed afterwards."""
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


# A start that overflows is retried at a shorter final time, where the same guess moves the
# plant less far: the IBM robot under gravity 1 m/s^2 overflows from its bang-bang guess at
# 3.2 s and converges from it at 1.9 s (else only the ascent converges, at 2.07 s, not 1.67 s).
_OVERFLOW_RETRIES = 3
_OVERFLOW_SHRINK = 0.6


def _time_start(ctx: _Context, nlp: _NLP, kind: str, idx: int, z0: NDArray | None,
                v_feas: NDArray | None = None, t_feas: float | None = None,
                ascent: bool = False) -> _Candidate:
    """One start from ``z0``: the SQP, Newton's finish, classified (:func:`~.solve._run`).

    With ``ascent`` t_f is approached from below instead: the least violation at 0.1 ``t_feas``
    from ``v_feas``, then t_f lengthened by 15 % steps (warm-started) up to 1.5 ``t_feas``
    until x_final is reached; the first feasible t_f is near the optimum even when slow
    motions are not easier (a pendulum swing-up, whose linearised ``t_feas`` is far too long).
    A start that overflows is retried at a shorter final time (``_OVERFLOW_RETRIES``)."""
    t_limit = _rk4_time_limit(ctx, nlp.N)

    def attempt(shrink: float, cand: _Candidate) -> _Candidate:
        point = _Point(ctx.engine.evaluate, nlp.unpack, nodes=ctx.bounded_states)
        tag = {"start": idx, "kind": kind, "segments": nlp.N}
        zstart = None if z0 is None else np.concatenate([z0[:-1], z0[-1:] * shrink])
        try:
            if ascent:
                t = 0.1 * float(t_feas) * shrink
                v = np.array(v_feas, dtype=float)
                while True:
                    v, viol, nf = _least_violation(point, nlp, v, t / nlp.t_ref)
                    cand.iterations += nf
                    ctx.emit({**tag, "phase": "ascent", "iteration": cand.iterations, "t_f": t, "violation": viol})
                    if viol <= _FEAS_TOL:
                        break
                    if 1.15 * t > min(1.5 * float(t_feas) * shrink, t_limit) or not np.isfinite(viol):
                        # no feasible input: the least violation (at v, t) explains why
                        cand.t_f = t
                        cand.message = f"no feasible input found up to t_f = {t:.6g}"
                        cand.overflowed = not np.isfinite(viol)
                        if np.isfinite(viol):
                            cand.least_violation = point.at(np.concatenate([v, [t / nlp.t_ref]]),
                                                            False).x_end - ctx.xf
                            cand.terminal_error = float(np.max(np.abs(cand.least_violation)))
                        return cand
                    t *= 1.15
                zstart = np.concatenate([v, [t / nlp.t_ref]])
            cand = _run(ctx, point, nlp, zstart, cand, tag, nlp.objective, nlp.gradient)
        except _NonFinite:
            cand.message, cand.overflowed = "the trajectory overflowed", True
        return cand

    cand = attempt(1.0, _Candidate(kind=kind, N=nlp.N, z=None, nlp=nlp))
    shrink = 1.0
    for _ in range(_OVERFLOW_RETRIES):
        if not cand.overflowed or ascent:  # ascent began at its shortest
            break
        shrink *= _OVERFLOW_SHRINK
        retry = _Candidate(kind=kind, N=nlp.N, z=None, nlp=nlp, iterations=cand.iterations)
        cand = attempt(shrink, retry)
        cand.message = f"retried at {shrink:.3g} x its final time after an overflow: {cand.message}"
    return cand


def _start_kinds(count: int, m: int) -> list[str]:
    kinds = ["bang-bang"]
    if m >= 2:
        kinds.append("bang-bang-mirrored")
    kinds += [f"random-{i + 1}" for i in range(max(0, count - len(kinds)))]
    return kinds[:count]


# Coarse grids tried by _time_fixed_N before it gives up: Nc, 2 Nc, 4 Nc, 8 Nc (capped at N).
# The pendulum swing-up and the IBM robot with state bounds converge only on 2 Nc.
_COARSE_LEVELS = 4


def _coarse_starts(ctx: _Context, Nc: int, rng: np.random.Generator,
                   ascent: bool = False) -> tuple[list[_Candidate], float]:
    """The starts on Nc intervals, in order until one converges: ``bang-bang`` (each input at
    its bound with the sign of the linear minimum-norm input, then reversed),
    ``bang-bang-mirrored`` (the second input reversed), seeded ``random-k`` bang-bang guesses;
    with ``ascent`` (the finer grids, where the others would repeat their failure at more
    cost) an ascent only. Sets ``ctx.x_scale`` for this grid; returns the candidates and the
    reference final time of their transcription."""
    P = ctx.problem
    m = ctx.m
    t_lin, v_lin = _time_scale(ctx, Nc)
    ctx.x_scale = _state_scale(ctx, Nc, t_lin, v_lin)
    t_ref = t_lin
    t_bb = t_lin * math.sqrt(2.0 / 3.0)  # the double integrator's bang-bang time for this estimate

    nlp = _NLP(ctx, Nc, t_ref=t_ref)
    specs = []
    for idx, kind in enumerate(_start_kinds(P.starts, m) if not ascent else []):
        if kind == "bang-bang":
            v0, tb = _bang_bang(Nc, v_lin, m), t_bb
        elif kind == "bang-bang-mirrored":
            v0, tb = _bang_bang(Nc, v_lin, m, flip=(1,)), t_bb
        else:
            split = rng.uniform(0.3, 0.7, m)
            flip = tuple(np.flatnonzero(rng.random(m) < 0.5))
            v0, tb = _bang_bang(Nc, v_lin, m, flip=flip, split=split), t_bb * rng.uniform(0.8, 1.3)
        specs.append((kind, idx, np.concatenate([v0, [tb / t_ref]]), {}))
    if ascent:
        specs.append(("ascent", len(specs), None, dict(v_feas=_bang_bang(Nc, v_lin, m), t_feas=t_lin, ascent=True)))
    cands: list[_Candidate] = []
    for kind, idx, z0, kw in specs:
        cands.append(_time_start(ctx, nlp, kind, idx, z0, **kw))
        if cands[-1].converged:
            break
    return cands, t_ref


def _time_fixed_N(ctx: _Context, N: int) -> tuple[_Candidate, list[_Candidate]]:
    """Robust time-optimal solve on N intervals; returns (best, every candidate).

    On the coarsest grid (:func:`_coarsest`, or N when smaller) the starts of
    :func:`_coarse_starts` run until one converges; if none reaches x_final, a single ascent
    start tries 2, 4 and 8 times as many intervals (at most N): a structure with several
    switches (a swing-up) may not fit on the coarsest grid. The converged coarse result (else
    the fastest feasible one) is carried to N by :func:`_fine`; the best converged result on N
    wins, else the best feasible one, else the least violating attempt. The coarse stage does
    not depend on N, and a finer grid can reproduce a coarser input (up to the RK4 step-length
    change), so t_f does not increase with N.
    """
    P = ctx.problem
    rng = np.random.default_rng(P.seed)
    everything: list[_Candidate] = []
    Nc = min(N, _coarsest(ctx))
    for level in range(_COARSE_LEVELS):
        cands, t_ref = _coarse_starts(ctx, Nc, rng, ascent=level > 0)
        everything += cands
        if Nc >= N or any(c.feasible for c in cands):
            break
        Nc = min(2 * Nc, N)

    seeds = [c for c in cands if c.converged] or [c for c in cands if c.feasible]
    if Nc != N and seeds:
        cands = [_fine(ctx, _NLP(ctx, N, t_ref=t_ref), min(seeds, key=lambda c: c.t_f), 0)]
        everything += cands
    final = [c for c in cands if c.N == N] or cands  # no coarse start feasible: nothing reached N
    good = [c for c in final if c.feasible]
    if not good:  # the least-violating attempt explains the failure: on N when any ran there
        tried_N = [c for c in everything if c.N == N and not c.feasible] or everything
        return min(tried_N, key=lambda c: c.terminal_error), everything
    conv = [c for c in good if c.converged]
    best = min(conv or good, key=lambda c: c.t_f)
    return best, everything


def _coarsest(ctx: _Context) -> int:
    """Fewest intervals worth optimising on: enough inputs for n terminal conditions and t_f."""
    return max(4, math.ceil((ctx.n + 1) / ctx.m) + 2)


def _fine(ctx: _Context, nlp: _NLP, coarse: _Candidate, idx: int) -> _Candidate:
    """The solve on the final grid from a coarse solution.

    A bang-bang coarse input keeps its switching structure in *continuous* switch times
    (:class:`_Switching`); those and t_f are optimised first (a few variables, the smoothed
    input), then Newton's KKT step on all inputs (O(N) per step: only the switching intervals
    are free) finishes from the exact bang-bang input of those switch times, whose intervals
    off the bounds are one per switch: the active set of the optimum on the grid. (From the
    smoothed input, a ramp that straddles a node leaves two intervals free for one switch,
    along which the projected Hessian is indefinite: IBM robot N = 800, KKT 1.3e-6.) Only if
    that fails, the BFGS SQP on all inputs from the smoothed input (dense: O((N m)^2) memory)
    finds the optimum off the structure (a coast arc on a velocity bound; configs/puma560.toml,
    where Newton's step stops at a KKT residual of 4.6e-4). A coarse input that is not
    bang-bang starts that SQP sampled at the fine intervals' midpoints."""
    vc = coarse.z[:-1].reshape(coarse.N, ctx.m)
    f = ctx.fractions if ctx.fractions is not None and ctx.fractions.size == nlp.N + 1 else None
    structure = _Switching.extract(vc, nlp.N, f)
    kind = f"{coarse.kind}>{'switching>' if structure is not None else ''}{nlp.N}"
    tag = {"start": idx, "kind": kind, "segments": nlp.N}

    point = _Point(ctx.engine.evaluate, nlp.unpack, nodes=ctx.bounded_states)
    cand = _Candidate(kind=kind, N=nlp.N, z=None, nlp=nlp)
    try:
        if structure is None:
            nearest = np.minimum(((np.arange(nlp.N) + 0.5) * coarse.N / nlp.N).astype(int), coarse.N - 1)
            z0 = np.concatenate([vc[nearest].ravel(), coarse.z[-1:]])
        else:
            snlp = _SwitchNLP(nlp, structure, r=nlp.N / coarse.N)  # z in coarse intervals
            spoint = _Point(ctx.engine.evaluate, snlp.unpack, nodes=ctx.bounded_states)
            zs, status, nit, msg = _sqp(spoint, snlp, snlp.pack(np.concatenate(structure.sigma0), coarse.z[-1]),
                                        fun=snlp.objective, grad=snlp.gradient, maxiter=ctx.problem.max_iterations,
                                        ftol=ctx.problem.optimality_tol, emit=ctx.emit,
                                        tag={**tag, "phase": "switching times"})
            cand.iterations += nit
            z0 = snlp.to_time_z(zs)
            if status in _CONVERGED:
                direct = _Candidate(kind=kind, N=nlp.N, z=None, nlp=nlp, iterations=cand.iterations, status=0,
                                    message=f"switch times ({msg}), then Newton's KKT step on all inputs")
                direct = _finish(ctx, point, nlp, direct, snlp.to_time_z(zs, sharp=True), nlp.objective,
                                 nlp.gradient)
                if direct.converged:
                    return direct
                cand.iterations = direct.iterations
        cand = _run(ctx, point, nlp, z0, cand, tag, nlp.objective, nlp.gradient)
    except _NonFinite:
        cand.message, cand.overflowed = "the trajectory overflowed", True
    return cand
