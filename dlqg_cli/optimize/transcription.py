"""The nonlinear program in scaled variables, and what every start of one solve shares.

``_NLP`` maps the solver's scaled unknowns z to the engine's (U, h) and gives the scaled constraints and their
Jacobians from an evaluation; ``_time_scale`` and ``_state_scale`` choose the scales of t_f and of the constraints.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from ..errors import NumericalError
from .engine import _Engine, _Eval, _Request
from .problem import OptimizeProblem, StartRecord


class _Context:
    """Everything the starts of one :func:`~dlqg_cli.optimize.optimize` call share: model, problem, engine, scales."""

    def __init__(self, model: Any, problem: OptimizeProblem, progress: Callable[[dict], None] | None,
                 dynamics: Any = None):
        """``dynamics`` is what the engine integrates, by default ``model``: the plant with
        extra states after its own (a quadrature of the running cost) starting at zero."""
        self.model, self.problem = model, problem
        self.emit = progress if progress is not None else (lambda event: None)  # the caller's callback, if any
        self.n, self.m, self.s = int(model.n), int(model.m), int(problem.substeps)
        self.x0 = np.asarray(problem.x_initial, dtype=float)
        self.xf = None if problem.x_final is None else np.asarray(problem.x_final, dtype=float)
        self.umax = np.asarray(problem.u_max, dtype=float)
        n = self.n
        self.xmin = np.full(n, -np.inf) if problem.x_min is None else np.asarray(problem.x_min, float)
        self.xmax = np.full(n, np.inf) if problem.x_max is None else np.asarray(problem.x_max, float)
        self.bounded_states = bool(np.isfinite(self.xmin).any() or np.isfinite(self.xmax).any())
        dynamics = model if dynamics is None else dynamics
        x0 = np.concatenate([self.x0, np.zeros(int(dynamics.n) - n)])
        steps = None if problem.segments is None else int(problem.segments) * self.s
        self.engine = _Engine(dynamics, x0, self.s, problem.initial_time, steps)
        # aperiodic instants of the grid on segments = N (the result's); fractions within 1e-12 of k / N (round-off
        # of instants written by hand or by linspace) are the equidistant grid itself, giving its result bit for bit
        f = problem.sample_fractions
        self.fractions = None if f is None or np.max(np.abs(f - np.arange(f.size) / (f.size - 1))) <= 1e-12 else f
        if self.fractions is not None:
            self.engine.weights[f.size - 1] = (f.size - 1) * np.diff(f)
        self.records: list[StartRecord] = []
        self.x_scale = np.ones(n)
        self.names = tuple(getattr(model, "state_names", tuple(f"x{i + 1}" for i in range(n))))
        self.units = tuple(getattr(model, "state_units", ("",) * n))


class _NLP:
    """The program on N intervals in scaled unknowns z, with ``u = v u_scale``.

    Free final time (``t_ref`` given): z = (v.ravel(), tau), ``t_f = tau t_ref``, objective tau. Fixed final time
    (``t_f`` given): z = v.ravel(); the objective is the caller's. Constraints: ``x(t_f) = x_final`` when
    ``terminal`` (scaled by ``ctx.x_scale``; the engine's states may carry a quadrature after the plant's n), and
    the state bounds at every integration node (``brows``: state, sign, bound)."""

    def __init__(self, ctx: _Context, N: int, *, t_ref: float | None = None, t_f: float | None = None,
                 u_scale: NDArray | None = None, terminal: bool = True):
        self.ctx, self.N, self.nv = ctx, N, N * ctx.m
        self.u_scale = ctx.umax if u_scale is None else np.asarray(u_scale, dtype=float)
        self.terminal, self.free_time = terminal, t_f is None
        bound = np.tile(ctx.umax / self.u_scale, N)
        self.col = np.tile(self.u_scale, N)  # d w / d z for w = (U, h)
        self.lo, self.hi = -bound, bound
        if self.free_time:
            self.t_ref = float(t_ref)
            self.col = np.concatenate([self.col, [self.t_ref / (N * ctx.s)]])
            self.lo, self.hi = np.concatenate([self.lo, [1e-6]]), np.concatenate([self.hi, [np.inf]])
        else:
            self.T_f, self.h = float(t_f), float(t_f) / (N * ctx.s)
        self.nz = self.col.size
        self.cols = slice(None, self.nz)  # fixed final time: the step-length column of w is no unknown
        self.brows = [(i, sg, b) for i in range(ctx.n)
                      for sg, b in ((-1.0, ctx.xmax[i]), (1.0, ctx.xmin[i])) if np.isfinite(b)]

    def unpack(self, z: NDArray) -> tuple[NDArray, float]:
        U = z[: self.nv].reshape(self.N, self.ctx.m) * self.u_scale
        return U, float(z[-1] * self.t_ref / (self.N * self.ctx.s)) if self.free_time else self.h

    def t_f(self, z: NDArray) -> float:
        return float(z[-1] * self.t_ref) if self.free_time else self.T_f

    def objective(self, z: NDArray, ev: _Eval | None = None) -> float:
        """The scaled final time (free final time only)."""
        return float(z[-1])

    def gradient(self, z: NDArray, ev: _Eval | None = None) -> NDArray:
        return np.append(np.zeros(np.size(z) - 1), 1.0)

    def ceq(self, ev: _Eval) -> NDArray:
        return (ev.x_end[: self.ctx.n] - self.ctx.xf) / self.ctx.x_scale if self.terminal else np.zeros(0)

    def jeq(self, ev: _Eval, z: NDArray | None = None) -> NDArray:
        if not self.terminal:
            return np.zeros((0, self.nz))
        return ev.S_end[: self.ctx.n, self.cols] * self.col[None, :] / self.ctx.x_scale[:, None]

    def cin(self, ev: _Eval, z: NDArray | None = None) -> NDArray:
        """The state bounds (>= 0), scaled."""
        rows = [sg * (ev.nodes[1:, i] - b) / self.ctx.x_scale[i] for i, sg, b in self.brows]
        return np.concatenate([np.zeros(0), *rows])  # no state bounds: no rows

    def jin(self, ev: _Eval, z: NDArray | None = None) -> NDArray:
        rows = [sg * ev.S_nodes[1:, i, self.cols] * self.col[None, :] / self.ctx.x_scale[i] for i, sg, b in self.brows]
        return np.concatenate([np.zeros((0, self.nz)), *rows])  # no state bounds: (0, nz)


class _Point:
    """A start's cache on ``nlp``: its last evaluation and its last with sensitivities (with state bounds, of
    every node), by z, so that a solver asking twice for one point pays once (and for the sensitivities only, later)."""

    def __init__(self, ctx: _Context, nlp: Any):
        self.evaluate, self.unpack, self.nodes = ctx.engine.evaluate, nlp.unpack, ctx.bounded_states
        self.last: tuple[bytes, _Eval] | None = None  # (z.tobytes(), its evaluation)
        self.ref: tuple[bytes, _Eval] | None = None  # the last with sensitivities

    def at(self, z: NDArray, jac: bool) -> _Eval:
        z = np.asarray(z, dtype=float)
        key, known = z.tobytes(), None
        for hit in (self.last, self.ref):
            if hit is not None and hit[0] == key:
                ev = hit[1]
                if not jac or (ev.S_end is not None and (not self.nodes or ev.S_nodes is not None)):
                    return ev
                known = ev
        ev = self.evaluate([_Request(*self.unpack(z), jac=jac, nodes=jac and self.nodes, known=known)])[0]
        if not np.all(np.isfinite(ev.nodes)):
            raise _NonFinite()
        self.last = (key, ev)
        if ev.S_end is not None:
            self.ref = (key, ev)
        return ev


class _NonFinite(Exception):
    """The trajectory left the range of floating point numbers."""


def _unreachable(ctx: _Context, where: str, err: NDArray | None, before: str = "", after: str = "") -> NumericalError:
    """x_final unreachable ``where``: the largest terminal error ``err`` (state units) between ``before`` and
    ``after``. Without a finite ``err`` (every trajectory overflowed) reachability is undecided, so the
    message then never says "unreachable" (nor shows a NaN)."""
    if err is None or not np.all(np.isfinite(err)):
        return NumericalError(f"trajectory.x_final: no finite trajectory {where}: every start left the "
                              "floating-point range, also when retried at shorter final times, so whether "
                              "x_final is reachable is undecided; try a smaller trajectory.u_max or other "
                              "trajectory.segments")
    i = int(np.argmax(np.abs(err)))
    unit = f" {ctx.units[i]}" if ctx.units[i] else ""
    largest = f"terminal error {abs(err[i]):.3g}{unit} in {ctx.names[i]}"
    return NumericalError(f"trajectory.x_final unreachable {where}: {before}{largest}{after}")


# Relative round-off of a terminal state: the RK4 map and the solve reach x_final only to a
# few hundred ulps of the state's magnitude (the double integrator over 1e9 ends 1.5e-14
# relative off), so a terminal error below this is no miss, however large the target.
_ROUNDOFF = 1e-13


def _terminal_tol(ctx: _Context, nodes: NDArray) -> NDArray:
    """Per-state accepted terminal error, shape (n,): ``terminal_tol``, raised to the
    round-off ``_ROUNDOFF * max_k |x_k|`` of the trajectory ``nodes`` (shape (K, >= n)) and of x_final."""
    size = np.maximum(np.max(np.abs(nodes[:, : ctx.n]), axis=0, initial=0.0), np.abs(ctx.xf))
    return np.maximum(float(ctx.problem.terminal_tol), _ROUNDOFF * np.where(np.isfinite(size), size, 0.0))


def _rk4_time_limit(ctx: _Context, N: int) -> float:
    """Longest final time on N intervals at which the RK4 map still resolves the free dynamics: ``N s / rho``,
    ``rho`` the largest spectral radius of ``dfdx`` at x_initial and x_final (zero input), so that ``h rho <= 1``
    (RK4's stability limit is about 2.8). Beyond it the map grows without bound (a 4.4 rad/s pendulum on 5 x 10
    steps past t = 30 s) and scales taken there are meaningless. ``inf`` when ``rho`` is zero (a double integrator)."""
    rho = 0.0
    for x in (ctx.x0, ctx.xf):
        try:
            A = np.asarray(ctx.model.dfdx(x, np.zeros(ctx.m), float(ctx.problem.initial_time)), dtype=float)
            rho = max(rho, float(np.max(np.abs(np.linalg.eigvals(A)))))
        except (ValueError, np.linalg.LinAlgError):  # a non-finite Jacobian: no limit known here
            pass
    return N * ctx.s / rho if rho > 0 and np.isfinite(rho) else math.inf


def _time_scale(ctx: _Context, N: int) -> tuple[float, NDArray]:
    """A slow-but-feasible final time from the linearisation along the free motion: the minimum-norm input steering
    the *linearised* map to x_final scales like ``t^-2`` for mechanical systems, and the returned t puts its peak on
    the bound (1.2 times the optimal t_f of a double integrator). Returns (t, v), ``v`` that input / u_max."""
    t_max = _rk4_time_limit(ctx, N)
    t, v = min(1.0, t_max), np.zeros(N * ctx.m)
    for _ in range(12):
        ev = ctx.engine.evaluate([_Request(np.zeros((N, ctx.m)), t / (N * ctx.s), jac=True)])[0]
        r = ctx.xf - ev.x_end
        G = ev.S_end[:, : N * ctx.m] * np.tile(ctx.umax, N)  # d x_end / d v
        if not (np.all(np.isfinite(G)) and np.all(np.isfinite(r))):
            t *= 0.5
            continue
        # rows scaled by what is asked of them, or by what one interval of full input does
        scale = np.maximum(np.maximum(np.abs(ctx.xf - ctx.x0), np.max(np.abs(G), axis=1) / N), 1e-300)
        # degenerate only if the free motion itself ends at x_final: judged against how far
        # the states move, never against G (which explodes where RK4 steps are unstable)
        if np.all(np.abs(r) <= 1e-12 * np.maximum(np.abs(ctx.xf - ctx.x0), np.abs(ev.x_end - ctx.x0))):
            raise NumericalError("trajectory.x_final: the free motion (zero input) already ends at x_final; "
                                 "the time-optimal problem is degenerate")
        v, *_ = np.linalg.lstsq(G / scale[:, None], r / scale, rcond=None)
        p = float(np.max(np.abs(v)))
        if not np.isfinite(p) or p == 0.0 or abs(p - 1.0) < 0.02 or (p > 1.0 and t >= t_max):
            break
        t = min(t * float(np.clip(np.sqrt(p), 0.2, 5.0)), t_max)
    return t, v


def _state_scale(ctx: _Context, N: int, t: float, v: NDArray, u_unit: NDArray | None = None) -> NDArray:
    """Per-state scale of the constraints: the largest excursion from x_initial over probing
    inputs on [0, t] (``v``, and each input alone accelerating then decelerating at its bound,
    or at ``u_unit``), at least ``|x_final - x_initial|``."""
    m, n = ctx.m, ctx.n
    unit = ctx.umax if u_unit is None else u_unit
    sign = np.where(np.arange(N) + 0.5 < N / 2, 1.0, -1.0)  # accelerating, then decelerating
    alone = [np.where(np.arange(m) == i, sign[:, None], 0.0) for i in range(m)]  # input i at its bound, the rest 0
    probes = [np.clip(v, -1, 1).reshape(N, m)] + alone
    exc = np.zeros(n)
    for ev in ctx.engine.evaluate([_Request(w * unit, t / (N * ctx.s)) for w in probes]):
        if np.all(np.isfinite(ev.nodes)):
            exc = np.maximum(exc, np.abs(ev.nodes[:, :n] - ctx.x0).max(axis=0))
    scale = np.maximum(np.abs(ctx.xf - ctx.x0), exc) if ctx.xf is not None else exc
    return np.maximum(scale, 1e-9 * scale.max() if scale.max() > 0 else 1.0)  # no state scaled by zero
