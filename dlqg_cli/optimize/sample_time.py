"""Time-optimal control at a fixed sample time T: the least N, then least energy.

The time-optimal solve on the coarsest grid proposes and seeds the least N for T
(:func:`_fixed_sample_time` says how "least" is certified). It depends neither on T nor on
``max_segments``, so a sweep over sample times computes it once::

    from dlqg_cli.optimize import coarse_time_optimal, optimize

    coarse = coarse_time_optimal(model, problem_at_any_T)    # once
    for T in sample_times:
        r = optimize(model, replace(problem_at_any_T, sample_time=T), coarse=coarse)

with results bit-identical to ``optimize(model, problem)``. A :class:`CoarseSolution` is a
small picklable record (for worker processes); :func:`optimize` refuses one made for a
problem that differs in any key the coarse solve reads; that the model is the same plant is
the caller's duty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from ..errors import ConfigError, NumericalError
from .engine import _Request
from .problem import OptimizeProblem, StartRecord, _Candidate
from .quadratic import _feasible_at, _run_fixed
from .starts import _coarsest, _time_fixed_N
from .transcription import (_NLP, _Context, _describe_violation, _overflow_error, _overflowed,
                            _terminal_tol)

# Problem keys the coarse solve does not read: the sample time and the N search's limit.
_T_KEYS = ("sample_time", "max_segments", "segments")


@dataclass(frozen=True, eq=False)
class CoarseSolution:
    """The time-optimal solution on the coarsest grid, shared by every sample time.

    Attributes
    ----------
    segments : int
        Its number of intervals ``Nc``.
    final_time : float
        Its time-optimal ``t_f*`` (proposes the least N for each T).
    v : ndarray, shape (Nc, m)
        Its input scaled by ``u_max``.
    x_scale : ndarray, shape (n,)
        The constraint scales of the search (used again by the feasibility solves).
    starts : list of StartRecord
        What its starts tried (copied into each result's ``starts``).
    key : tuple
        The problem keys it was computed for (all but ``sample_time``, ``max_segments``).
    """

    segments: int
    final_time: float
    v: NDArray
    x_scale: NDArray
    starts: list[StartRecord] = field(default_factory=list)
    key: tuple = ()


def _problem_key(model: Any, problem: OptimizeProblem) -> tuple:
    def plain(v: Any) -> Any:
        return tuple(np.asarray(v, dtype=float).ravel().tolist()) if isinstance(v, np.ndarray) else v

    return (type(model).__name__, int(model.n), int(model.m)) + tuple(
        (f.name, plain(getattr(problem, f.name))) for f in fields(problem) if f.name not in _T_KEYS)


def _solve_coarse(ctx: _Context) -> CoarseSolution:
    """Compute the coarse solution in ``ctx`` (sets ``ctx.x_scale``); raise if x_final is out of reach."""
    Nc = _coarsest(ctx)
    best, cands = _time_fixed_N(ctx, Nc)
    records = [c.record() for c in cands]
    if not best.feasible:
        if _overflowed(best.least_violation):
            raise _overflow_error(f"on {Nc} intervals")
        raise NumericalError(f"trajectory.x_final unreachable on {Nc} intervals at any final time: "
                             f"{_describe_violation(ctx, best.least_violation)}")
    v = best.z[:-1].reshape(Nc, ctx.m).copy()
    v.setflags(write=False)
    xs = np.array(ctx.x_scale, dtype=float)
    xs.setflags(write=False)
    return CoarseSolution(segments=Nc, final_time=float(best.t_f), v=v, x_scale=xs, starts=records,
                          key=_problem_key(ctx.model, ctx.problem))


def _use_coarse(ctx: _Context, coarse: CoarseSolution | None) -> CoarseSolution:
    """The coarse solution for this call: ``coarse`` checked against the problem, or a new one."""
    if coarse is None:
        return _solve_coarse(ctx)
    if coarse.key != _problem_key(ctx.model, ctx.problem):
        raise ValueError("coarse was computed for another problem (it must differ only in sample_time "
                         "and max_segments)")
    ctx.x_scale = np.array(coarse.x_scale, dtype=float)
    return coarse


def coarse_time_optimal(model: Any, problem: OptimizeProblem,
                        progress: Callable[[dict], None] | None = None) -> CoarseSolution:
    """The T-independent coarse solve of a fixed-sample-time problem, for reuse across sample times.

    Parameters
    ----------
    model : Model
        The plant.
    problem : OptimizeProblem
        A time-optimal problem with ``sample_time`` set (any T: it is not used).
    progress : callable, optional
        As for :func:`~dlqg_cli.optimize.optimize`.

    Returns
    -------
    CoarseSolution
        Pass it as ``optimize(model, problem_T, coarse=...)`` for any sample time T.

    Raises
    ------
    ConfigError
        The problem definition is inconsistent, or is not time-optimal with a sample time.
    NumericalError
        x_final is out of reach on the coarse grid at any final time (as optimize would say).
    """
    from ..blas import single_thread_blas
    from .solve import _load_solvers

    problem.validate(int(model.n), int(model.m))
    if problem.objective != "time" or problem.sample_time is None:
        raise ConfigError("a coarse solution serves the time-optimal objective with sample_time only",
                          key="trajectory.sample_time")
    _load_solvers()
    ctx = _Context(model, replace(problem), progress)
    with single_thread_blas(), np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _solve_coarse(ctx)


def _stretch(v: NDArray, N_from: int, t_from: float, N_to: int, t_to: float) -> NDArray:
    """An input (N_from, m) of duration t_from as a guess for N_to intervals of duration t_to:
    the same motion slowed down (input scaled by (t_from / t_to)^2, as for a double integrator)."""
    idx = np.minimum(((np.arange(N_to) + 0.5) * N_from / N_to).astype(int), N_from - 1)
    return np.clip(v[idx] * (t_from / t_to) ** 2, -1.0, 1.0)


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
    try:
        best, cands = _time_fixed_N(ctx, N)
    finally:
        ctx.x_scale = x_scale
    ctx.records += [c.record() for c in cands]
    if not best.converged:
        return False, v, viol, how
    t_opt = float(best.t_f)
    v_opt = best.z[:-1].reshape(N, ctx.m)
    if N * T < t_opt * (1.0 - _BOUNDARY_GAP):
        return False, v, viol, f"{how}; N T below the time-optimal t_f {t_opt:.17g} on {N} intervals"
    if N * T <= t_opt * (1.0 + _BOUNDARY_GAP):
        ev = ctx.engine.evaluate([_Request(v_opt * ctx.umax, N * T / (N * ctx.s))])[0]
        miss = np.abs(ev.x_end - ctx.xf)
        if np.all(miss <= _terminal_tol(ctx, ev.nodes)):
            scaled = float(np.max(miss / ctx.x_scale))
            return True, v_opt.ravel(), scaled, f"the time-optimal input on {N} intervals (t_f {t_opt:.17g})"
    ok, v2, viol2, _ = _feasible_at(ctx, N, N * T, [_stretch(v_opt, N, t_opt, N, N * T).ravel()])
    if ok or viol2 < viol:
        return ok, v2, viol2, f"least scaled terminal error {viol2:.3g} from the time-optimal input on {N} intervals"
    return False, v, viol, how


def _fixed_sample_time(ctx: _Context, coarse: Any = None) -> tuple[_Candidate, dict]:
    """Time-optimal at a fixed sample time T: the least N, then least energy.

    If an admissible input holds x_final at rest (time-invariant model), feasibility is
    monotone in N (arrive after N T, then hold); it need not be monotone in t_f for fixed N
    (every interval stretches), so ``N T >= t_f*(N)`` only proposes N. Each N is decided by
    the least terminal violation at t_f = N T from several starts (the time-optimal input
    slowed to N T, the neighbouring N's inputs resampled), feasible below ``_FEAS_TOL``.
    Monotone: the search walks down from the proposal while N-1 is feasible (or up until N
    is), and the result certifies N-1 infeasible; otherwise every N below the first feasible
    one is tested from 1 up. The certificate is relative to a local least-squares solver from
    those starts. ``coarse`` replaces the coarse solve.
    """
    P = ctx.problem
    T = float(P.sample_time)
    cs = _use_coarse(ctx, coarse)
    ctx.records += [replace(r) for r in cs.starts]
    Nc, t_star, v_star = cs.segments, cs.final_time, np.asarray(cs.v)
    monotone = _holds_x_final(ctx)
    tested: dict[int, tuple[bool, float]] = {}
    sols: dict[int, NDArray] = {}

    def feasible(N: int) -> bool:
        if N in tested:
            return tested[N][0]
        starts = [_stretch(v_star, Nc, t_star, N, N * T).ravel()]
        for k in (N + 1, N - 1):
            if k in sols:
                starts.append(_stretch(sols[k].reshape(k, ctx.m), k, k * T, N, N * T).ravel())
        ok, v, viol, its = _feasible_at(ctx, N, N * T, starts)
        how = f"least scaled terminal error {viol:.3g} from {len(starts)} starts"
        if not ok and N + 1 in tested and tested[N + 1][0]:
            ok, v, viol, how = _boundary(ctx, N, T, v, viol, how)
        tested[N] = (ok, viol)
        sols[N] = v
        ctx.records.append(StartRecord(kind="feasibility", segments=N, t_f=N * T, converged=ok,
                                       iterations=its, terminal_error=viol, message=how))
        return ok

    N = int(np.clip(math.ceil(t_star / T - 1e-9), 1, P.max_segments))
    if feasible(N):
        while N > 1 and feasible(N - 1):
            N -= 1
    else:
        while not feasible(N):
            if N >= P.max_segments:
                viol = tested[N][1]
                if not np.isfinite(viol):
                    raise _overflow_error(f"with sample_time {T:g} s on {N} intervals")
                raise NumericalError(
                    f"trajectory.x_final unreachable with sample_time {T:g} s within max_segments = "
                    f"{P.max_segments} (final time {P.max_segments * T:g} s; the time-optimal final time on "
                    f"{Nc} intervals is {t_star:.4g} s): least scaled terminal error {viol:.3g} with u at its "
                    "bounds")
            N += 1
    if not monotone:
        for k in range(1, N - 1):
            if feasible(k):
                N = k
                break
    # least energy among the feasible inputs on N intervals of T
    nlp = _NLP(ctx, N, t_f=N * T)
    w = 1.0 / max(float(sols[N] @ sols[N]), 1e-12)  # energy relative to the feasible start's

    def energy(z: NDArray, ev: Any = None) -> float:
        return float(w * (z @ z))

    def denergy(z: NDArray, ev: Any = None) -> NDArray:
        return 2.0 * w * z

    cand = _run_fixed(ctx, nlp, sols[N], energy, denergy, tag={"start": 0, "kind": "min-energy", "segments": N},
                      kind="min-energy")
    ctx.records.append(cand.record())
    cert = {"infeasible_below": N - 1 if N > 1 else None,
            "least_violation_below": tested.get(N - 1, (None, None))[1],
            "monotone_in_N": monotone, "tested": {k: bool(v[0]) for k, v in sorted(tested.items())},
            "time_optimal_estimate": t_star}
    return cand, cert
