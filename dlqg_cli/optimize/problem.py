"""The problem (the config's ``[trajectory]``), the result, the record of each start, and
``_Candidate``, a start's working form inside the solvers."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..checks import _key, check_grid, check_objective_keys, check_psd, frozen
from ..errors import ConfigError
from ..integrate import DEFAULT_SUBSTEPS


@dataclass(frozen=True, eq=False)
class OptimizeProblem:
    """The optimisation problem of docs/mathematics.md section 3, in model units; arrays are stored
    read-only, instances compare by identity.

    Attributes
    ----------
    objective : {"time", "quadratic"}
        Time-optimal (free final time), or fixed final time with the quadratic cost
        ``(x(t_f) - x_T)' Fx (...) + int (x - x_ref)' Qx (...) + (u - u_ref)' Ru (...) dt`` (no
        factors 1/2; ``x_T = x_final`` if given, else ``x_ref``).
    x_initial : ndarray, shape (n,)
        ``x(t_0)``.
    x_final : ndarray, shape (n,), optional
        Target ``x(t_f)``; required for ``"time"`` and for a terminal constraint.
    u_max : ndarray, shape (m,)
        Input bounds ``|u_i| <= u_max_i``, all ``> 0``; ``inf`` allowed for ``"quadratic"``.
    segments, sample_time : int, float, optional
        N intervals or sample time T, exactly one (a quadratic problem's ``N = final_time / T``);
        a quadratic problem given both has ``final_time = N T``.
    final_time : float, optional
        Duration ``t_f - t_0`` of the quadratic problem (must be None for ``"time"``).
    sample_fractions : ndarray, shape (N+1,), optional
        Instants ``t_0 + f_k t_f``, ``0 = f_0 < ... < f_N = 1``, with ``segments = N`` (None: equidistant).
    initial_time : float
        ``t_0`` (only matters for time-varying models).
    substeps : int
        RK4 steps per sampling interval.
    x_min, x_max : ndarray, shape (n,), optional
        State bounds at every integration node; ``-inf``/``inf`` entries (or None): unbounded.
    max_segments : int
        Largest N the fixed-T search may use.
    starts, seed : int
        Most starts of the time-optimal search (>= 1), tried until one converges: ``bang-bang``,
        ``bang-bang-mirrored`` (m >= 2), then ``random-k`` bang-bang guesses seeded by ``seed``.
    terminal_tol : float
        Largest accepted ``|x_i(t_f) - x_final_i|`` (state units) of the RK4 map (the solver
        reaches ~1e-14; this only classifies), raised per state to ``1e-13`` times the largest
        ``|x_i|`` on the trajectory or of the target (a target 1e9 away is accepted to 1e-4).
    optimality_tol : float
        The SQP's stopping tolerance on the scaled problem (predicted decrease and violation).
    max_iterations : int
        Iteration limit of each solver call.
    Qx, Ru, Fx : ndarray, shapes (n, n), (m, m), (n, n), optional
        Symmetric positive semidefinite weights of the quadratic cost (default zero, not all
        three); flat arrays are diagonals. ``Ru`` positive definite if some bound is infinite.
    x_ref, u_ref : ndarray, shapes (n,), (m,), optional
        References of the quadratic cost (default: ``x_final`` if given, else zero; zero).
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
        if self.objective == "quadratic" and self.final_time is None and self.segments is not None \
                and self.sample_time is not None:  # segments samples of sample_time: the horizon and N
            object.__setattr__(self, "final_time", self.segments * self.sample_time)
            object.__setattr__(self, "sample_time", None)
        for name in ("sample_fractions", "x_initial", "x_final", "u_max", "x_min", "x_max", "x_ref", "u_ref",
                     "Qx", "Ru", "Fx"):
            if (v := getattr(self, name)) is not None:
                a = frozen(v)
                object.__setattr__(self, name, frozen(np.diag(a)) if name in ("Qx", "Ru", "Fx") and a.ndim == 1 else a)

    def validate(self, n: int, m: int, section: str = "trajectory") -> None:
        """Check the definition against a model with ``n`` states and ``m`` inputs.

        Raises
        ------
        ConfigError
            Naming the offending key as ``"<section>.<field>"``.
        """

        def bad(name: str, msg: str) -> ConfigError:
            return ConfigError(msg, key=_key(section, name))

        if self.objective not in ("time", "quadratic"):
            raise bad("objective", f"must be 'time' or 'quadratic', got {self.objective!r}")
        for name in ("x_initial", "u_max"):
            if getattr(self, name) is None:
                raise bad(name, "is required")
        for name, want in (("x_initial", (n,)), ("x_final", (n,)), ("Qx", (n, n)), ("Ru", (m, m)), ("Fx", (n, n)),
                           ("x_ref", (n,)), ("u_ref", (m,)), ("u_max", (m,)), ("x_min", (n,)), ("x_max", (n,))):
            if (v := getattr(self, name)) is not None and v.shape != want:
                raise bad(name, f"expected shape {want}, got {v.shape}")
            bound = name in ("u_max", "x_min", "x_max")  # bounds may be infinite
            if v is not None and not bound and not np.all(np.isfinite(v)):
                raise bad(name, "must be finite")
        if np.any(np.isnan(self.u_max)) or np.any(self.u_max <= 0):
            raise bad("u_max", f"every bound must be > 0, got {self.u_max.tolist()}")
        for name in ("segments", "substeps", "max_segments", "starts", "max_iterations"):
            if (v := getattr(self, name)) is not None and (int(v) != v or v < 1):
                raise bad(name, f"must be an integer >= 1, got {v!r}")
        for name in ("sample_time", "final_time", "terminal_tol", "optimality_tol"):
            if (v := getattr(self, name)) is not None and not (np.isfinite(v) and v > 0):
                raise bad(name, f"must be > 0, got {v!r}")
        if (f := self.sample_fractions) is not None:
            if self.sample_time is not None or self.segments is None or f.shape != (self.segments + 1,):
                raise bad("sample_fractions", f"needs segments = N, N + 1 fractions and no sample_time, got "
                          f"{f.size} with segments = {self.segments!r}, sample_time = {self.sample_time!r}")
            check_grid(f, _key(section, "sample_fractions"), fractions=True)
        check_objective_keys({f.name: getattr(self, f.name) for f in fields(self)}, section)
        if self.objective == "time":
            if not np.all(np.isfinite(self.u_max)):
                raise bad("u_max", "time-optimal control needs finite input bounds")
            return
        for name in ("Qx", "Ru", "Fx"):
            if (W := getattr(self, name)) is not None:
                check_psd(W, _key(section, name))
        if all(W is None or not np.any(W) for W in (self.Qx, self.Ru, self.Fx)):
            # every input would be optimal: the solve would return u = 0 (or any input reaching
            # x_final) and call it converged
            raise bad("Qx", "the quadratic objective needs a nonzero Qx, Ru or Fx (all zero or unset: "
                            "every input is optimal" + (", set Ru for the least-energy input reaching "
                            "x_final)" if self.terminal_constraint else ")"))
        if not np.all(np.isfinite(self.u_max)) and (self.Ru is None or np.linalg.eigvalsh(self.Ru).min() <= 0):
            raise bad("Ru", "must be positive definite when some input is unbounded")


@dataclass
class StartRecord:
    """What one start of the search tried and found.

    Attributes
    ----------
    kind : str
        ``"bang-bang"``, ``"bang-bang-mirrored"``, ``"random-k"``, ``"ascent"``; a coarse result
        carried to N ``"<coarse kind>>[switching>]N"`` (``"bang-bang>switching>20"``); fixed T
        ``"feasibility"`` (one N tested), ``"min-energy"``; ``"quadratic"``.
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
        ``max |x(t_f) - x_final|`` of the start's result (0 without a target; ``feasibility``:
        the least scaled terminal error).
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
        ``t_f - t_0`` (fixed N), the control energy ``sum_k |u_k|^2 T`` (fixed T) or the
        quadratic cost.
    final_time : float
        ``t_f - t_0``.
    sample_time : float
        ``t_f / N`` (the mean interval on aperiodic instants).
    segments : int
        N.
    converged : bool
        The optimiser converged to a KKT-certified point within ``terminal_tol`` of ``x_final``
        (if targeted) and the state bounds.
    iterations : int
        Total solver iterations over all starts and phases.
    max_terminal_error : float
        ``max |x_nodes[-1] - x_final|`` (0 when ``x_final`` is not imposed).
    solve_seconds : float
        Wall time of :func:`optimize`.
    starts : list of StartRecord
        What each start tried.
    message : str
        Human-readable summary.
    substeps : int
        RK4 steps per interval.
    energy : float
        ``sum_k |u_k|^2 (t_{k+1} - t_k)``.
    bound_fraction : float
        Fraction of intervals on which at least one input is on its bound (to 1e-6 relative).
    info : dict
        Diagnostics: ``time_invariant``, ``kkt_residual``, ``engine`` (evaluation counts), and
        where they apply ``fixed_sample_time``, ``max_state_bound_violation``.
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
    nlp: Any
    z: NDArray | None = None
    start: int = 0  # the index its progress events carry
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
    kkt: float = math.inf
    overflowed: bool = False  # the start's trajectory left the floating-point range

    def tag(self, phase: str) -> dict[str, Any]:
        """The head of its progress events in ``phase``."""
        return {"start": self.start, "kind": self.kind, "segments": self.N, "phase": phase}

    def record(self) -> StartRecord:
        return StartRecord(kind=self.kind, segments=self.N, t_f=self.t_f, objective=self.objective,
                           converged=self.converged, iterations=self.iterations,
                           terminal_error=self.terminal_error, message=self.message)
