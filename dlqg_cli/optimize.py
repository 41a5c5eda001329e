"""optimize: the ideal input-state response under a piecewise-constant input (SPEC section 3).

The optimal control problem is transcribed by *control parameterisation*
(Teo et al.): the unknowns are the held inputs ``u_0 .. u_{N-1}`` and, for
free final time, ``t_f``. The state is never an unknown of the nonlinear
program: it is the exact output of the shared fixed-step RK4 map of
:mod:`dlqg_cli.integrate` (``substeps`` steps of length ``h = t_f / (N s)``
per sampling interval), so integrating the returned input with
:func:`~dlqg_cli.integrate.integrate_zoh` reproduces the returned states to
round-off.

Three problems are solved (SPEC section 3):

``time``, fixed ``segments`` N
    minimise ``t_f`` subject to ``|u_i| <= u_max_i``, ``x(t_f) = x_final`` and
    optional state bounds at every integration node; ``T = t_f / N`` is an
    output.
``time``, fixed ``sample_time`` T
    the least N for which ``x_final`` is reachable in ``N T``, then among the
    feasible inputs on that grid the one of least control energy
    ``sum_k |u_k|^2 T``. See :func:`_fixed_sample_time` for how "least" is
    certified.
``quadratic``, fixed ``final_time``
    minimise ``Psi + int_0^{t_f} L dt`` with
    ``Psi = (x(t_f) - x_T)' Fx (x(t_f) - x_T)`` (``x_T = x_final`` when given,
    else ``x_ref``) and ``L = (x - x_ref)' Qx (x - x_ref) + (u - u_ref)' Ru (u - u_ref)``
    (``x_ref`` defaults to ``x_final`` if given, else 0; ``u_ref`` to 0)
    (no factors 1/2), optionally subject to ``x(t_f) = x_final``. The integral
    is the RK4 quadrature of ``L`` appended to the state as an extra component
    (:class:`_QuadModel`): the same stages and steps as the state, fourth-order
    accurate, and for a linear plant exactly quadratic in the inputs.

Numerical method
----------------
*Exact derivatives of the discrete map.* The Jacobians of one RK4 step with
respect to its start state, its held input and its step length ``h`` are
assembled from ``model.dfdx`` and ``model.dfdu`` evaluated at the four RK4
stage points (forward differentiation of the discrete scheme itself, not of
the ODE), so the gradients are those of the computed map to round-off.
``t_f`` enters only through ``h = t_f / (N s)``. Sensitivities are
propagated for all inputs at once, interval by interval (the sensitivity of
x_{j+1} to u_k exists only for j >= k), vectorised over intervals.

*Parallel-in-time evaluation.* Python overhead per model call, not
arithmetic, dominates: a sequential pass is ``4 N s`` calls of ``model.f``.
For a time-invariant model all ``N s`` RK4 steps are taken *at once* from
guessed node states (4 batched calls of ``model.f``) and the continuity
equations ``y_{l+1} = step(y_l)`` are solved by Newton's method, whose
correction ``dy_{l+1} = A_l dy_l + defect_l`` is solved by recursive doubling
(:func:`_affine_scan`). The guess is the previous trajectory advanced by its
exact sensitivities, so near a solution one or two sweeps reach round-off
(relative defect 1e-13); far from feasibility the defect accepted follows
the constraint violation (inexact Newton, :meth:`_Point.relax`); a member
that does not converge is retried by a homotopy from its reference or
integrated sequentially. Final results are always recomputed with
:func:`~dlqg_cli.integrate.integrate_zoh`. Time-varying models (``f`` that
depends on ``t``; probed) are integrated sequentially.

*Solver.* scipy's SLSQP with the exact Jacobians; inputs scaled to
``v = u / u_max``, t_f and the constraints to order one. SLSQP's BFGS
Hessian finds the active set but then creeps; an active-set Newton step on
the KKT conditions with a finite-difference Hessian of the Lagrangian (from
exact Jacobians, :func:`_newton_kkt`) finishes to round-off, and the result
counts as converged only if a bounded least-squares fit of the multipliers
leaves a relative KKT residual below ``_KKT_TOL`` (:func:`_kkt_residual`).
Feasibility problems (reachability at a fixed t_f) use a projected
Levenberg-Marquardt method (:func:`_least_violation`).

*Robust time-optimal search.* See :func:`_time_fixed_N`: several starts on a
coarse grid (bang-bang guesses, a continuation in t_f, random bang-bang
guesses), solved in lock-step so that their model evaluations are batched
(:class:`_Lockstep`), then each distinct coarse optimum carried to the
requested grid through its switching structure. Every start is recorded in
``OptimizeResult.starts``.

*BLAS threads.* optimize() runs with one BLAS thread (see
:func:`_single_thread_blas`, threadpoolctl); every matrix here is small and OpenBLAS's pool
made SLSQP's own linear algebra 15x slower on a busy 2-core machine.

Convergence and failure
-----------------------
:func:`optimize` *raises* :class:`~dlqg_cli.errors.NumericalError` when the
target is unreachable (no start reaches ``x_final``; the message names the
binding constraint and the terminal error left). A run that reaches
``x_final`` to ``terminal_tol`` but whose optimiser did not report
convergence is *returned* with ``converged=False`` and an explanatory
``message``: the CLI must refuse to write it as a converged artifact.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize as _sopt

from .errors import ConfigError, NumericalError
from .integrate import DEFAULT_SUBSTEPS, integrate_zoh, node_times, rk4_stages

__all__ = [
    "OptimizeProblem",
    "OptimizeResult",
    "StartRecord",
    "optimize",
    "CONFIG_KEYS",
]

#: Config key of every :class:`OptimizeProblem` field, used in error messages.
#: The config module may pass another ``section`` to :meth:`OptimizeProblem.validate`.
CONFIG_KEYS: dict[str, str] = {
    name: name
    for name in (
        "objective", "x_initial", "x_final", "u_max", "segments", "sample_time",
        "final_time", "initial_time", "substeps", "x_min", "x_max", "max_segments",
        "starts", "seed", "terminal_tol", "optimality_tol", "max_iterations",
        "Qx", "Ru", "Fx", "x_ref", "u_ref", "terminal_constraint",
    )
}

_RK4_WEIGHTS = (1.0, 2.0, 2.0, 1.0)
_STAGE_C = (0.0, 0.5, 0.5, 1.0)  # stage time offsets in units of h


# =============================================================================
# Problem and result
# =============================================================================


def _vec(value: ArrayLike | None, fill: float | None = None, size: int | None = None) -> NDArray | None:
    if value is None:
        if fill is None:
            return None
        return np.full(size or 0, fill)
    a = np.array(value, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class OptimizeProblem:
    """The optimisation problem of SPEC section 3 (all quantities in model units).

    Arrays are stored as read-only float arrays. Instances compare by identity.

    Attributes
    ----------
    objective : {"time", "quadratic"}
        Time-optimal (free final time) or fixed final time with quadratic cost.
    x_initial : ndarray, shape (n,)
        ``x(t_0)``.
    x_final : ndarray, shape (n,), optional
        Target ``x(t_f)``; required for ``"time"`` and for a terminal constraint.
    u_max : ndarray, shape (m,)
        Symmetric input bounds ``|u_i| <= u_max_i``, all ``> 0``; ``inf`` allowed
        for ``"quadratic"``.
    segments : int, optional
        Number N of sampling intervals (fixed-N time-optimal, or quadratic).
    sample_time : float, optional
        Sample time T (fixed-T time-optimal, or quadratic with ``N = final_time / T``).
        Exactly one of ``segments`` and ``sample_time`` must be set.
    final_time : float, optional
        Duration ``t_f - t_0`` of the quadratic problem (must be None for ``"time"``).
    initial_time : float
        ``t_0`` (only matters for time-varying models).
    substeps : int
        RK4 steps per sampling interval.
    x_min, x_max : ndarray, shape (n,), optional
        State bounds enforced at every integration node; ``-inf``/``inf`` entries
        (or None) mean unbounded.
    max_segments : int
        Largest N the fixed-T search may use.
    starts : int
        Number of starts of the time-optimal search (>= 1), in this order:
        ``bang-bang``, ``bang-bang-mirrored`` (when m >= 2), ``continuation``,
        then seeded ``random-k`` bang-bang guesses.
    seed : int
        Seed of the random starts.
    terminal_tol : float
        Largest accepted ``max |x(t_f) - x_final|`` (state units) of the exact
        sequential RK4 map (the solver reaches ~1e-14; this only classifies).
    optimality_tol : float
        SLSQP's ``ftol`` on the scaled problem.
    max_iterations : int
        Iteration limit of each solver call.
    Qx, Ru, Fx : ndarray, shapes (n, n), (m, m), (n, n), optional
        Symmetric positive semidefinite weights of the quadratic cost (default
        zero); flat arrays are diagonals. ``Ru`` must be positive definite
        when some input bound is infinite.
    x_ref, u_ref : ndarray, shapes (n,), (m,), optional
        References of the quadratic cost (default: ``x_final`` if given, else
        zero; zero).
    terminal_constraint : bool
        Quadratic problem: impose ``x(t_f) = x_final`` exactly.
    """

    objective: str
    x_initial: NDArray
    x_final: NDArray | None = None
    u_max: NDArray | None = None
    segments: int | None = None
    sample_time: float | None = None
    final_time: float | None = None
    initial_time: float = 0.0
    substeps: int = DEFAULT_SUBSTEPS
    x_min: NDArray | None = None
    x_max: NDArray | None = None
    max_segments: int = 200
    starts: int = 3
    seed: int = 0
    terminal_tol: float = 1e-9
    optimality_tol: float = 1e-10
    max_iterations: int = 300
    Qx: NDArray | None = None
    Ru: NDArray | None = None
    Fx: NDArray | None = None
    x_ref: NDArray | None = None
    u_ref: NDArray | None = None
    terminal_constraint: bool = False

    def __post_init__(self) -> None:
        for name in ("x_initial", "x_final", "u_max", "x_min", "x_max", "x_ref", "u_ref"):
            object.__setattr__(self, name, _vec(getattr(self, name)))
        for name in ("Qx", "Ru", "Fx"):
            v = getattr(self, name)
            if v is not None:
                a = np.array(v, dtype=float)
                if a.ndim == 1:
                    a = np.diag(a)
                a.setflags(write=False)
                object.__setattr__(self, name, a)

    # ------------------------------------------------------------------------
    def validate(self, n: int, m: int, section: str = "trajectory") -> None:
        """Check the definition against a model with ``n`` states and ``m`` inputs.

        Raises
        ------
        ConfigError
            Naming the offending key as ``"<section>.<field>"``.
        """

        def bad(name: str, msg: str) -> ConfigError:
            return ConfigError(msg, key=f"{section}.{CONFIG_KEYS[name]}" if section else CONFIG_KEYS[name])

        def shape(name: str, value: NDArray | None, want: tuple[int, ...]) -> None:
            if value is not None and value.shape != want:
                raise bad(name, f"expected shape {want}, got {value.shape}")

        def finite(name: str, value: NDArray | None) -> None:
            if value is not None and not np.all(np.isfinite(value)):
                raise bad(name, "must be finite")

        if self.objective not in ("time", "quadratic"):
            raise bad("objective", f"must be 'time' or 'quadratic', got {self.objective!r}")
        if self.x_initial is None:
            raise bad("x_initial", "is required")
        shape("x_initial", self.x_initial, (n,))
        finite("x_initial", self.x_initial)
        shape("x_final", self.x_final, (n,))
        finite("x_final", self.x_final)
        if self.u_max is None:
            raise bad("u_max", "is required")
        shape("u_max", self.u_max, (m,))
        if np.any(np.isnan(self.u_max)) or np.any(self.u_max <= 0):
            raise bad("u_max", f"every bound must be > 0, got {self.u_max.tolist()}")
        if self.segments is not None and self.sample_time is not None:
            raise bad("segments", "set either segments or sample_time, not both")
        if self.segments is not None:
            if int(self.segments) != self.segments or self.segments < 1:
                raise bad("segments", f"must be an integer >= 1, got {self.segments!r}")
        if self.sample_time is not None:
            if not (np.isfinite(self.sample_time) and self.sample_time > 0):
                raise bad("sample_time", f"must be > 0, got {self.sample_time!r}")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise bad("substeps", f"must be an integer >= 1, got {self.substeps!r}")
        if int(self.max_segments) != self.max_segments or self.max_segments < 1:
            raise bad("max_segments", f"must be an integer >= 1, got {self.max_segments!r}")
        if int(self.starts) != self.starts or self.starts < 1:
            raise bad("starts", f"must be an integer >= 1, got {self.starts!r}")
        for name in ("terminal_tol", "optimality_tol"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise bad(name, f"must be > 0, got {v!r}")
        if int(self.max_iterations) != self.max_iterations or self.max_iterations < 1:
            raise bad("max_iterations", f"must be an integer >= 1, got {self.max_iterations!r}")
        shape("x_min", self.x_min, (n,))
        shape("x_max", self.x_max, (n,))
        lo = self.x_min if self.x_min is not None else np.full(n, -np.inf)
        hi = self.x_max if self.x_max is not None else np.full(n, np.inf)
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
            raise bad("x_min", "state bounds must not be NaN")
        if np.any(lo > hi):  # as config.py: lo == hi pins a state
            raise bad("x_min", f"x_min must be <= x_max componentwise, got {lo.tolist()} and {hi.tolist()}")
        if self.x_initial is not None and (np.any(self.x_initial < lo) or np.any(self.x_initial > hi)):
            raise bad("x_initial", "violates the state bounds x_min/x_max")
        if self.x_final is not None and (np.any(self.x_final < lo) or np.any(self.x_final > hi)):
            raise bad("x_final", "violates the state bounds x_min/x_max")

        if self.objective == "time":
            if self.x_final is None:
                raise bad("x_final", "is required for the time-optimal objective")
            if not np.all(np.isfinite(self.u_max)):
                raise bad("u_max", "time-optimal control needs finite input bounds")
            if self.segments is None and self.sample_time is None:
                raise bad("segments", "the time-optimal objective needs segments or sample_time")
            if self.final_time is not None:
                raise bad("final_time", "must not be set for the time-optimal objective (t_f is the unknown)")
            if self.segments is None and self.sample_time is not None and self.max_segments < 1:
                raise bad("max_segments", "must be >= 1")
        else:
            if self.final_time is None:
                raise bad("final_time", "is required for the quadratic objective")
            if not (np.isfinite(self.final_time) and self.final_time > 0):
                raise bad("final_time", f"must be > 0, got {self.final_time!r}")
            if self.segments is None and self.sample_time is None:
                raise bad("segments", "the quadratic objective needs segments or sample_time")
            if self.sample_time is not None:
                ratio = self.final_time / self.sample_time
                if not np.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
                    raise bad("sample_time", f"final_time {self.final_time} is not a whole number of "
                                             f"sample times {self.sample_time}")
            if self.terminal_constraint and self.x_final is None:
                raise bad("x_final", "is required when terminal_constraint is true")
            shape("Qx", self.Qx, (n, n))
            shape("Ru", self.Ru, (m, m))
            shape("Fx", self.Fx, (n, n))
            shape("x_ref", self.x_ref, (n,))
            shape("u_ref", self.u_ref, (m,))
            for name in ("Qx", "Ru", "Fx", "x_ref", "u_ref"):
                finite(name, getattr(self, name))
            for name in ("Qx", "Ru", "Fx"):
                W = getattr(self, name)
                if W is not None:
                    if not np.allclose(W, W.T, rtol=1e-12, atol=1e-14 * np.abs(W).max(initial=0)):
                        raise bad(name, "must be symmetric")
                    if np.linalg.eigvalsh(W).min() < -1e-12 * max(1.0, np.abs(W).max()):
                        raise bad(name, "must be positive semidefinite")
            Ru = self.Ru if self.Ru is not None else np.zeros((m, m))
            if not np.all(np.isfinite(self.u_max)) and np.linalg.eigvalsh(Ru).min() <= 0:
                raise bad("Ru", "must be positive definite when some input is unbounded")


@dataclass
class StartRecord:
    """What one start of the search tried and found.

    Attributes
    ----------
    kind : str
        ``"min-energy"``, ``"bang-bang"``, ``"bang-bang-mirrored"``, ``"random"``,
        ``"refined"`` (a coarse-grid solution repeated on the finer grid) ...
    segments : int
        N of the grid this record is about.
    t_f : float
        Final time found (NaN if the start failed).
    objective : float
        Objective value found (``t_f`` or the quadratic cost; NaN if failed).
    converged : bool
        The solver reported convergence and the terminal error is within tolerance.
    iterations : int
        Solver iterations (feasibility phase plus optimisation).
    terminal_error : float
        ``max |x(t_f) - x_final|`` of the start's result (NaN if no target).
    message : str
        The solver's message.
    """

    kind: str
    segments: int
    t_f: float = math.nan
    objective: float = math.nan
    converged: bool = False
    iterations: int = 0
    terminal_error: float = math.nan
    message: str = ""

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class OptimizeResult:
    """The ideal input-state response.

    Attributes
    ----------
    t_samples : ndarray, shape (N+1,)
        Sampling instants ``t_0 .. t_N = t_f``.
    u : ndarray, shape (N, m)
        Held inputs.
    t_nodes : ndarray, shape (N*s+1,)
        Integration node times (:func:`~dlqg_cli.integrate.node_times`).
    x_nodes : ndarray, shape (N*s+1, n)
        ``integrate_zoh(model.f, x_initial, u, t_samples, s)``.
    objective : float
        ``t_f - t_0`` (time-optimal) or the quadratic cost, or for fixed T the
        control energy ``sum_k |u_k|^2 T``.
    final_time : float
        ``t_f - t_0``.
    sample_time : float
        ``t_f / N``-style sample time (the grid is equidistant).
    segments : int
        N.
    converged : bool
        True when the optimiser reported convergence and the terminal error
        (if any) is within ``terminal_tol``.
    iterations : int
        Total solver iterations over all starts and phases.
    max_terminal_error : float
        ``max |x_nodes[-1] - x_final|`` (0 when there is no target).
    solve_seconds : float
        Wall time of :func:`optimize`.
    starts : list of StartRecord
        What each start tried.
    message : str
        Human-readable summary.
    substeps : int
        RK4 steps per interval.
    energy : float
        ``sum_k |u_k|^2 T``.
    bound_fraction : float
        Fraction of intervals on which at least one input is on its bound
        (to 1e-6 relative).
    """

    t_samples: NDArray
    u: NDArray
    t_nodes: NDArray
    x_nodes: NDArray
    objective: float
    final_time: float
    sample_time: float
    segments: int
    converged: bool
    iterations: int
    max_terminal_error: float
    solve_seconds: float
    starts: list[StartRecord]
    message: str
    substeps: int = DEFAULT_SUBSTEPS
    energy: float = math.nan
    bound_fraction: float = math.nan
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def x_samples(self) -> NDArray:
        """States at the sampling instants, shape (N+1, n)."""
        return self.x_nodes[:: self.substeps]



# =============================================================================
# The discrete RK4 map, batched over problems and steps, with exact derivatives
# =============================================================================
#
# Layout: B members (problems evaluated together), N intervals, s substeps,
# L = N s RK4 steps, W = N m + 1 parameters w = (U.ravel(), h). Node arrays
# are (B, L+1, n); stage points and slopes are (4, B, L, n) (stage axis first
# so that each stage's Jacobians are contiguous for matmul).


def _probe_time_invariance(model: Any) -> bool:
    """Whether ``model.f`` ignores ``t`` (an explicit ``time_invariant`` attribute wins).

    The probe evaluates ``f`` at random points at four times and compares the
    results bit for bit.
    """
    flag = getattr(model, "time_invariant", None)
    if flag is not None:
        return bool(flag)
    rng = np.random.default_rng(12345)
    x = rng.standard_normal((3, model.n)) * 0.3
    u = rng.standard_normal((3, model.m)) * 0.3
    f0 = np.asarray(model.f(x, u, 0.0))
    for t in (0.7390851332, -3.14159, 123.456):
        if not np.array_equal(np.asarray(model.f(x, u, t)), f0):
            return False
    return True


def _mv(M: NDArray, v: NDArray) -> NDArray:
    """Batched matrix-vector product ``M @ v`` over leading axes."""
    return np.einsum("...ij,...j->...i", M, v)


def _affine_scan(A: NDArray, d: NDArray) -> NDArray:
    """Solve ``y_l = A_l y_{l-1} + d_l`` (``y_{-1} = 0``) for all l by recursive doubling.

    A (B,L,n,n), d (B,L,n) -> y (B,L,n) in ceil(log2 L) batched rounds.
    """
    A = A.copy()
    y = d.copy()
    L = y.shape[1]
    off = 1
    while off < L:
        y[:, off:] = y[:, off:] + _mv(A[:, off:], y[:, :-off])
        if 2 * off < L:
            A[:, off:] = A[:, off:] @ A[:, :-off]
        off *= 2
    return y


@dataclass
class _Eval:
    """One member's trajectory for one (U, h), with derivatives once requested."""

    U: NDArray  # (N, m)
    h: float
    nodes: NDArray  # (L+1, n)
    stages: NDArray  # (4, L, n)
    ks: NDArray  # (4, L, n)
    S: NDArray | None = None  # (N+1, n, W): sample states w.r.t. w
    pre: tuple[NDArray, NDArray, NDArray] | None = None  # inner-node maps (N,s,...)
    S_nodes: NDArray | None = None  # (L+1, n, W)
    sequential: bool = False
    tol: float = 0.0  # relative continuity defect of the nodes (0: sequential, exact)

    @property
    def x_end(self) -> NDArray:
        return self.nodes[-1]

    def samples(self, s: int) -> NDArray:
        return self.nodes[::s]


