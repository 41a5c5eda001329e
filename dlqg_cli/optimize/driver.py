"""The entry point :func:`optimize`: dispatch on the objective, then the result.

It runs with one BLAS thread (:func:`~dlqg_cli.blas.single_thread_blas`): its matrices are
small, where OpenBLAS's pool costs more than it saves (41-variable least squares on a busy
2-core machine: 15x slower with it).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from ..blas import single_thread_blas
from ..errors import NumericalError
from ..integrate import integrate_zoh, node_times
from .problem import OptimizeProblem, OptimizeResult
from .quadratic import _QuadModel, _quadratic
from .sample_time import _fixed_sample_time
from .solve import _KKT_TOL
from .starts import _time_optimal
from .transcription import _Context, _terminal_tol

if TYPE_CHECKING:
    from ..models.base import Model


def optimize(model: Model, problem: OptimizeProblem,
             progress: Callable[[dict], None] | None = None) -> OptimizeResult:
    """Compute the ideal input-state response (docs/mathematics.md section 3).

    Parameters
    ----------
    model : Model
        The plant (:mod:`dlqg_cli.models`), vectorised over leading axes.
    problem : OptimizeProblem
        Validated here (:meth:`OptimizeProblem.validate`).
    progress : callable, optional
        Called from the calling thread with dicts such as ``{"start": 0, "kind": "bang-bang",
        "segments": 20, "phase": "optimize", "iteration": 7, "t_f": 1.41, "objective": ...,
        "violation": 3e-9}``.

    Returns
    -------
    OptimizeResult
        ``x_nodes`` recomputed by :func:`~dlqg_cli.integrate.integrate_zoh` from ``u`` and
        ``t_samples``. ``converged`` is False when a check fails (terminal error, state
        bounds, solver convergence, KKT certificate); the caller must not treat it as converged.

    Raises
    ------
    ConfigError
        The problem definition is inconsistent (the key is named).
    NumericalError
        ``x_final`` is unreachable (the message names the binding constraint and the
        terminal error left), or no start produced a finite trajectory.
    """
    t_start = time.perf_counter()
    problem.validate(int(model.n), int(model.m))
    P = problem
    ctx = _Context(model, P, progress, dynamics=_QuadModel(model, P) if P.objective == "quadratic" else None)
    # the time-optimal search on a fixed grid without state bounds needs numpy alone; the others import
    # scipy.optimize (L-BFGS-B, bounded least squares, ~0.5 s) now, outside single_thread_blas, so that
    # the libraries it brings keep the process's thread settings
    needs_scipy = not (P.objective == "time" and P.segments is not None and not ctx.bounded_states)
    if needs_scipy:
        import scipy.optimize  # noqa: F401
    info: dict[str, Any] = {"time_invariant": ctx.engine.time_invariant}
    with single_thread_blas(needs_scipy), np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if P.objective == "quadratic":
            best = _quadratic(ctx)
        elif P.segments is not None:
            best = _time_optimal(ctx, int(P.segments), f"with segments = {P.segments}")
        else:
            best, info["fixed_sample_time"] = _fixed_sample_time(ctx)
            if not best.feasible:
                raise NumericalError(f"trajectory.x_final: the least-energy solve on {best.N} intervals lost "
                                     f"feasibility ({best.terminal_error:.3g})")
    N = best.N
    U, h = best.nlp.unpack(best.z)
    t_f, objective = best.t_f, best.objective
    if P.objective == "time" and P.segments is not None:
        t_f = objective = N * ctx.s * h
    elif P.objective == "time":  # fixed T: the least N and the least energy
        objective = float(np.sum(U**2) * P.sample_time)
    t0 = float(P.initial_time)
    t_samples = t0 + t_f * (np.arange(N + 1) / N if ctx.fractions is None else ctx.fractions)
    t_samples[-1] = t0 + t_f
    energy = float(np.sum(U**2) * t_f / N) if ctx.fractions is None else float(np.sum(np.diff(t_samples) @ U**2))
    x_nodes = integrate_zoh(model.f, ctx.x0, U, t_samples, ctx.s)
    targeted = ctx.xf is not None and (P.objective == "time" or P.terminal_constraint)
    miss = np.abs(x_nodes[-1] - ctx.xf) if targeted else np.zeros(ctx.n)
    err = float(np.max(miss))
    tol = _terminal_tol(ctx, x_nodes) if targeted else np.full(ctx.n, P.terminal_tol)
    on_bound = np.abs(U) >= ctx.umax * (1 - 1e-6)
    bound_fraction = float(np.mean(on_bound.any(axis=1))) if np.all(np.isfinite(ctx.umax)) else 0.0
    converged = bool(best.converged) and bool(np.all(miss <= tol))
    if ctx.bounded_states:
        over = np.maximum(x_nodes - ctx.xmax, ctx.xmin - x_nodes)
        info["max_state_bound_violation"] = float(np.max(over, initial=-np.inf))
        converged = converged and not info["max_state_bound_violation"] > max(P.terminal_tol, 1e-9)
    info.update(kkt_residual=best.kkt, engine=dict(ctx.engine.stats))
    if converged:
        msg = f"converged: {best.kind}, {best.iterations} iterations, KKT residual {best.kkt:.1e}"
    else:
        msg = _not_converged_message(best, err, float(tol[int(np.argmax(miss - tol))]), P.terminal_tol,
                                     info.get("max_state_bound_violation"))
    return OptimizeResult(
        t_samples=t_samples, u=U, t_nodes=node_times(t_samples, ctx.s), x_nodes=x_nodes, objective=float(objective),
        final_time=float(t_f), sample_time=float(t_f / N), segments=N, converged=converged,
        iterations=int(sum(r.iterations for r in ctx.records)), max_terminal_error=err,
        solve_seconds=time.perf_counter() - t_start, starts=ctx.records, message=msg, substeps=ctx.s, energy=energy,
        bound_fraction=bound_fraction, info=info)


def _not_converged_message(best: Any, err: float, miss_tol: float, terminal_tol: float,
                           bound_violation: float | None) -> str:
    """Why a result is not converged, reasons first, the solver's words last and marked (a solver
    may call "optimal" a point that fails these checks)."""
    reasons = []
    if not err <= miss_tol:
        reasons.append(f"x_final missed by {err:.1e} (terminal_tol {miss_tol:g})")
    if bound_violation is not None and bound_violation > max(terminal_tol, 1e-9):
        reasons.append(f"a state bound violated by {bound_violation:.1e}")
    if not best.kkt <= _KKT_TOL:
        reasons.append(f"the end point is not a certified optimum (first-order KKT residual {best.kkt:.1e} "
                       f"> {_KKT_TOL:g})")
    if not reasons:
        reasons.append("the solver stopped before its convergence test passed")
    return f"NOT converged: {'; '.join(reasons)} [solver: {best.message}]"
