"""Time-optimal control at a fixed sample time T: the least N, then least energy (:func:`_fixed_sample_time`)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..errors import NumericalError
from .engine import _Request
from .footprint import _coarsest
from .problem import StartRecord, _Candidate
from .quadratic import _feasible_at, _run_fixed
from .starts import _stretch, _time_fixed_N, _time_optimal
from .transcription import _NLP, _Context, _terminal_tol, _unreachable


def _holds_x_final(ctx: _Context) -> bool:
    """Whether an admissible input holds x_final at rest (``f(x_final, u) = 0``, ``|u| <= u_max``)."""
    from ..equilibrium import equilibrium_input  # imports the models package: only when needed

    if not ctx.engine.time_invariant:
        return False
    try:
        eq = equilibrium_input(ctx.model, ctx.xf, ctx.problem.initial_time, key="trajectory.x_final")
    except NumericalError:
        return False
    return bool(np.all(np.abs(eq.u) <= ctx.umax))


# Relative gap between N T and the time-optimal t_f on N intervals below which the
# time-optimal input itself, held over N T, is the reachability test: a few ulps of t_f
# (the double integrator's optimum on 40 intervals is 2 s to 4e-16, as is 40 x 0.05 s).
_BOUNDARY_GAP = 1e-12


def _boundary(ctx: _Context, N: int, T: float, v: NDArray, viol: float, how: str
              ) -> tuple[bool, NDArray, float, str]:
    """Reachability on N intervals of T where the least violation failed but N + 1 reaches x_final.

    Near the least N the feasible set shrinks to the time-optimal input on N intervals (one
    vertex at ``N T = t_f*(N)``, where least squares from a slowed-down start stalls), so the
    time-optimal solve on N decides: shorter is unreachable, within ``_BOUNDARY_GAP`` its input
    held over ``N T`` is tested, longer the least violation is retried from it slowed down.
    Returns (feasible, v, least scaled violation, how it was decided)."""
    x_scale = ctx.x_scale
    best = _time_fixed_N(ctx, N)
    ctx.x_scale = x_scale  # the feasibility solves' (its own grids set theirs)
    if not best.converged:
        return False, v, viol, how
    t_opt, v_opt = float(best.t_f), best.z[:-1].reshape(N, ctx.m)
    if N * T < t_opt * (1.0 - _BOUNDARY_GAP):
        return False, v, viol, f"{how}; N T below the time-optimal t_f {t_opt:.17g} on {N} intervals"
    if N * T <= t_opt * (1.0 + _BOUNDARY_GAP):
        ev = ctx.engine.evaluate([_Request(v_opt * ctx.umax, N * T / (N * ctx.s))])[0]
        miss = np.abs(ev.x_end - ctx.xf)
        if np.all(miss <= _terminal_tol(ctx, ev.nodes)):
            scaled = float(np.max(miss / ctx.x_scale))
            return True, v_opt.ravel(), scaled, f"the time-optimal input on {N} intervals (t_f {t_opt:.17g})"
    ok, v2, viol2, _ = _feasible_at(ctx, N, N * T, [_stretch(v_opt, N, t_opt / (N * T))])
    if ok or viol2 < viol:
        return ok, v2, viol2, f"least scaled terminal error {viol2:.3g} from the time-optimal input on {N} intervals"
    return False, v, viol, how


def _fixed_sample_time(ctx: _Context) -> tuple[_Candidate, dict]:
    """Time-optimal at a fixed sample time T: the least N, then least energy.

    If an admissible input holds x_final at rest (time-invariant model), feasibility is
    monotone in N (arrive after N T, then hold); it need not be monotone in t_f for fixed N
    (every interval stretches), so ``N T >= t_f*(N)`` only proposes N. Each N is decided by
    the least terminal violation at t_f = N T from several starts (the time-optimal input
    slowed to N T, the neighbouring N's inputs resampled), feasible below ``_FEAS_TOL``.
    Monotone: the search walks down from the proposal while N-1 is feasible (or up until N
    is), and the result certifies N-1 infeasible; otherwise every N below the first feasible
    one is tested from 1 up. The certificate is relative to a local least-squares solver from
    those starts.
    """
    P = ctx.problem
    T = float(P.sample_time)
    Nc = _coarsest(ctx.n, ctx.m)
    best = _time_optimal(ctx, Nc, f"on {Nc} intervals at any final time")  # sets the feasibility solves' ctx.x_scale
    t_star, v_star = float(best.t_f), best.z[:-1].reshape(Nc, ctx.m)
    monotone = _holds_x_final(ctx)
    tested: dict[int, tuple[bool, float, NDArray]] = {}  # N: (feasible, least violation, best input)

    def feasible(N: int) -> bool:
        if N not in tested:
            starts = [_stretch(v_star, N, t_star / (N * T))] + [  # and the neighbouring N's inputs, resampled
                _stretch(tested[k][2].reshape(k, ctx.m), N, k * T / (N * T)) for k in (N + 1, N - 1) if k in tested]
            ok, v, viol, its = _feasible_at(ctx, N, N * T, starts)
            how = f"least scaled terminal error {viol:.3g} from {len(starts)} starts"
            if not ok and N + 1 in tested and tested[N + 1][0]:
                ok, v, viol, how = _boundary(ctx, N, T, v, viol, how)
            tested[N] = (ok, viol, v)
            ctx.records.append(StartRecord(kind="feasibility", segments=N, t_f=N * T, converged=ok,
                                           iterations=its, terminal_error=viol, message=how))
        return tested[N][0]

    N = int(np.clip(math.ceil(t_star / T - 1e-9), 1, P.max_segments))
    if feasible(N):
        while N > 1 and feasible(N - 1):
            N -= 1
    else:
        while not feasible(N):
            if N >= P.max_segments:
                viol = tested[N][1]
                if not np.isfinite(viol):
                    raise _unreachable(ctx, f"with sample_time {T:g} s on {N} intervals", None)
                raise NumericalError(f"trajectory.x_final unreachable with sample_time {T:g} s within max_segments "
                                     f"= {P.max_segments} (final time {P.max_segments * T:g} s; the time-optimal "
                                     f"final time on {Nc} intervals is {t_star:.4g} s): least scaled terminal error "
                                     f"{viol:.3g} with u at its bounds")
            N += 1
    if not monotone:
        N = next((k for k in range(1, N - 1) if feasible(k)), N)
    # least energy among the feasible inputs on N intervals of T
    v = tested[N][2]
    w = 1.0 / max(float(v @ v), 1e-12)  # energy relative to the feasible start's
    cand = _run_fixed(ctx, _NLP(ctx, N, t_f=N * T), v, lambda z, ev: float(w * (z @ z)),
                      lambda z, ev: 2.0 * w * z, kind="min-energy")
    ctx.records.append(cand.record())
    return cand, {"infeasible_below": N - 1 if N > 1 else None,
                  "least_violation_below": tested[N - 1][1] if N - 1 in tested else None,
                  "monotone_in_N": monotone, "tested": {k: bool(v[0]) for k, v in sorted(tested.items())},
                  "time_optimal_estimate": t_star}