@dataclass
class _Request:
    traj: "_Traj"
    U: NDArray
    h: float
    jac: bool = False
    nodes: bool = False
    sequential: bool = False
    tol: float | None = None  # accepted relative continuity defect (None: round-off)


class _Traj:
    """Per-start memory: the last evaluation (a cache) and the last one with
    sensitivities (the reference from which the next trajectory is predicted)."""

    def __init__(self, seed: NDArray | None = None) -> None:
        self.last: _Eval | None = None
        self.ref: _Eval | None = None
        self.seed = seed  # a guess of the nodes for the first evaluation

    def cached(self, U: NDArray, h: float, tol: float) -> _Eval | None:
        for e in (self.last, self.ref):
            if (e is not None and e.h == h and e.U.shape == U.shape and e.tol <= tol
                    and np.array_equal(e.U, U)):
                return e
        return None

    def predict(self, U: NDArray, h: float, s: int) -> NDArray | None:
        """First-order prediction of the nodes from the reference, else the last nodes."""
        r = self.ref
        if r is None or r.U.shape != U.shape:
            if self.last is not None and self.last.U.shape == U.shape:
                return self.last.nodes
            if self.seed is not None and self.seed.shape[0] == U.shape[0] * s + 1:
                return self.seed
            return None
        return r.nodes + self.delta(U - r.U, h - r.h, s)

    def delta(self, dU: NDArray, dh: float, s: int) -> NDArray:
        """Node increment (L+1, n) of the reference's linearisation for (dU, dh)."""
        r = self.ref
        N = dU.shape[0]
        dw = np.concatenate([dU.ravel(), [dh]])
        dX = r.S @ dw  # (N+1, n)
        PA, PB, Pc = r.pre
        inner = _mv(PA, dX[:N, None, :]) + _mv(PB, dU[:, None, :]) + Pc * dh  # (N, s, n)
        out = np.zeros_like(r.nodes)
        out[1:] = inner.reshape(N * s, -1)
        return out

    def store(self, e: _Eval) -> None:
        self.last = e
        if e.S is not None:
            self.ref = e


