"""The optimisation problem, its result and the record of each start.

:class:`OptimizeProblem` is what the config's ``[trajectory]`` section
describes (validated against the model's dimensions by
:meth:`OptimizeProblem.validate`); :class:`OptimizeResult` is what
:func:`~dlqg_cli.optimize.optimize` returns; :class:`StartRecord` is one
start of the search, and ``_Candidate`` its working form inside the solvers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..checks import check_psd
from ..errors import ConfigError
from ..integrate import DEFAULT_SUBSTEPS


def _key(section: str, name: str) -> str:
    return f"{section}.{name}" if section else name


def check_state_bounds(x_initial: NDArray, x_final: NDArray | None, x_min: NDArray | None,
                       x_max: NDArray | None, section: str = "trajectory") -> None:
    """The state bounds' rules (the config's and :meth:`OptimizeProblem.validate`'s): ordered,
    not NaN, and holding ``x_initial`` and ``x_final`` (``lo == hi`` pins a state)."""
    n = len(x_initial)
    lo = np.full(n, -np.inf) if x_min is None else np.asarray(x_min, dtype=float)
    hi = np.full(n, np.inf) if x_max is None else np.asarray(x_max, dtype=float)
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
        raise ConfigError("state bounds must not be NaN", key=_key(section, "x_min"))
    if (lo > hi).any():
        i = int(np.argmax(lo > hi))
        raise ConfigError(f"entry {i} ({lo[i]}) is above x_max ({hi[i]})", key=_key(section, "x_min"))
    for name, x, why in (("x_initial", x_initial, ""), ("x_final", x_final, ": the target can never be reached")):
        out = np.zeros(n, dtype=bool) if x is None else (x < lo) | (x > hi)
        if out.any():
            i = int(np.argmax(out))
            raise ConfigError(f"entry {i} ({x[i]}) violates the state bounds x_min/x_max ([{lo[i]}, {hi[i]}]){why}",
                              key=_key(section, name))


def check_whole_samples(final_time: float, sample_time: float, section: str = "trajectory") -> None:
    """``final_time`` must be a whole number (at least one) of ``sample_time``."""
    ratio = final_time / sample_time
    if not np.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
        raise ConfigError(f"final_time {final_time} is not a whole number of sample times {sample_time} "
                          f"(ratio {ratio:.6g})", key=_key(section, "sample_time"))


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
    """The optimisation problem of docs/mathematics.md section 3 (all quantities in model units).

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
    sample_fractions : ndarray, shape (N+1,), optional
        Instants ``t_0 + f_k t_f``, ``0 = f_0 < ... < f_N = 1``, with ``segments = N`` (None: equidistant).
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
        Largest accepted ``|x_i(t_f) - x_final_i|`` (state units) of the exact
        sequential RK4 map (the solver reaches ~1e-14; this only classifies),
        raised per state to its round-off, ``1e-13`` times the largest
        ``|x_i|`` along the trajectory (a target 1e9 away is reached to 1e-5).
    optimality_tol : float
        SLSQP's ``ftol`` on the scaled problem.
    max_iterations : int
        Iteration limit of each solver call.
    Qx, Ru, Fx : ndarray, shapes (n, n), (m, m), (n, n), optional
        Symmetric positive semidefinite weights of the quadratic cost (default
        zero, but not all three zero); flat arrays are diagonals. ``Ru`` must be positive definite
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
    sample_fractions: NDArray | None = None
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
        for name in ("sample_fractions", "x_initial", "x_final", "u_max", "x_min", "x_max", "x_ref", "u_ref"):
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
            return ConfigError(msg, key=_key(section, name))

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
        if (f := self.sample_fractions) is not None:
            if self.sample_time is not None or self.segments is None or f.shape != (self.segments + 1,):
                raise bad("sample_fractions", f"needs segments = N, N + 1 fractions and no sample_time, got "
                          f"{f.size} with segments = {self.segments!r}, sample_time = {self.sample_time!r}")
            if f[0] != 0.0 or f[-1] != 1.0 or not (np.diff(f) > 0).all():
                raise bad("sample_fractions", f"must increase strictly from 0 to 1, got {f.tolist()}")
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
        check_state_bounds(self.x_initial, self.x_final, self.x_min, self.x_max, section)

        if self.objective == "time":
            if self.x_final is None:
                raise bad("x_final", "is required for the time-optimal objective")
            if not np.all(np.isfinite(self.u_max)):
                raise bad("u_max", "time-optimal control needs finite input bounds")
            if self.segments is None and self.sample_time is None:
                raise bad("segments", "the time-optimal objective needs segments or sample_time")
            if self.final_time is not None:
                raise bad("final_time", "must not be set for the time-optimal objective (t_f is the unknown)")
        else:
            if self.final_time is None:
                raise bad("final_time", "is required for the quadratic objective")
            if not (np.isfinite(self.final_time) and self.final_time > 0):
                raise bad("final_time", f"must be > 0, got {self.final_time!r}")
            if self.segments is None and self.sample_time is None:
                raise bad("segments", "the quadratic objective needs segments or sample_time")
            if self.sample_time is not None:
                check_whole_samples(self.final_time, self.sample_time, section)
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
                if getattr(self, name) is not None:
                    check_psd(getattr(self, name), _key(section, name))
            if all(W is None or not np.any(W) for W in (self.Qx, self.Ru, self.Fx)):
                # a zero cost makes every input optimal: the solve would return u = 0 (or, under a
                # terminal constraint, any input reaching x_final) and call it converged
                raise bad("Qx", "the quadratic objective needs a nonzero Qx, Ru or Fx (all zero or unset: "
                                "every input is optimal" + (", set Ru for the least-energy input reaching "
                                "x_final)" if self.terminal_constraint else ")"))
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
    overflowed: bool = False  # the start's trajectory left the floating-point range

    def record(self) -> StartRecord:
        return StartRecord(kind=self.kind, segments=self.N, t_f=self.t_f, objective=self.objective,
                           converged=self.converged, iterations=self.iterations,
                           terminal_error=self.terminal_error, message=self.message)
