"""The T-independent coarse solve of the fixed-sample-time problem, reusable across sample times.

A time-optimal problem with ``sample_time = T`` first solves the time-optimal
problem on the coarsest grid (:func:`~dlqg_cli.optimize.starts._time_fixed_N`
on ``Nc`` intervals); its t_f*, input and constraint scales propose and seed
the least N for T. Nothing of it depends on T (nor on ``max_segments``), so a
sweep over sample times can compute it once::

    from dlqg_cli.optimize import coarse_time_optimal, optimize

    coarse = coarse_time_optimal(model, problem_at_any_T)    # once
    for T in sample_times:
        r = optimize(model, replace(problem_at_any_T, sample_time=T), coarse=coarse)

and gets results bit-identical to ``optimize(model, problem)`` without it.
A :class:`CoarseSolution` is a small picklable record (it can be sent to
worker processes). :func:`optimize` refuses one made for a problem that
differs in any key the coarse solve depends on; the model must be the same
plant (same class, dimensions and parameters): that is the caller's duty.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from ..errors import NumericalError
from .problem import OptimizeProblem, StartRecord
from .starts import _coarsest, _time_fixed_N
from .transcription import _Context, _describe_violation, _overflow_error, _overflowed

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
        from ..errors import ConfigError

        raise ConfigError("a coarse solution serves the time-optimal objective with sample_time only",
                          key="trajectory.sample_time")
    _load_solvers()
    ctx = _Context(model, replace(problem), progress)
    with single_thread_blas(), np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return _solve_coarse(ctx)