class _Engine:
    """Evaluates the RK4 map for many (U, h) at once.

    For a time-invariant model all ``L = N s`` RK4 steps of a member are
    taken at once from guessed node states (4 batched calls of ``model.f``)
    and the continuity equations ``y_{l+1} = step(y_l)`` are solved by
    Newton's method; its correction ``dy_{l+1} = A_l dy_l + defect_l`` is a
    linear recursion solved by recursive doubling (:func:`_affine_scan`).
    A member whose sweeps do not converge is integrated sequentially.

    Parameters
    ----------
    model : Model
    x0 : ndarray, shape (n,)
    substeps : int
    t0 : float
        Initial time.
    """

    max_sweeps = 12
    sweep_tol = 1e-13  # relative continuity defect that ends the Newton sweeps
    homotopy_max = 0.05  # largest first defect for which a failed Newton solve is retried by homotopy

    def __init__(self, model: Any, x0: NDArray, substeps: int, t0: float = 0.0):
        self.model = model
        self.x0 = np.asarray(x0, dtype=float)
        self.s = int(substeps)
        self.t0 = float(t0)
        self.n = int(model.n)
        self.m = int(model.m)
        self.time_invariant = _probe_time_invariance(model)
        self.stats = {"sweeps": 0, "newton": 0, "sequential": 0, "evaluations": 0,
                      "jacobians": 0, "homotopy": 0}

    # -- RK4 steps ----------------------------------------------------------
    def _steps(self, Y: NDArray, Us: NDArray, h: NDArray):
        """One RK4 step from every node: Y (B,L,n), Us (B,L,m), h (B,)."""
        f = self.model.f
        t = self.t0
        E, points, slopes = rk4_stages(f, Y, Us, h[:, None, None], t, t, t)
        return E, np.stack(points), np.stack(slopes)

    def _step_time(self, h: float, l: int) -> float:
        k, j = divmod(l, self.s)
        return self.t0 + k * (self.s * h) + j * h

    def _sequential(self, Us: NDArray, h: NDArray):
        """Step-by-step integration (any model); returns nodes, stages, ks."""
        f = self.model.f
        B, L, _ = Us.shape
        n = self.n
        Y = np.empty((B, L + 1, n))
        st = np.empty((4, B, L, n))
        ks = np.empty((4, B, L, n))
        Y[:, 0] = self.x0
        if self.time_invariant and B == 1:
            # unbatched arrays: a model call on shape (n,) is cheaper than on (1, n)
            hh = float(h[0])
            x = Y[0, 0]
            t = self.t0
            ys, ss, kk = [], [], []
            for l in range(L):
                x, points, slopes = rk4_stages(f, x, Us[0, l], hh, t, t, t)
                ss.append(points)
                kk.append(slopes)
                ys.append(x)
            Y[0, 1:] = ys
            st[:, 0] = np.swapaxes(np.asarray(ss), 0, 1)
            ks[:, 0] = np.swapaxes(np.asarray(kk), 0, 1)
        elif self.time_invariant:
            hb = h[:, None]
            x = Y[:, 0]
            t = self.t0
            for l in range(L):
                x, points, slopes = rk4_stages(f, x, Us[:, l], hb, t, t, t)
                for i in range(4):
                    st[i, :, l], ks[i, :, l] = points[i], slopes[i]
                Y[:, l + 1] = x
        else:
            for b in range(B):
                hh = float(h[b])
                x = Y[b, 0]
                for l in range(L):
                    u = Us[b, l]
                    t = self._step_time(hh, l)
                    x, points, slopes = rk4_stages(f, x, u, hh, t, t + 0.5 * hh, t + hh)
                    st[:, b, l] = points
                    ks[:, b, l] = slopes
                    Y[b, l + 1] = x
        self.stats["sequential"] += B
        return Y, st, ks

    # -- Jacobians ---------------------------------------------------------
    def _stage_jacobians(self, st: NDArray, Us: NDArray, h: NDArray, want_u: bool):
        """dfdx (4,B,L,n,n), dfdu (4,B,L,n,m) at the stage points, and for a
        time-varying model df/dt (4,B,L,n) by central differences."""
        model = self.model
        Ub = np.broadcast_to(Us, st.shape[:-1] + (self.m,))
        if self.time_invariant:
            J = np.asarray(model.dfdx(st, Ub, self.t0))
            Ju = np.asarray(model.dfdu(st, Ub, self.t0)) if want_u else None
            return J, Ju, None
        _, B, L, n = st.shape
        J = np.empty(st.shape + (n,))
        Ju = np.empty(st.shape + (self.m,)) if want_u else None
        ft = np.empty(st.shape) if want_u else None
        for b in range(B):
            hh = float(h[b])
            for l in range(L):
                t = self._step_time(hh, l)
                u = Us[b, l]
                for i, c in enumerate(_STAGE_C):
                    ti = t + c * hh
                    x = st[i, b, l]
                    J[i, b, l] = model.dfdx(x, u, ti)
                    if want_u:
                        Ju[i, b, l] = model.dfdu(x, u, ti)
                        dt = 1e-6 * max(1.0, abs(ti))
                        ft[i, b, l] = (np.asarray(model.f(x, u, ti + dt))
                                       - np.asarray(model.f(x, u, ti - dt))) / (2.0 * dt)
        return J, Ju, ft

    def _step_maps(self, st, ks, Us, h, want_u: bool):
        """Jacobians of every RK4 step: A (B,L,n,n) [, Bu (B,L,n,m), c (B,L,n) = d/dh]."""
        J, Ju, ft = self._stage_jacobians(st, Us, h, want_u)
        h3 = h[:, None, None, None]
        J1, J2, J3, J4 = J[0], J[1], J[2], J[3]
        K2 = J2 + (0.5 * h3) * (J2 @ J1)
        K3 = J3 + (0.5 * h3) * (J3 @ K2)
        K4 = J4 + h3 * (J4 @ K3)
        A = (h3 / 6.0) * (J1 + 2.0 * (K2 + K3) + K4)
        A += np.eye(self.n)
        if not want_u:
            return A, None, None
        B1, B2, B3, B4 = Ju[0], Ju[1], Ju[2], Ju[3]
        L2 = B2 + (0.5 * h3) * (J2 @ B1)
        L3 = B3 + (0.5 * h3) * (J3 @ L2)
        L4 = B4 + h3 * (J4 @ L3)
        Bu = (h3 / 6.0) * (B1 + 2.0 * (L2 + L3) + L4)
        # d(step)/dh: stage i is f(y + c_i h k_{i-1}) (at time t0 + (l + c_i) h)
        k1, k2, k3, k4 = ks[0], ks[1], ks[2], ks[3]
        h2 = h[:, None, None]
        if ft is None:
            d2 = _mv(J2, 0.5 * k1)
            d3 = _mv(J3, 0.5 * k2 + (0.5 * h2) * d2)
            d4 = _mv(J4, k3 + h2 * d3)
            dsum = 2.0 * (d2 + d3) + d4
        else:
            L = st.shape[2]
            tau = np.arange(L)[None, :, None]
            g = [ft[i] * (tau + c) for i, c in enumerate(_STAGE_C)]
            d1 = g[0]
            d2 = _mv(J2, 0.5 * k1 + (0.5 * h2) * d1) + g[1]
            d3 = _mv(J3, 0.5 * k2 + (0.5 * h2) * d2) + g[2]
            d4 = _mv(J4, k3 + h2 * d3) + g[3]
            dsum = d1 + 2.0 * (d2 + d3) + d4
        c = (k1 + 2.0 * (k2 + k3) + k4) / 6.0 + (h2 / 6.0) * dsum
        return A, Bu, c

    def sensitivities(self, st, ks, U, h, nodes: bool):
        """Sensitivities to w = (U.ravel(), h) for a batch.

        Returns S (B,N+1,n,W) at the sampling instants, the inner-node maps
        (PA (B,N,s,n,n), PB (B,N,s,n,m), Pc (B,N,s,n)) and, if ``nodes``,
        S_nodes (B,L+1,n,W)."""
        B, N, m = U.shape
        n, s = self.n, self.s
        Us = np.repeat(U, s, axis=1)
        A, Bu, c = self._step_maps(st, ks, Us, h, want_u=True)
        A = A.reshape(B, N, s, n, n)
        Bu = Bu.reshape(B, N, s, n, m)
        c = c.reshape(B, N, s, n)
        PA = np.empty_like(A)
        PB = np.empty_like(Bu)
        Pc = np.empty_like(c)
        PA[:, :, 0], PB[:, :, 0], Pc[:, :, 0] = A[:, :, 0], Bu[:, :, 0], c[:, :, 0]
        for j in range(1, s):
            Aj = A[:, :, j]
            PA[:, :, j] = Aj @ PA[:, :, j - 1]
            PB[:, :, j] = Aj @ PB[:, :, j - 1] + Bu[:, :, j]
            Pc[:, :, j] = _mv(Aj, Pc[:, :, j - 1]) + c[:, :, j]
        Ak, Bk, ck = PA[:, :, -1], PB[:, :, -1], Pc[:, :, -1]
        W = N * m + 1
        S = np.zeros((B, N + 1, n, W))
        for k in range(N):
            cols = k * m
            if cols:
                S[:, k + 1, :, :cols] = Ak[:, k] @ S[:, k, :, :cols]
            S[:, k + 1, :, cols : cols + m] = Bk[:, k]
            S[:, k + 1, :, -1] = _mv(Ak[:, k], S[:, k, :, -1]) + ck[:, k]
        S_nodes = None
        if nodes:
            inner = PA @ S[:, :N, None]  # (B,N,s,n,W)
            for k in range(N):
                inner[:, k, :, :, k * m : (k + 1) * m] += PB[:, k]
            inner[..., -1] += Pc
            S_nodes = np.concatenate([S[:, :1], inner.reshape(B, N * s, n, W)], axis=1)
        self.stats["jacobians"] += B
        return S, (PA, PB, Pc), S_nodes

    # -- consistent states ---------------------------------------------------
    def _newton(self, Us: NDArray, h: NDArray, Yg: NDArray, tol: NDArray):
        """Newton sweeps on the continuity equations from the guess Yg (B,L+1,n).

        A member whose defect does not at least halve per sweep is given up
        (it is then integrated sequentially). Chord steps (reusing the step
        Jacobians of the reference trajectory) were tried: they save model
        Jacobians but converge linearly, and the less accurate states cost
        SLSQP more iterations than they save (measured on the IBM robot)."""
        Y = np.array(Yg, dtype=float)
        Y[:, 0] = self.x0
        B = Y.shape[0]
        prev = np.full(B, np.inf)
        stalled = np.zeros(B, dtype=int)
        alive = np.ones(B, dtype=bool)
        err0 = None
        for sweep in range(self.max_sweeps):
            E, st, ks = self._steps(Y[:, :-1], Us, h)
            self.stats["sweeps"] += 1
            d = E - Y[:, 1:]
            err = np.max(np.abs(d) / (1.0 + np.abs(E)), axis=(1, 2))
            if err0 is None:
                err0 = err.copy()
            ok = err <= tol
            # give up on a member that blows up or stops contracting for two sweeps
            # (the first sweep always gets its Newton step: it may start from a crude guess)
            stalled = np.where(err < 0.5 * prev, 0, stalled + 1)
            alive &= ~ok & np.isfinite(err) & ((err < 0.5) | (sweep == 0)) & (stalled < 2)
            prev = np.minimum(prev, err)
            if not alive.any() or sweep == self.max_sweeps - 1:
                break
            idx = np.flatnonzero(alive)
            A, _, _ = self._step_maps(st[:, idx], ks[:, idx], Us[idx], h[idx], want_u=False)
            Y[idx, 1:] += _affine_scan(A, d[idx])
            self.stats["newton"] += 1
        nodes = np.concatenate([Y[:, :1], E], axis=1)
        self.last_err0 = err0
        return nodes, st, ks, ok, err

    def _homotopy(self, U: NDArray, h: NDArray, trajs: list[_Traj], tol: NDArray, pieces: int):
        """Reach (U, h) from each member's reference in ``pieces`` Newton solves."""
        refs = [t.ref for t in trajs]
        cur = np.stack([r.nodes for r in refs])
        U0 = np.stack([r.U for r in refs])
        h0 = np.array([r.h for r in refs])
        dU = (U - U0) / pieces
        dh = (h - h0) / pieces
        alive = np.ones(U.shape[0], dtype=bool)
        for j in range(1, pieces + 1):
            a = j / pieces
            Uj = U if j == pieces else U0 + a * (U - U0)
            hj = h if j == pieces else h0 + a * (h - h0)
            guess = cur + np.stack([t.delta(dU[b], float(dh[b]), self.s) for b, t in enumerate(trajs)])
            tj = tol if j == pieces else np.maximum(tol, 1e-8)
            cur, st, ks, ok, err = self._newton(np.repeat(Uj, self.s, axis=1), hj, guess, tj)
            alive &= ok
        return cur, st, ks, alive, err

    def states(self, U: NDArray, h: NDArray, guess: list[NDArray | None], sequential: bool = False,
               tol: NDArray | None = None, trajs: list[_Traj] | None = None):
        """Consistent node states for a batch (U (B,N,m), h (B,)).

        Newton from the guesses; members that fail and have a reference are
        retried by a homotopy from it (2, then 4 pieces); the rest are
        integrated sequentially. Returns nodes (B,L+1,n), stages, ks
        (4,B,L,n), which members were integrated sequentially and the final
        relative defects."""
        B, N, m = U.shape
        L = N * self.s
        Us = np.repeat(U, self.s, axis=1)
        nodes = np.empty((B, L + 1, self.n))
        st = np.empty((4, B, L, self.n))
        ks = np.empty_like(st)
        seq = np.ones(B, dtype=bool)
        err = np.zeros(B)
        if tol is None:
            tol = np.full(B, self.sweep_tol)
        if self.time_invariant and not sequential:
            Yg = np.stack([g if g is not None else np.broadcast_to(self.x0, (L + 1, self.n))
                           for g in guess])
            tol = np.maximum(tol, self.sweep_tol)
            Yn, stn, ksn, ok, errn = self._newton(Us, h, Yg, tol)
            nodes[ok], st[:, ok], ks[:, ok] = Yn[ok], stn[:, ok], ksn[:, ok]
            err[ok] = errn[ok]
            seq = ~ok
            # a guess far off (a long solver step) is not worth a homotopy
            near = np.isfinite(self.last_err0) & (self.last_err0 < self.homotopy_max)
            if trajs is not None:
                for pieces in (2, 4):
                    idx = np.flatnonzero(seq & near & np.array([t.ref is not None
                                                                and t.ref.U.shape == U.shape[1:]
                                                                for t in trajs]))
                    if not idx.size:
                        break
                    Yh, sth, ksh, okh, errh = self._homotopy(U[idx], h[idx], [trajs[i] for i in idx],
                                                             tol[idx], pieces)
                    self.stats["homotopy"] += int(okh.sum())
                    good = idx[okh]
                    nodes[good], st[:, good], ks[:, good] = Yh[okh], sth[:, okh], ksh[:, okh]
                    err[good] = errh[okh]
                    seq[good] = False
        if seq.any():
            idx = np.flatnonzero(seq)
            Ys, sts, kss = self._sequential(Us[idx], h[idx])
            nodes[idx], st[:, idx], ks[:, idx] = Ys, sts, kss
        return nodes, st, ks, seq, err

    # -- the request interface ------------------------------------------------
    def evaluate(self, requests: Sequence[_Request]) -> list[_Eval]:
        """Evaluate requests (any mix of N), batching the members of equal N."""
        out: list[_Eval | None] = [None] * len(requests)
        groups: dict[int, list[int]] = {}
        for i, r in enumerate(requests):
            groups.setdefault(r.U.shape[0], []).append(i)
        # trial points of line searches may overflow; that is detected, not warned about
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            for members in groups.values():
                res = self._evaluate_group([requests[i] for i in members])
                for i, e in zip(members, res):
                    out[i] = e
        return out  # type: ignore[return-value]

    def _evaluate_group(self, reqs: list[_Request]) -> list[_Eval]:
        s = self.s
        results: list[_Eval | None] = [None] * len(reqs)
        todo = []
        for i, r in enumerate(reqs):
            cached = r.traj.cached(r.U, r.h, self.sweep_tol if r.tol is None else r.tol)
            if cached is not None and (not r.sequential or cached.sequential):
                results[i] = cached
            else:
                todo.append(i)
        for seqmode in (False, True):
            sel = [i for i in todo if reqs[i].sequential == seqmode]
            if not sel:
                continue
            U = np.stack([reqs[i].U for i in sel])
            h = np.array([reqs[i].h for i in sel], dtype=float)
            guess = [reqs[i].traj.predict(reqs[i].U, reqs[i].h, s) for i in sel]
            tol = np.array([self.sweep_tol if reqs[i].tol is None else reqs[i].tol for i in sel])
            nodes, st, ks, seq, err = self.states(U, h, guess, sequential=seqmode, tol=tol,
                                                  trajs=[reqs[i].traj for i in sel])
            for j, i in enumerate(sel):
                results[i] = _Eval(U=np.array(reqs[i].U, dtype=float), h=float(h[j]), nodes=nodes[j],
                                   stages=st[:, j], ks=ks[:, j], sequential=bool(seq[j]),
                                   tol=float(err[j]))
            self.stats["evaluations"] += len(sel)
        need = [i for i, r in enumerate(reqs)
                if ((r.jac or r.nodes) and results[i].S is None) or (r.nodes and results[i].S_nodes is None)]
        for want_nodes in (False, True):
            sel = [i for i in need if bool(reqs[i].nodes) == want_nodes]
            if not sel:
                continue
            st = np.stack([results[i].stages for i in sel], axis=1)
            ks = np.stack([results[i].ks for i in sel], axis=1)
            U = np.stack([results[i].U for i in sel])
            h = np.array([results[i].h for i in sel])
            S, pre, Sn = self.sensitivities(st, ks, U, h, nodes=want_nodes)
            for j, i in enumerate(sel):
                results[i].S = S[j]
                results[i].pre = (pre[0][j], pre[1][j], pre[2][j])
                if want_nodes:
                    results[i].S_nodes = Sn[j]
        for i, r in enumerate(reqs):
            r.traj.store(results[i])
        return results  # type: ignore[return-value]


# =============================================================================
# Several solver runs in lock-step, sharing batched model evaluations
# =============================================================================


class _Aborted(Exception):
    """Raised inside a worker when the lock-step run is torn down."""


class _Lockstep:
    """Run several solver jobs so that their model evaluations are batched.

    Each job is a callable ``job(evaluate, emit)``: ``evaluate(requests)``
    blocks until the engine has evaluated the list of :class:`_Request` for
    this job, ``emit(event)`` queues a progress event. With more than one job
    every job runs in its own thread; the calling thread waits until every
    unfinished job is blocked in ``evaluate`` (or done), evaluates all their
    requests in one :meth:`_Engine.evaluate` call, and wakes them. Only one
    thread computes at a time, so the results do not depend on timing, and
    the progress callback is only ever called from the calling thread.

    Returns the jobs' return values; an exception raised by a job is re-raised
    in the calling thread (the first one, by job index).
    """

    def __init__(self, engine: _Engine, progress: Callable[[dict], None] | None):
        self.engine = engine
        self.progress = progress

    def run(self, jobs: Sequence[Callable[[Callable, Callable], Any]],
            between_rounds: Callable[[], None] | None = None) -> list[Any]:
        if len(jobs) == 1:
            def emit1(ev: dict) -> None:
                if self.progress is not None:
                    self.progress(ev)
            return [jobs[0](self.engine.evaluate, emit1)]

        K = len(jobs)
        cond = threading.Condition()
        pending: dict[int, list[_Request]] = {}
        answers: dict[int, Any] = {}
        finished: set[int] = set()
        events: list[dict] = []
        outcome: list[Any] = [None] * K
        failed: list[BaseException | None] = [None] * K
        state = {"abort": False}

        def make_eval(i: int):
            def evaluate(reqs: list[_Request]) -> list[_Eval]:
                with cond:
                    if state["abort"]:
                        raise _Aborted()
                    pending[i] = list(reqs)
                    cond.notify_all()
                    while i not in answers and not state["abort"]:
                        cond.wait()
                    if state["abort"]:
                        raise _Aborted()
                    ans = answers.pop(i)
                if isinstance(ans, BaseException):
                    raise ans
                return ans
            return evaluate

        def emit(ev: dict) -> None:
            with cond:
                events.append(ev)

        def worker(i: int) -> None:
            try:
                outcome[i] = jobs[i](make_eval(i), emit)
            except BaseException as exc:  # noqa: BLE001 - handed to the calling thread
                failed[i] = exc
            finally:
                with cond:
                    finished.add(i)
                    cond.notify_all()

        threads = [threading.Thread(target=worker, args=(i,), daemon=True, name=f"dlqg-start-{i}")
                   for i in range(K)]
        try:
            for t in threads:
                t.start()
            while True:
                with cond:
                    while len(pending) + len(finished) < K:
                        cond.wait()
                    batch = dict(pending)
                    pending.clear()
                    evs = list(events)
                    events.clear()
                    if between_rounds is not None:
                        between_rounds()
                if self.progress is not None:
                    for ev in evs:
                        self.progress(ev)
                if not batch:
                    break
                order = sorted(batch)
                flat = [r for i in order for r in batch[i]]
                try:
                    res = self.engine.evaluate(flat)
                    ans: dict[int, Any] = {}
                    pos = 0
                    for i in order:
                        ans[i] = res[pos : pos + len(batch[i])]
                        pos += len(batch[i])
                except Exception as exc:  # noqa: BLE001 - each job sees the failure
                    ans = {i: exc for i in order}
                with cond:
                    answers.update(ans)
                    cond.notify_all()
        except BaseException:
            with cond:
                state["abort"] = True
                cond.notify_all()
            for t in threads:
                t.join(timeout=5.0)
            raise
        for t in threads:
            t.join()
        with cond:
            evs = list(events)
        if self.progress is not None:
            for ev in evs:
                self.progress(ev)
        for exc in failed:
            if exc is not None:
                raise exc
        return outcome


# =============================================================================
# Transcriptions: scaled variables, objective and constraints
# =============================================================================


class _Context:
    """Everything the solver jobs share for one call of :func:`optimize`."""

    def __init__(self, model: Any, problem: OptimizeProblem, progress: Callable[[dict], None] | None):
        self.model = model
        self.problem = problem
        self.n, self.m = int(model.n), int(model.m)
        self.s = int(problem.substeps)
        self.x0 = np.asarray(problem.x_initial, dtype=float)
        self.xf = None if problem.x_final is None else np.asarray(problem.x_final, dtype=float)
        self.umax = np.asarray(problem.u_max, dtype=float)
        n = self.n
        self.xmin = np.full(n, -np.inf) if problem.x_min is None else np.asarray(problem.x_min, float)
        self.xmax = np.full(n, np.inf) if problem.x_max is None else np.asarray(problem.x_max, float)
        self.bounded_states = bool(np.isfinite(self.xmin).any() or np.isfinite(self.xmax).any())
        self.engine = _Engine(model, self.x0, self.s, problem.initial_time)
        self.lockstep = _Lockstep(self.engine, progress)
        self.progress = progress
        self.iterations = 0
        self.records: list[StartRecord] = []
        self.x_scale = np.ones(n)
        self.names = tuple(getattr(model, "state_names", tuple(f"x{i + 1}" for i in range(n))))
        self.units = tuple(getattr(model, "state_units", ("",) * n))
        self.input_names = tuple(getattr(model, "input_names", tuple(f"u{i + 1}" for i in range(self.m))))

    def evaluate_inline(self, traj: _Traj, U: NDArray, h: float, jac: bool = False, nodes: bool = False,
                        sequential: bool = False) -> _Eval:
        return self.engine.evaluate([_Request(traj, U, h, jac, nodes, sequential)])[0]


class _StateBounds:
    """State bounds at every integration node, shared by the transcriptions.

    ``brows`` lists (state, sign, bound); ``_sens_cols`` selects the columns
    of the node sensitivities that belong to the unknowns z.
    """

    ctx: "_Context"
    nz: int
    col: NDArray
    brows: list[tuple[int, float, float]]
    _sens_cols: slice = slice(None)

    def _bound_rows(self, ctx: "_Context") -> None:
        rows = []
        for i in range(ctx.n):
            if np.isfinite(ctx.xmax[i]):
                rows.append((i, -1.0, ctx.xmax[i]))
            if np.isfinite(ctx.xmin[i]):
                rows.append((i, 1.0, ctx.xmin[i]))
        self.brows = rows

    # state bounds (>= 0), scaled
    def cin(self, ev: "_Eval", z: NDArray | None = None) -> NDArray:
        if not self.brows:
            return np.zeros(0)
        Y = ev.nodes[1:]
        return np.concatenate([sg * (Y[:, i] - b) / self.ctx.x_scale[i] for i, sg, b in self.brows])

    def jin(self, ev: "_Eval", z: NDArray | None = None) -> NDArray:
        if not self.brows:
            return np.zeros((0, self.nz))
        Sn = ev.S_nodes[1:]
        return np.concatenate([sg * Sn[:, i, self._sens_cols] * self.col[None, :] / self.ctx.x_scale[i]
                               for i, sg, b in self.brows])


class _TimeNLP(_StateBounds):
    """Time-optimal transcription on N intervals: z = (v.ravel(), tau), u = v u_max, t_f = tau t_ref."""

    def __init__(self, ctx: _Context, N: int, t_ref: float):
        self.ctx = ctx
        self.N = N
        self.t_ref = float(t_ref)
        self.nv = N * ctx.m
        self.nz = self.nv + 1
        # column scaling from w = (U, h) to z = (v, tau)
        self.col = np.concatenate([np.tile(ctx.umax, N), [self.t_ref / (N * ctx.s)]])
        lo = np.concatenate([-np.ones(self.nv), [1e-6]])
        hi = np.concatenate([np.ones(self.nv), [np.inf]])
        self.bounds = list(zip(lo, hi))
        self.lo, self.hi = lo, hi
        self._bound_rows(ctx)

    def unpack(self, z: NDArray) -> tuple[NDArray, float]:
        U = z[: self.nv].reshape(self.N, self.ctx.m) * self.ctx.umax
        h = z[-1] * self.t_ref / (self.N * self.ctx.s)
        return U, float(h)

    def pack(self, U: NDArray, t_f: float) -> NDArray:
        return np.concatenate([(U / self.ctx.umax).ravel(), [t_f / self.t_ref]])

    def t_f(self, z: NDArray) -> float:
        return float(z[-1] * self.t_ref)

    # terminal equality, scaled
    def ceq(self, ev: _Eval) -> NDArray:
        return (ev.x_end - self.ctx.xf) / self.ctx.x_scale

    def jeq(self, ev: _Eval, z: NDArray | None = None) -> NDArray:
        return ev.S[-1] * self.col[None, :] / self.ctx.x_scale[:, None]



class _Switching:
    """A bang-bang structure: per input, the bound levels and the switch times.

    ``v_k = L_0 + sum_j (L_j - L_{j-1}) clip(k + 1 - sigma_j, 0, 1)`` on
    interval k (times in units of the interval, in [0, N]): between switches
    the input sits on a bound, and the interval holding a switch takes the
    mean of the two levels, weighted by the time spent on each."""

    def __init__(self, N: int, levels: list[list[float]], sigma: list[list[float]]):
        self.N = N
        self.levels = levels
        self.sigma0 = sigma
        self.sizes = [len(sg) for sg in sigma]
        self.J = int(sum(self.sizes))

    @staticmethod
    def extract(v: NDArray, N: int) -> "_Switching | None":
        """The structure of a scaled input v (Nv, m) on a grid of Nv intervals,
        mapped to N intervals; None when some input is not bang-bang with at
        most one interior interval per switch."""
        Nv, m = v.shape
        on = 1.0 - 1e-7
        levels: list[list[float]] = []
        sigma: list[list[float]] = []
        for i in range(m):
            x = v[:, i]
            sat = np.abs(x) >= on
            if not sat.any():
                return None
            sign = np.sign(x)
            lv: list[float] = []
            sg: list[float] = []
            k = 0
            while k < Nv:
                if sat[k]:
                    level = float(sign[k])
                    if not lv:
                        lv.append(level)
                    elif level != lv[-1]:
                        lv.append(level)
                        sg.append(float(k))  # a switch exactly at an interval boundary
                    k += 1
                    continue
                # an interior interval: a switch between the neighbouring levels
                j = k
                while j < Nv and not sat[j]:
                    j += 1
                if j - k > 1:
                    return None  # a singular arc or an unresolved structure
                before = lv[-1] if lv else (-float(sign[j]) if j < Nv else None)
                after = float(sign[j]) if j < Nv else (-before if before is not None else None)
                if before is None or after is None or before == after:
                    return None
                theta = (x[k] - after) / (before - after)  # fraction of the interval at 'before'
                if not lv:
                    lv.append(before)
                lv.append(after)
                sg.append(k + float(np.clip(theta, 0.0, 1.0)))
                k = j
            levels.append(lv)
            sigma.append([s_ * N / Nv for s_ in sg])
        return _Switching(N, levels, sigma)

    # The interval holding a switch takes the mean of the input over it. A sharp
    # switch makes v(sigma) piecewise linear, with kinks whenever a switch crosses
    # an interval boundary, which stalls SLSQP; the switch is therefore smoothed
    # into a linear ramp of width ``width`` intervals (its time-integral is the
    # same), which makes v(sigma) continuously differentiable. The full problem
    # solved afterwards removes the smoothing.
    width = 0.1  # 0.1 - 0.25 measured best on the IBM robot (N = 20, 100); 1.0 stalls later

    @classmethod
    def _G(cls, x: NDArray) -> NDArray:
        w = cls.width
        return np.where(x <= -0.5 * w, 0.0, np.where(x >= 0.5 * w, x, (x + 0.5 * w) ** 2 / (2 * w)))

    @classmethod
    def _H(cls, x: NDArray) -> NDArray:
        w = cls.width
        return np.clip((x + 0.5 * w) / w, 0.0, 1.0)

    def inputs(self, sig: NDArray) -> NDArray:
        """Scaled input (N, m) for the switch times ``sig`` (J,)."""
        N = self.N
        k = np.arange(N, dtype=float)
        v = np.empty((N, len(self.levels)))
        pos = 0
        for i, lv in enumerate(self.levels):
            col = np.full(N, lv[0])
            for j in range(1, len(lv)):
                col += (lv[j] - lv[j - 1]) * (self._G(k + 1.0 - sig[pos]) - self._G(k - sig[pos]))
                pos += 1
            v[:, i] = np.clip(col, -1.0, 1.0)
        return v

    def jacobian(self, sig: NDArray) -> NDArray:
        """d v.ravel() / d sig, shape (N m, J)."""
        N, m = self.N, len(self.levels)
        k = np.arange(N, dtype=float)
        D = np.zeros((N, m, self.J))
        pos = 0
        for i, lv in enumerate(self.levels):
            for j in range(1, len(lv)):
                D[:, i, pos] = -(lv[j] - lv[j - 1]) * (self._H(k + 1.0 - sig[pos]) - self._H(k - sig[pos]))
                pos += 1
        return D.reshape(N * m, self.J)


class _SwitchNLP:
    """Time-optimal transcription in switch times: z = (sigma (J,), tau)."""

    def __init__(self, base: _TimeNLP, structure: _Switching):
        self.base = base
        self.ctx = base.ctx
        self.N = base.N
        self.st = structure
        self.t_ref = base.t_ref
        J = structure.J
        self.nz = J + 1
        self.lo = np.concatenate([np.zeros(J), [1e-6]])
        self.hi = np.concatenate([np.full(J, float(base.N)), [np.inf]])
        self.bounds = list(zip(self.lo, self.hi))
        # ordering of the switches of each input: sigma_{j+1} - sigma_j >= 0
        rows = []
        pos = 0
        for size in structure.sizes:
            for j in range(size - 1):
                r = np.zeros(self.nz)
                r[pos + j], r[pos + j + 1] = -1.0, 1.0
                rows.append(r)
            pos += size
        self.order = np.array(rows).reshape(-1, self.nz)
        self.brows = bool(base.brows) or self.order.shape[0] > 0

    def pack(self, sig: NDArray, tau: float) -> NDArray:
        return np.concatenate([np.asarray(sig, float), [tau]])

    def to_time_z(self, z: NDArray) -> NDArray:
        return np.concatenate([self.st.inputs(z[:-1]).ravel(), z[-1:]])

    def unpack(self, z: NDArray) -> tuple[NDArray, float]:
        return self.base.unpack(self.to_time_z(z))

    def t_f(self, z: NDArray) -> float:
        return float(z[-1] * self.t_ref)

    def _chain(self, Jw: NDArray, z: NDArray) -> NDArray:
        D = self.st.jacobian(z[:-1])
        nv = self.base.nv
        return np.concatenate([Jw[:, :nv] @ D, Jw[:, nv:]], axis=1)

    def ceq(self, ev: _Eval) -> NDArray:
        return self.base.ceq(ev)

    def jeq(self, ev: _Eval, z: NDArray | None = None) -> NDArray:
        return self._chain(self.base.jeq(ev), z)

    def cin(self, ev: _Eval, z: NDArray | None = None) -> NDArray:
        parts = [self.order @ z] if self.order.shape[0] else []
        if self.base.brows:
            parts.append(self.base.cin(ev))
        return np.concatenate(parts) if parts else np.zeros(0)

    def jin(self, ev: _Eval, z: NDArray | None = None) -> NDArray:
        parts = [self.order] if self.order.shape[0] else []
        if self.base.brows:
            parts.append(self._chain(self.base.jin(ev), z))
        return np.concatenate(parts) if parts else np.zeros((0, self.nz))


class _Point:
    """A job-local cache of the last evaluation, so repeated solver calls at one
    point do not go through the lock-step barrier."""

    def __init__(self, evaluate: Callable, traj: _Traj, unpack: Callable, nodes: bool):
        self.evaluate = evaluate
        self.traj = traj
        self.unpack = unpack
        self.nodes = nodes
        self.key: bytes | None = None
        self.ev: _Eval | None = None
        self.count = 0
        # Accepted relative continuity defect of the trajectories (inexact
        # Newton): solvers loosen it while far from feasibility, see relax().
        self.tol: float | None = None

    def relax(self, violation: float) -> None:
        """Let the trajectory error follow the constraint violation: 1e-4 of it,
        between round-off and 1e-6, so it never decides a step."""
        self.tol = float(np.clip(1e-4 * violation, _Engine.sweep_tol, 1e-6))

    def exact(self) -> None:
        self.tol = None

    def at(self, z: NDArray, jac: bool, exact: bool = False) -> _Eval:
        key = np.asarray(z, dtype=float).tobytes()
        tol = None if exact else self.tol
        want = _Engine.sweep_tol if tol is None else tol
        if key == self.key and self.ev is not None and (not jac or self.ev.S is not None) and \
                (not (jac and self.nodes) or self.ev.S_nodes is not None) and self.ev.tol <= want:
            return self.ev
        U, h = self.unpack(np.asarray(z, dtype=float))
        ev = self.evaluate([_Request(self.traj, U, h, jac=jac, nodes=jac and self.nodes, tol=tol)])[0]
        if not np.all(np.isfinite(ev.nodes)):
            raise _NonFinite()
        self.key, self.ev = key, ev
        self.count += 1
        return ev


class _NonFinite(Exception):
    """The trajectory left the range of floating point numbers."""


# =============================================================================
# Solver building blocks (each runs inside a lock-step job)
# =============================================================================

# First-order optimality accepted as convergence (relative to the objective
# gradient): SLSQP's multiplier fit at a bang-bang vertex reaches 1e-8 or
# better; 1e-6 still certifies a stationary point, not a stalled one.
_KKT_TOL = 1e-6
_FEAS_TOL = 1e-10  # scaled terminal error below which the least violation counts as feasible
_BIG = 1e10  # stands in for the constraints of a trajectory that overflowed


def _safe(values: NDArray) -> NDArray:
    v = np.asarray(values, dtype=float)
    if np.all(np.isfinite(v)):
        return v
    return np.where(np.isfinite(v), v, _BIG)


def _least_violation(point: _Point, nlp: _TimeNLP, v0: NDArray, tau: float, max_iter: int = 40,
                     tol: float = 1e-11) -> tuple[NDArray, float, int]:
    """Least violation at fixed t_f: projected Levenberg-Marquardt on the scaled
    terminal error (plus the excess over the state bounds), with ``|v| <= 1``.

    Steps are minimum-norm in the variables not held by a bound, so it
    converges quadratically to a feasible point when there is one, and stalls
    at a local least violation when there is none. Returns (v, max |residual|,
    iterations)."""
    nv = nlp.nv

    def z_of(v: NDArray) -> NDArray:
        return np.concatenate([v, [tau]])

    def residual(ev: _Eval) -> NDArray:
        r = [nlp.ceq(ev)]
        if nlp.brows:
            r.append(np.minimum(nlp.cin(ev), 0.0))
        return _safe(np.concatenate(r))

    def jacobian(ev: _Eval) -> NDArray:
        J = [nlp.jeq(ev)[:, :nv]]
        if nlp.brows:
            active = nlp.cin(ev) < 0.0
            J.append(nlp.jin(ev)[:, :nv] * active[:, None])
        J = np.concatenate(J)
        return np.where(np.isfinite(J), J, 0.0)

    vlo, vhi = np.asarray(nlp.lo[:nv], float), np.asarray(nlp.hi[:nv], float)
    v = np.clip(np.asarray(v0, dtype=float), vlo, vhi)
    mu = 1e-4
    it = 0
    stall = 0
    try:
        ev = point.at(z_of(v), True)
    except _NonFinite:
        return v, math.inf, 1
    r = residual(ev)
    F = 0.5 * float(r @ r)
    while it < max_iter:
        it += 1
        if np.max(np.abs(r), initial=0.0) <= tol:
            break
        point.relax(float(np.max(np.abs(r))))
        J = jacobian(ev)
        g = J.T @ r
        held = ((v >= vhi) & (g < 0)) | ((v <= vlo) & (g > 0))
        free = ~held
        Jf = J[:, free]
        scale = max(float(np.einsum("ij,ij->", Jf, Jf)) / max(Jf.shape[0], 1), 1e-300)
        accepted = False
        for _ in range(12):
            lam = mu * scale
            if Jf.shape[0] <= Jf.shape[1]:
                y = np.linalg.solve(Jf @ Jf.T + lam * np.eye(Jf.shape[0]), r)
                df = -(Jf.T @ y)
            else:
                df = -np.linalg.solve(Jf.T @ Jf + lam * np.eye(Jf.shape[1]), Jf.T @ r)
            vn = v.copy()
            vn[free] += df
            vn = np.clip(vn, vlo, vhi)
            try:
                evn = point.at(z_of(vn), False)
                rn = residual(evn)
                Fn = 0.5 * float(rn @ rn)
            except _NonFinite:
                Fn = math.inf
            if Fn < F:
                accepted = True
                break
            mu *= 10.0
        if not accepted:
            break
        stall = stall + 1 if Fn > 0.9 * F else 0
        v, F, r = vn, Fn, rn
        mu = max(mu * 0.1, 1e-12)
        ev = point.at(z_of(v), True)
        if stall >= 4:
            break
    point.exact()
    ev = point.at(z_of(v), False)
    r = residual(ev)
    return v, float(np.max(np.abs(r), initial=0.0)), it


def _newton_kkt(point: _Point, nlp: Any, z: NDArray, objective: Callable[[NDArray, _Eval], float],
                grad: Callable[[NDArray, _Eval], NDArray], iters: int = 12,
                active_tol: float = 1e-9) -> tuple[NDArray, bool, int]:
    """Primal active-set Newton on the KKT conditions, to round-off.

    Variables in the active set stay on their bound; on the free ones,
    Newton's method on ``grad L = 0, ceq = 0`` (``L = f - lambda' ceq``,
    active state bounds treated as equalities) with the Hessian of L by
    forward differences of the exact Jacobians (one batched evaluation of
    ``|free|`` perturbed points per step), a ratio test that stops a step at
    the first bound it meets (that variable joins the active set), and
    backtracking on the exact-penalty merit ``f + rho |ceq|_1``. Near
    stationarity a bound whose multiplier has the wrong sign is released.
    SLSQP's BFGS Hessian leaves t_f creeping for many iterations once the
    active set is nearly right; a few of these steps finish it.

    Returns (z, converged, steps): converged when the step and the
    constraint are at round-off, no bound asks to be released and the
    projected Hessian is positive definite (a minimum, not a saddle)."""
    z = np.array(z, dtype=float)
    point.exact()
    lo, hi = nlp.lo, nlp.hi
    at_hi = hi - z <= active_tol
    at_lo = (z - lo <= active_tol) & ~at_hi
    z = np.where(at_hi, hi, np.where(at_lo, lo, z))
    ok = False
    steps = 0
    for it in range(iters):
        ev = point.at(z, True)
        c = nlp.ceq(ev)
        J = nlp.jeq(ev, z)
        act = None
        if nlp.brows:
            cin = nlp.cin(ev, z)
            act = cin <= 1e-10
            if act.any():
                c = np.concatenate([c, cin[act]])
                J = np.concatenate([J, nlp.jin(ev, z)[act]])
        g = grad(z, ev)
        free = ~(at_hi | at_lo)
        F = np.flatnonzero(free)
        nF = F.size
        if nF == 0 or nF < J.shape[0]:
            break
        JF = J[:, F]
        lam, *_ = np.linalg.lstsq(JF.T, g[F], rcond=None)
        # release the bound whose multiplier has the wrong sign, once nearly stationary
        r = g - J.T @ lam
        gs = max(1.0, float(np.max(np.abs(g))))
        viol_c = float(np.max(np.abs(c), initial=0.0))
        if float(np.max(np.abs(r[F]), initial=0.0)) < 1e-6 * gs and viol_c < 1e-8:
            wrong = np.where(at_hi, r, 0.0) + np.where(at_lo, -r, 0.0)  # > 0: wants to move inside
            j = int(np.argmax(wrong))
            if wrong[j] > 1e-9 * gs:
                at_hi[j] = at_lo[j] = False
                continue
        # forward-difference Hessian of the Lagrangian on the free variables
        eps = 1e-6 * np.maximum(1.0, np.abs(z[F]))
        eps = np.where(z[F] + eps <= hi[F], eps, -eps)
        reqs, zs = [], []
        for jj, j in enumerate(F):
            zj = z.copy()
            zj[j] += eps[jj]
            tr = _Traj()
            tr.ref = ev  # predicted from the unperturbed trajectory
            U, h = nlp.unpack(zj)
            reqs.append(_Request(tr, U, h, jac=True, nodes=point.nodes))
            zs.append(zj)
        evs = point.evaluate(reqs)
        H = np.empty((nF, nF))
        for jj, (zj, evj) in enumerate(zip(zs, evs)):
            Jj = nlp.jeq(evj, zj)
            if act is not None and act.any():
                Jj = np.concatenate([Jj, nlp.jin(evj, zj)[act]])
            dL = (grad(zj, evj) - g) - (Jj - J).T @ lam
            H[:, jj] = dL[F] / eps[jj]
        H = 0.5 * (H + H.T)
        # a minimum needs H positive definite on the null space of JF
        _, sv, Vt = np.linalg.svd(JF)
        rank = int(np.sum(sv > 1e-12 * max(sv.max(initial=0.0), 1e-300)))
        Z = Vt[rank:].T
        if Z.shape[1] and np.linalg.eigvalsh(Z.T @ H @ Z).min() <= 0:
            break
        mJ = JF.shape[0]
        K = np.block([[H, -JF.T], [JF, np.zeros((mJ, mJ))]])
        rhs = np.concatenate([-g[F], -c])
        sol, *_ = np.linalg.lstsq(K, rhs, rcond=None)
        d = sol[:nF]
        lam_new = sol[nF:]
        steps += 1
        # ratio test: the first bound met along d
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(d > 0, (hi[F] - z[F]) / d, np.where(d < 0, (lo[F] - z[F]) / d, np.inf))
        jb = int(np.argmin(room))
        amax = float(min(1.0, room[jb]))
        # backtracking on the exact-penalty merit f + rho |ceq|_1
        rho = 2.0 * float(np.max(np.abs(lam_new), initial=0.0)) + 1e-8
        f0 = float(objective(z, ev))
        phi0 = f0 + rho * float(np.sum(np.abs(c)))
        slope = float(g[F] @ d) - rho * float(np.sum(np.abs(c)))
        alpha = amax
        accepted = False
        for _ in range(10):
            znew = z.copy()
            znew[F] += alpha * d
            if alpha == amax and amax < 1.0:
                znew[F[jb]] = hi[F[jb]] if d[jb] > 0 else lo[F[jb]]
            znew = np.clip(znew, lo, hi)
            evn = point.at(znew, False)
            cn = nlp.ceq(evn)
            if act is not None and act.any():
                cn = np.concatenate([cn, np.minimum(nlp.cin(evn, znew), 0.0)])
            if np.all(np.isfinite(cn)):
                phi = float(objective(znew, evn)) + rho * float(np.sum(np.abs(cn)))
                if phi <= phi0 + 1e-4 * alpha * min(slope, 0.0) + 1e-15 * max(1.0, abs(f0)):
                    accepted = True
                    break
            alpha *= 0.5
        if not accepted:
            break
        if alpha == amax and amax < 1.0:
            (at_hi if d[jb] > 0 else at_lo)[F[jb]] = True
        z = znew
        if alpha == 1.0 and np.max(np.abs(d)) <= 1e-11 * max(1.0, float(np.max(np.abs(z[F])))) \
                and np.max(np.abs(cn), initial=0.0) <= 1e-12:
            ok = True
            break
    return z, ok, steps


def _polish(point: _Point, nlp: Any, z: NDArray, active_tol: float = 1e-9, iters: int = 4,
            target: float = 1e-14, free_last: bool = True) -> NDArray:
    """Minimum-norm Gauss-Newton corrections of the terminal equality in the free variables.

    Variables on a bound (to ``active_tol``) stay there; ``z[-1]`` (t_f) is free
    when ``free_last``."""
    z = np.array(z, dtype=float)
    point.exact()
    for _ in range(iters):
        ev = point.at(z, True)
        c = nlp.ceq(ev)
        err = np.max(np.abs(c)) if c.size else 0.0
        if not np.isfinite(err) or err <= target:
            break
        J = nlp.jeq(ev)
        free = (z - nlp.lo > active_tol) & (nlp.hi - z > active_tol)
        if not free_last:
            free[-1] = False
        if not free.any():
            break
        dz, *_ = np.linalg.lstsq(J[:, free], -c, rcond=None)
        znew = z.copy()
        znew[free] += dz
        znew = np.clip(znew, nlp.lo, nlp.hi)
        cn = nlp.ceq(point.at(znew, False))
        if not np.all(np.isfinite(cn)) or np.max(np.abs(cn)) >= err:
            break
        if nlp.brows and np.min(nlp.cin(point.ev), initial=0.0) < min(np.min(nlp.cin(ev), initial=0.0), 0.0) - 1e-12:
            break
        z = znew
    return z


def _slsqp(point: _Point, nlp: Any, z0: NDArray, fun: Callable, grad: Callable, *, maxiter: int,
           ftol: float, emit: Callable, tag: dict, with_eq: bool = True, race: "_Race | None" = None,
           offset: int = 0) -> tuple[NDArray, int, int, str]:
    """SLSQP with the exact Jacobians; returns (z, status, iterations, message)."""
    # A trial point whose trajectory overflows gets huge constraint values and
    # objective, so the line search backs off; gradients are only asked for at
    # accepted (finite) points.
    def value(fn: Callable, size: int) -> Callable:
        def wrapped(z: NDArray):
            try:
                return _safe(fn(point.at(z, False), z))
            except _NonFinite:
                return np.full(size, _BIG)
        return wrapped

    def objective(z: NDArray) -> float:
        try:
            return float(fun(z, point.at(z, False)))
        except _NonFinite:
            return _BIG

    z0 = np.clip(z0, nlp.lo, nlp.hi)
    ev0 = point.at(z0, False)
    cons = []
    if with_eq:
        cons.append({"type": "eq",
                     "fun": value(lambda ev, z: nlp.ceq(ev), nlp.ceq(ev0).size),
                     "jac": lambda z: nlp.jeq(point.at(z, True), z)})
    if nlp.brows:
        cons.append({"type": "ineq",
                     "fun": value(lambda ev, z: nlp.cin(ev, z), nlp.cin(ev0, z0).size),
                     "jac": lambda z: nlp.jin(point.at(z, True), z)})
    it = [0]
    history: list[float] = []
    abandoned = [False]
    diverged = [False]

    def callback(xk: NDArray) -> None:
        it[0] += 1
        try:
            ev = point.at(xk, False)
        except _NonFinite:
            diverged[0] = True
            raise StopIteration from None
        viol = float(np.max(np.abs(nlp.ceq(ev)) * point_scale(nlp))) if with_eq else 0.0
        if nlp.brows:
            viol = max(viol, float(-np.min(nlp.cin(ev, xk), initial=0.0)))
        fk = float(fun(xk, ev))
        point.relax(float(np.max(np.abs(nlp.ceq(ev)))) if with_eq else 0.0)
        emit({**tag, "iteration": it[0], "t_f": nlp.t_f(xk), "objective": fk, "violation": viol})
        history.append(fk)
        if race is not None and offset + it[0] > race.limit():
            abandoned[0] = True
            raise StopIteration
        # SLSQP can circle at the solution when round-off keeps its own test
        # from passing: stop once feasible and the objective has stalled
        if (len(history) > 4 and viol <= 1e-12 * max(1.0, float(np.max(point_scale(nlp))))
                and abs(history[-1] - history[-4]) <= 1e-14 * max(1.0, abs(fk))):
            raise StopIteration

    res = _sopt.minimize(objective, z0,
                         jac=lambda z: grad(z, point.at(z, True)), method="SLSQP", bounds=nlp.bounds,
                         constraints=cons, callback=callback,
                         options={"maxiter": int(maxiter), "ftol": float(ftol)})
    status = int(res.status)
    msg = str(res.message)
    if diverged[0]:
        raise _NonFinite()
    if abandoned[0]:
        status, msg = _ABANDONED, "abandoned: another start converged in far fewer iterations"
    elif status in (-1, 1):
        status, msg = _STALLED, "stopped: feasible and the objective stalled at round-off"
    return np.asarray(res.x, dtype=float), status, int(res.nit), msg


_STALLED = 100  # our status: stopped by the stall test in the callback


def _kkt_residual(nlp: Any, ev: _Eval, z: NDArray, g: NDArray, with_eq: bool = True,
                  active_tol: float = 1e-9) -> float:
    """First-order optimality residual of ``min f s.t. ceq = 0, cin >= 0, lo <= z <= hi``.

    The multipliers are fitted by bounded linear least squares: lambda free
    for the equalities, nu >= 0 for the active inequalities and bounds, to
    ``g = J' lambda + A' nu (+ bound terms)``; the residual is the largest
    misfit relative to ``max |g|``. This also certifies vertex solutions
    (every variable on a bound, as for the double integrator), where the
    multipliers are not determined by the free variables alone."""
    nz = z.size
    cols = []  # columns of the multiplier matrix, one per multiplier
    lo_b = []
    if with_eq:
        Je = nlp.jeq(ev, z)
        if Je.size:
            cols.append(Je.T)
            lo_b += [-np.inf] * Je.shape[0]
    if nlp.brows:
        cin = nlp.cin(ev, z)
        act = cin <= 1e-9
        if act.any():
            cols.append(nlp.jin(ev, z)[act].T)
            lo_b += [0.0] * int(act.sum())
    upper = np.flatnonzero(nlp.hi - z <= active_tol)
    lower = np.flatnonzero(z - nlp.lo <= active_tol)
    if upper.size:
        E = np.zeros((nz, upper.size))
        E[upper, np.arange(upper.size)] = -1.0  # g = ... - nu_u e_i  (upper bound z_i <= hi)
        cols.append(E)
        lo_b += [0.0] * upper.size
    if lower.size:
        E = np.zeros((nz, lower.size))
        E[lower, np.arange(lower.size)] = 1.0
        cols.append(E)
        lo_b += [0.0] * lower.size
    # the objectives are scaled to O(1) with O(1) variables: an absolute floor of 1
    gs = max(float(np.max(np.abs(g))), 1.0)
    if not cols:
        return float(np.max(np.abs(g))) / gs
    M = np.concatenate(cols, axis=1)
    lo_b = np.array(lo_b)
    colscale = np.maximum(np.sqrt(np.sum(M * M, axis=0)), 1e-300)
    res = _sopt.lsq_linear(M / colscale, g, bounds=(lo_b, np.full(lo_b.size, np.inf)),
                           method="bvls", tol=1e-14, lsmr_tol=None)
    r = g - (M / colscale) @ res.x
    return float(np.max(np.abs(r))) / gs


def point_scale(nlp: Any) -> NDArray:
    """Scale that turns the scaled terminal residual back into state units."""
    return nlp.ctx.x_scale


# =============================================================================
# Time-optimal control on a fixed number of intervals
# =============================================================================


@dataclass
class _Candidate:
    kind: str
    N: int
    z: NDArray | None
    nlp: Any
    t_f: float = math.nan
    objective: float = math.nan
    status: int = -1
    iterations: int = 0
    message: str = ""
    terminal_error: float = math.inf
    bound_violation: float = 0.0
    converged: bool = False
    feasible: bool = False
    least_violation: NDArray | None = None  # terminal error (state units) of a failed start
    nodes: NDArray | None = None  # the trajectory of z
    kkt: float = math.inf

    def record(self) -> StartRecord:
        return StartRecord(kind=self.kind, segments=self.N, t_f=self.t_f, objective=self.objective,
                           converged=self.converged, iterations=self.iterations,
                           terminal_error=self.terminal_error, message=self.message)


def _time_scale(ctx: _Context, N: int) -> tuple[float, NDArray]:
    """A slow-but-feasible final time from the linearisation along the free motion.

    The minimum-norm input that steers the *linearised* discrete map to
    ``x_final`` scales like ``t^-2`` for mechanical systems; the returned
    ``t`` makes its peak equal to the bound (about 1.2 times the time-optimal
    t_f for a double integrator). Returns (t, v) with ``v`` that input / u_max.
    """
    traj = _Traj()
    m, s = ctx.m, ctx.s
    col = np.tile(ctx.umax, N)
    t = 1.0
    v = np.zeros(N * m)
    for _ in range(12):
        ev = ctx.evaluate_inline(traj, np.zeros((N, m)), t / (N * s), jac=True)
        r = ctx.xf - ev.x_end
        G = ev.S[-1][:, : N * m] * col[None, :]
        if not (np.all(np.isfinite(G)) and np.all(np.isfinite(r))):
            t *= 0.5
            continue
        # rows scaled by what is asked of them, or by what one interval of full input does
        scale = np.maximum(np.abs(ctx.xf - ctx.x0), np.max(np.abs(G), axis=1) / N)
        scale = np.maximum(scale, 1e-300)
        if np.max(np.abs(r) / scale) <= 1e-12:
            raise NumericalError("trajectory.x_final: the free motion (zero input) already ends at x_final; "
                                 "the time-optimal problem is degenerate")
        v, *_ = np.linalg.lstsq(G / scale[:, None], r / scale, rcond=None)
        p = float(np.max(np.abs(v)))
        if not np.isfinite(p) or p == 0.0:
            break
        if abs(p - 1.0) < 0.02:
            break
        t *= float(np.clip(np.sqrt(p), 0.2, 5.0))
    return t, v


def _state_scale(ctx: _Context, N: int, t: float, v: NDArray, u_unit: NDArray | None = None) -> NDArray:
    """Per-state scale of the constraints: how far each state moves when driven.

    The largest excursion from x_initial over a few probing inputs on [0, t]
    (``v``, and each input alone accelerating then decelerating at its bound,
    or at ``u_unit``), and at least ``|x_final - x_initial|``."""
    m, n = ctx.m, ctx.n
    unit = ctx.umax if u_unit is None else u_unit
    probes = [np.clip(v, -1, 1).reshape(N, m)]
    for i in range(m):
        w = np.zeros((N, m))
        w[:, i] = np.where(np.arange(N) + 0.5 < N / 2, 1.0, -1.0)
        probes.append(w)
    traj = [_Traj() for _ in probes]
    h = t / (N * ctx.s)
    evs = ctx.engine.evaluate([_Request(tr, w * unit, h) for tr, w in zip(traj, probes)])
    exc = np.zeros(n)
    for ev in evs:
        if np.all(np.isfinite(ev.nodes)):
            exc = np.maximum(exc, np.abs(ev.nodes[:, :n] - ctx.x0).max(axis=0))
    scale = np.maximum(np.abs(ctx.xf - ctx.x0), exc) if ctx.xf is not None else exc
    floor = 1e-9 * scale.max() if scale.max() > 0 else 1.0
    return np.maximum(scale, floor)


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


def _bound_scale(nlp: Any) -> NDArray:
    return np.concatenate([np.full(nlp.N * nlp.ctx.s, nlp.ctx.x_scale[i]) for i, _, _ in nlp.brows]) \
        if nlp.brows else np.zeros(0)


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


_ABANDONED = 101  # our status: stopped by the race budget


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


def _resample_nodes(nodes: NDArray, L: int) -> NDArray:
    """Linear interpolation of a node trajectory onto L equal steps (a Newton guess)."""
    Lc = nodes.shape[0] - 1
    tc = np.linspace(0.0, 1.0, Lc + 1)
    tf = np.linspace(0.0, 1.0, L + 1)
    return np.stack([np.interp(tf, tc, nodes[:, i]) for i in range(nodes.shape[1])], axis=1)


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


def _refine(v: NDArray, Nf: int) -> NDArray:
    """A piecewise-constant input v (Nc, m) (scaled, |v| <= 1) on Nf equal intervals.

    When Nc divides Nf each coarse interval is split into r = Nf/Nc fine ones,
    and an interval that switches between opposite bounds (its neighbours sit
    on -1 and +1, it is in between) keeps its switch: the fine intervals take
    the bound before it, one of them the value that preserves the interval's
    mean input, then the bound after it. The time-integral of the input is
    unchanged, so the state nearly is, while the fine grid starts with the
    bang-bang structure the fine optimum has. Otherwise the input is sampled
    at the fine interval midpoints."""
    Nc, m = v.shape
    if Nf % Nc != 0:
        idx = np.minimum(((np.arange(Nf) + 0.5) * Nc / Nf).astype(int), Nc - 1)
        return v[idx]
    r = Nf // Nc
    out = np.repeat(v, r, axis=0)
    if r == 1:
        return out
    on = 1.0 - 1e-9
    for i in range(m):
        for k in range(Nc):
            x = v[k, i]
            a = v[k - 1, i] if k > 0 else None
            b = v[k + 1, i] if k + 1 < Nc else None
            if abs(x) >= on:
                continue
            if a is None or b is None or abs(a) < on or abs(b) < on or a * b > 0:
                continue
            # switch from a to b inside interval k: the fraction theta at level a
            theta = (x - b) / (a - b)
            full = theta * r  # fine intervals' worth at level a
            na = int(math.floor(full))
            seg = np.full(r, b)
            seg[:na] = a
            if na < r:
                seg[na] = b + (a - b) * (full - na)
            out[k * r:(k + 1) * r, i] = seg
    return out


def _coarsest(ctx: _Context) -> int:
    """Fewest intervals worth optimising on: enough inputs for n terminal conditions and t_f."""
    return max(4, math.ceil((ctx.n + 1) / ctx.m) + 2)


# =============================================================================
# Fixed final time: the minimum-energy problem (fixed T) and the quadratic cost
# =============================================================================


class _FixedNLP(_StateBounds):
    """Transcription at a fixed final time: z = v.ravel() with u = v u_scale.

    ``nx`` is the number of plant states (the engine may carry a quadrature
    state after them). ``terminal`` switches the equality ``x(t_f) = x_final``."""

    has_tau = False

    def __init__(self, ctx: _Context, N: int, t_f: float, u_scale: NDArray, terminal: bool):
        self.ctx = ctx
        self.N = N
        self.T_f = float(t_f)
        self.h = self.T_f / (N * ctx.s)
        self.nv = N * ctx.m
        self.nz = self.nv
        self.u_scale = np.asarray(u_scale, dtype=float)
        self.col = np.tile(self.u_scale, N)
        bound = np.tile(ctx.umax / self.u_scale, N)
        self.lo, self.hi = -bound, bound
        self.bounds = [(None if not np.isfinite(a) else a, None if not np.isfinite(b) else b)
                       for a, b in zip(self.lo, self.hi)]
        self.terminal = terminal
        self.nx = ctx.n
        self._sens_cols = slice(None, self.nv)  # drop the step-length column: h is fixed here
        self._bound_rows(ctx)

    def unpack(self, z: NDArray) -> tuple[NDArray, float]:
        return z.reshape(self.N, self.ctx.m) * self.u_scale, self.h

    def t_f(self, z: NDArray) -> float:
        return self.T_f

    def ceq(self, ev: _Eval) -> NDArray:
        if not self.terminal:
            return np.zeros(0)
        return (ev.x_end[: self.nx] - self.ctx.xf) / self.ctx.x_scale

    def jeq(self, ev: _Eval, z: NDArray | None = None) -> NDArray:
        if not self.terminal:
            return np.zeros((0, self.nz))
        return ev.S[-1][: self.nx, : self.nv] * self.col[None, :] / self.ctx.x_scale[:, None]



class _QuadModel:
    """The plant with the running cost L(x, u) appended as a quadrature state.

    RK4 on the augmented system integrates ``int L dt`` with the same stages
    as the state (fourth order, consistent with the nodes), and leaves the
    plant states' arithmetic untouched."""

    time_invariant: bool

    def __init__(self, model: Any, Qx: NDArray, Ru: NDArray, x_ref: NDArray, u_ref: NDArray,
                 time_invariant: bool):
        self.model = model
        self.n, self.m = model.n + 1, model.m
        self.Qx, self.Ru, self.x_ref, self.u_ref = Qx, Ru, x_ref, u_ref
        self.time_invariant = time_invariant

    def f(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        xs = x[..., :-1]
        dx = np.asarray(self.model.f(xs, u, t))
        ex = xs - self.x_ref
        eu = u - self.u_ref
        L = np.einsum("...i,ij,...j->...", ex, self.Qx, ex) + np.einsum("...i,ij,...j->...", eu, self.Ru, eu)
        L = np.broadcast_to(L, dx.shape[:-1])
        return np.concatenate([dx, L[..., None]], axis=-1)

    def dfdx(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        xs = x[..., :-1]
        A = np.asarray(self.model.dfdx(xs, u, t))
        n = self.n - 1
        out = np.zeros(A.shape[:-2] + (n + 1, n + 1))
        out[..., :n, :n] = A
        out[..., n, :n] = 2.0 * (xs - self.x_ref) @ self.Qx
        return out

    def dfdu(self, x: NDArray, u: NDArray, t: float) -> NDArray:
        xs = x[..., :-1]
        B = np.asarray(self.model.dfdu(xs, u, t))
        n = self.n - 1
        out = np.zeros(B.shape[:-2] + (n + 1, self.m))
        out[..., :n, :] = B
        out[..., n, :] = np.broadcast_to(2.0 * (u - self.u_ref) @ self.Ru, out.shape[:-2] + (self.m,))
        return out


def _run_fixed(ctx: _Context, nlp: _FixedNLP, z0: NDArray, objective: Callable, grad: Callable,
               tag: dict, kind: str) -> _Candidate:
    """SLSQP, then Newton's KKT step (and one SLSQP restart if that fails), inline."""
    P = ctx.problem
    point = _Point(ctx.engine.evaluate, _Traj(), nlp.unpack, nodes=ctx.bounded_states)
    emit = ctx.progress or (lambda e: None)
    cand = _Candidate(kind=kind, N=nlp.N, z=None, nlp=nlp)
    z = np.clip(z0, nlp.lo, nlp.hi)
    for attempt in range(2):
        z, status, nit, msg = _slsqp(point, nlp, z, fun=objective, grad=grad, maxiter=P.max_iterations,
                                     ftol=P.optimality_tol, emit=emit, tag={**tag, "phase": "optimize"},
                                     with_eq=nlp.terminal)
        cand.iterations += nit
        cand.status, cand.message = status, msg
        zn, ok, steps = _newton_kkt(point, nlp, z, objective, grad)
        cand.iterations += steps
        if ok:
            z = zn
        elif nlp.terminal:
            z = _polish(point, nlp, zn, free_last=False)
        else:
            z = zn
        ev = point.at(z, True, exact=True)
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
    tol = P.terminal_tol
    cand.feasible = (not nlp.terminal or cand.terminal_error <= tol) and bviol <= 1e-9
    cand.converged = cand.feasible and cand.kkt <= _KKT_TOL and cand.status in (0, 8, _STALLED)
    return cand


def _describe_violation(ctx: _Context, err: NDArray) -> str:
    i = int(np.argmax(np.abs(err)))
    unit = f" {ctx.units[i]}" if ctx.units[i] else ""
    return f"terminal error {abs(err[i]):.3g}{unit} in {ctx.names[i]}"


def _feasible_at(ctx: _Context, N: int, T_f: float, starts: list[NDArray],
                 u_scale: NDArray | None = None) -> tuple[bool, NDArray, float, int]:
    """Is x_final reachable on N intervals of total duration T_f? Least violation from several
    starts (in lock-step). Returns (feasible, best v, least violation (scaled), iterations)."""
    nlp = _FixedNLP(ctx, N, T_f, ctx.umax if u_scale is None else u_scale, terminal=True)
    nlp.has_tau = True  # _least_violation appends tau; unpack ignores it
    base_unpack = nlp.unpack
    nlp.unpack = lambda z: base_unpack(z[:-1])  # type: ignore[method-assign]
    jobs = []
    for v0 in starts:
        def job(evaluate, emit, v0=v0):
            point = _Point(evaluate, _Traj(), nlp.unpack, nodes=ctx.bounded_states)
            v, viol, it = _least_violation(point, _TauAdapter(nlp), v0, 1.0)
            return v, viol, it
        jobs.append(job)
    res = ctx.lockstep.run(jobs)
    best = min(res, key=lambda r: r[1])
    its = sum(r[2] for r in res)
    return best[1] <= _FEAS_TOL, best[0], best[1], its


class _TauAdapter:
    """Presents a fixed-time transcription with a dummy trailing t_f variable (for _least_violation)."""

    def __init__(self, nlp: _FixedNLP):
        self.nlp = nlp
        self.nv = nlp.nv
        self.brows = nlp.brows
        self.lo, self.hi = nlp.lo, nlp.hi

    def ceq(self, ev):
        return self.nlp.ceq(ev)

    def jeq(self, ev, z=None):
        return np.concatenate([self.nlp.jeq(ev), np.zeros((self.nlp.ctx.n, 1))], axis=1)

    def cin(self, ev, z=None):
        return self.nlp.cin(ev)

    def jin(self, ev, z=None):
        J = self.nlp.jin(ev)
        return np.concatenate([J, np.zeros((J.shape[0], 1))], axis=1)


def _stretch(v: NDArray, N_from: int, t_from: float, N_to: int, t_to: float) -> NDArray:
    """An input (N_from, m) of duration t_from as a guess for N_to intervals of duration t_to:
    the same motion slowed down (input scaled by (t_from / t_to)^2, as for a double integrator)."""
    idx = np.minimum(((np.arange(N_to) + 0.5) * N_from / N_to).astype(int), N_from - 1)
    return np.clip(v[idx] * (t_from / t_to) ** 2, -1.0, 1.0)


def _hold_input(ctx: _Context) -> NDArray | None:
    """An admissible input holding x_final at rest (f(x_final, u) = 0), or None."""
    if not ctx.engine.time_invariant:
        return None
    xf = ctx.xf
    fun = lambda u: np.asarray(ctx.model.f(xf, u * ctx.umax, ctx.problem.initial_time), float)
    jac = lambda u: np.asarray(ctx.model.dfdu(xf, u * ctx.umax, ctx.problem.initial_time), float) * ctx.umax
    try:
        res = _sopt.least_squares(fun, np.zeros(ctx.m), jac=jac, bounds=(-np.ones(ctx.m), np.ones(ctx.m)),
                                  xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=50)
    except Exception:  # noqa: BLE001
        return None
    scale = max(1.0, float(np.max(np.abs(ctx.model.f(xf, ctx.umax, 0.0)))))
    return res.x * ctx.umax if float(np.max(np.abs(res.fun))) <= 1e-12 * scale else None


def _fixed_sample_time(ctx: _Context) -> tuple[_Candidate, dict]:
    """Time-optimal at a fixed sample time T: the least N, then least energy.

    Monotonicity. If x_final is an equilibrium that an admissible input holds
    (time-invariant model, ``f(x_final, u_hold) = 0``, ``|u_hold| <= u_max``),
    feasibility is monotone in N: arrive after N T, then hold. Feasibility
    need *not* be monotone in t_f for fixed N (every interval stretches), so
    ``N T >= t_f*(N)`` is not used as a test; it only proposes N. Each N is
    decided directly: least terminal violation at t_f = N T from several
    starts (the time-optimal input slowed to N T, the previous N's input
    resampled); below ``_FEAS_TOL`` it is feasible. With monotonicity the
    search walks from the proposal down while N-1 is feasible (or up until N
    is); the result certifies N-1 infeasible. Without it every N below the
    first feasible one is tested from 1 up. Infeasibility is that of a local
    least-squares solver from those starts: a certificate relative to them.
    """
    P = ctx.problem
    T = float(P.sample_time)
    Nc = _coarsest(ctx)
    best_t, cands = _time_fixed_N(ctx, Nc)
    ctx.records += [c.record() for c in cands]
    if not best_t.feasible:
        raise NumericalError(f"trajectory.x_final unreachable on {Nc} intervals at any final time: "
                             f"{_describe_violation(ctx, best_t.least_violation)}")
    t_star = best_t.t_f
    v_star = best_t.z[:-1].reshape(Nc, ctx.m)
    monotone = _hold_input(ctx) is not None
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
        tested[N] = (ok, viol)
        sols[N] = v
        ctx.records.append(StartRecord(kind="feasibility", segments=N, t_f=N * T, converged=ok,
                                       iterations=its, terminal_error=viol,
                                       message=f"least scaled terminal error {viol:.3g} from {len(starts)} starts"))
        return ok

    N = int(np.clip(math.ceil(t_star / T - 1e-9), 1, P.max_segments))
    if feasible(N):
        while N > 1 and feasible(N - 1):
            N -= 1
    else:
        while not feasible(N):
            if N >= P.max_segments:
                viol = tested[N][1]
                raise NumericalError(
                    f"trajectory.x_final unreachable with sample_time {T:g} s within max_segments = "
                    f"{P.max_segments} (final time {P.max_segments * T:g} s; the time-optimal final time is "
                    f"about {t_star:.4g} s): least scaled terminal error {viol:.3g} with u at its bounds")
            N += 1
    if not monotone:
        for k in range(1, N - 1):
            if feasible(k):
                N = k
                break
    # least energy among the feasible inputs on N intervals of T
    nlp = _FixedNLP(ctx, N, N * T, ctx.umax, terminal=True)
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


def _quadratic(ctx: _Context) -> _Candidate:
    """Fixed final time, quadratic cost, optional terminal constraint (see the module docstring)."""
    P = ctx.problem
    n, m = ctx.n, ctx.m
    T_f = float(P.final_time)
    N = int(P.segments) if P.segments is not None else int(round(T_f / P.sample_time))
    Qx = P.Qx if P.Qx is not None else np.zeros((n, n))
    Ru = P.Ru if P.Ru is not None else np.zeros((m, m))
    Fx = P.Fx if P.Fx is not None else np.zeros((n, n))
    x_ref = P.x_ref if P.x_ref is not None else (ctx.xf if ctx.xf is not None else np.zeros(n))
    u_ref = P.u_ref if P.u_ref is not None else np.zeros(m)
    x_T = ctx.xf if ctx.xf is not None else x_ref
    aug = _QuadModel(ctx.model, Qx, Ru, x_ref, u_ref, ctx.engine.time_invariant)
    qctx = _Context.__new__(_Context)
    qctx.__dict__.update(ctx.__dict__)
    qctx.engine = _Engine(aug, np.concatenate([ctx.x0, [0.0]]), ctx.s, P.initial_time)
    qctx.lockstep = _Lockstep(qctx.engine, ctx.progress)
    qctx.xmin = np.concatenate([ctx.xmin, [-np.inf]])
    qctx.xmax = np.concatenate([ctx.xmax, [np.inf]])
    qctx.x_scale = np.ones(n)
    u_scale = np.where(np.isfinite(ctx.umax), ctx.umax, np.maximum(1.0, np.abs(u_ref)))
    qctx.x_scale = _state_scale(qctx, N, T_f, np.tile(u_ref / u_scale, N), u_unit=u_scale)
    terminal = bool(P.terminal_constraint)
    nlp = _FixedNLP(qctx, N, T_f, u_scale, terminal=terminal)
    v0 = np.clip(np.tile(u_ref / u_scale, N), nlp.lo, nlp.hi)
    its = 0
    if terminal:
        ok, v0, viol, its = _feasible_at(qctx, N, T_f, [v0, np.zeros_like(v0)], u_scale)
        if not ok:
            ev = qctx.engine.evaluate([_Request(_Traj(), v0.reshape(N, m) * u_scale, nlp.h)])[0]
            raise NumericalError(f"trajectory.x_final unreachable in final_time {T_f:g} s: "
                                 f"{_describe_violation(ctx, ev.x_end[:n] - ctx.xf)} with u at its bounds")
    J0 = [1.0]

    def cost(z: NDArray, ev: _Eval) -> float:
        e = ev.x_end[:n] - x_T
        return float((e @ Fx @ e + ev.x_end[n]) / J0[0])

    def dcost(z: NDArray, ev: _Eval) -> NDArray:
        e = ev.x_end[:n] - x_T
        g = (2.0 * Fx @ e) @ ev.S[-1][:n, : nlp.nv] + ev.S[-1][n, : nlp.nv]
        return g * nlp.col / J0[0]

    ev0 = qctx.engine.evaluate([_Request(_Traj(), v0.reshape(N, m) * u_scale, nlp.h)])[0]
    J0[0] = abs(cost(v0, ev0))
    if not (np.isfinite(J0[0]) and J0[0] > 1e-300):
        J0[0] = 1.0  # the cost vanishes at the start (e.g. at the references): no scale to take
    cand = _run_fixed(qctx, nlp, v0, cost, dcost, tag={"start": 0, "kind": "quadratic", "segments": N},
                      kind="quadratic")
    cand.objective *= J0[0]
    cand.iterations += its
    ctx.records.append(cand.record())
    ctx.engine.stats = qctx.engine.stats
    return cand


# =============================================================================
# BLAS threads
# =============================================================================
#
# Every matrix here is small (at most a few hundred rows), and OpenBLAS's
# thread pool costs far more than it saves on such sizes: on a busy 2-core
# machine SLSQP's internal least-squares step is ~15x slower with the pool
# than without (measured with scipy 1.17, 41 variables). optimize() therefore
# runs with one BLAS thread and restores the previous setting afterwards.


def _single_thread_blas():
    """Context manager: one BLAS thread inside, the previous count restored after."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


# =============================================================================
# The entry point
# =============================================================================


def optimize(model: Any, problem: OptimizeProblem,
             progress: Callable[[dict], None] | None = None) -> OptimizeResult:
    """Compute the ideal input-state response (SPEC section 3).

    Parameters
    ----------
    model : Model
        The plant (:mod:`dlqg_cli.models`), vectorised over leading axes.
    problem : OptimizeProblem
        Validated here with :meth:`OptimizeProblem.validate`.
    progress : callable, optional
        Called (always from the calling thread) with dicts such as
        ``{"start": 0, "kind": "bang-bang", "segments": 20, "phase": "optimize",
        "iteration": 7, "t_f": 1.41, "objective": ..., "violation": 3e-9}``.

    Returns
    -------
    OptimizeResult
        ``x_nodes`` is recomputed with :func:`~dlqg_cli.integrate.integrate_zoh`
        from the returned ``u`` and ``t_samples``. ``converged`` is False when
        the optimiser's end point reaches ``x_final`` but is not certified a
        KKT point; the caller must not treat such a result as converged.

    Raises
    ------
    ConfigError
        The problem definition is inconsistent (the key is named).
    NumericalError
        ``x_final`` is unreachable (the message names the binding constraint
        and the terminal error left), or no start produced a finite trajectory.
    """
    t_start = time.perf_counter()
    problem.validate(int(model.n), int(model.m))
    ctx = _Context(model, problem, progress)
    P = problem
    info: dict[str, Any] = {"time_invariant": ctx.engine.time_invariant}
    with _single_thread_blas(), np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if P.objective == "time" and P.segments is not None:
            best, cands = _time_fixed_N(ctx, int(P.segments))
            ctx.records += [c.record() for c in cands]
            if not best.feasible:
                lv = best.least_violation if best.least_violation is not None else np.full(ctx.n, np.nan)
                raise NumericalError(
                    f"trajectory.x_final unreachable with segments = {P.segments}: no start reached it "
                    f"({_describe_violation(ctx, lv)} left"
                    f"{'' if not ctx.bounded_states else ' within the state bounds'})")
            N = int(P.segments)
            U, h = best.nlp.unpack(best.z)
            t_f = N * ctx.s * h
            objective = t_f
        elif P.objective == "time":
            best, cert = _fixed_sample_time(ctx)
            info["fixed_sample_time"] = cert
            N = best.N
            U, _ = best.nlp.unpack(best.z)
            t_f = N * float(P.sample_time)
            if not best.feasible:
                raise NumericalError(f"trajectory.x_final: the least-energy solve on {N} intervals lost "
                                     f"feasibility ({best.terminal_error:.3g})")
            objective = float(np.sum(U**2) * P.sample_time)
        else:
            best = _quadratic(ctx)
            N = best.N
            U, _ = best.nlp.unpack(best.z)
            t_f = float(P.final_time)
            objective = best.objective
    t0 = float(P.initial_time)
    t_samples = t0 + t_f * (np.arange(N + 1) / N)
    t_samples[-1] = t0 + t_f
    U = np.asarray(U, dtype=float)
    x_nodes = integrate_zoh(model.f, ctx.x0, U, t_samples, ctx.s)
    err = float(np.max(np.abs(x_nodes[-1] - ctx.xf))) if ctx.xf is not None and (
        P.objective == "time" or P.terminal_constraint) else 0.0
    umax = ctx.umax
    on_bound = np.abs(U) >= umax * (1 - 1e-6)
    bound_fraction = float(np.mean(on_bound.any(axis=1))) if np.all(np.isfinite(umax)) else 0.0
    converged = bool(best.converged) and err <= P.terminal_tol
    if ctx.bounded_states:
        over = np.maximum(x_nodes - ctx.xmax, ctx.xmin - x_nodes)
        info["max_state_bound_violation"] = float(np.max(over, initial=-np.inf))
        if info["max_state_bound_violation"] > max(P.terminal_tol, 1e-9):
            converged = False
    info["kkt_residual"] = best.kkt
    info["engine"] = dict(ctx.engine.stats)
    if converged:
        msg = f"converged: {best.kind}, {best.iterations} iterations, KKT residual {best.kkt:.1e}"
    else:
        msg = f"NOT converged ({best.message}; KKT residual {best.kkt:.1e}, terminal error {err:.1e})"
    return OptimizeResult(
        t_samples=t_samples, u=U, t_nodes=node_times(t_samples, ctx.s), x_nodes=x_nodes,
        objective=float(objective), final_time=float(t_f), sample_time=float(t_f / N), segments=N,
        converged=converged, iterations=int(sum(r.iterations for r in ctx.records) + ctx.iterations),
        max_terminal_error=err, solve_seconds=time.perf_counter() - t_start, starts=ctx.records,
        message=msg, substeps=ctx.s, energy=float(np.sum(U**2) * t_f / N), bound_fraction=bound_fraction,
        info=info)
