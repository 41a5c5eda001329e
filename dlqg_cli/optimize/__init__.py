"""optimize: the ideal input-state response under a piecewise-constant input (docs/mathematics.md section 3).

The optimal control problem is transcribed by *control parameterisation*
(Teo et al.): the unknowns are the held inputs ``u_0 .. u_{N-1}`` and, for
free final time, ``t_f``. The state is never an unknown of the nonlinear
program: it is the exact output of the shared fixed-step RK4 map of
:mod:`dlqg_cli.integrate` (``substeps`` steps of length ``h = t_f / (N s)``
per sampling interval), so integrating the returned input with
:func:`~dlqg_cli.integrate.integrate_zoh` reproduces the returned states to
round-off (final results are always recomputed with it).

Three problems are solved:

``time``, fixed ``segments`` N
    minimise ``t_f`` subject to ``|u_i| <= u_max_i``, ``x(t_f) = x_final`` and
    optional state bounds at every integration node; ``T = t_f / N`` is an
    output.
``time``, fixed ``sample_time`` T
    the least N for which ``x_final`` is reachable in ``N T``, then among the
    feasible inputs on that grid the one of least control energy
    ``sum_k |u_k|^2 T``.
``quadratic``, fixed ``final_time``
    minimise ``Psi + int_0^{t_f} L dt`` with
    ``Psi = (x(t_f) - x_T)' Fx (x(t_f) - x_T)`` (``x_T = x_final`` when given,
    else ``x_ref``) and ``L = (x - x_ref)' Qx (x - x_ref) + (u - u_ref)' Ru (u - u_ref)``
    (``x_ref`` defaults to ``x_final`` if given, else 0; ``u_ref`` to 0)
    (no factors 1/2), optionally subject to ``x(t_f) = x_final``.

How the parts fit (each module's docstring says more)
-----------------------------------------------------
``problem``
    :class:`OptimizeProblem` (the input), :class:`OptimizeResult` (the
    output), :class:`StartRecord` (one start of the search).
``trajectory``, ``engine``, ``rk4map``, ``derivatives``
    the RK4 map of many (U, h) at once (``_Engine``: one compiled loop over
    the model's numba kernel, ``rk4map``, where it has one; the numpy RK4
    otherwise) and its exact derivatives (``derivatives``); ``trajectory``
    holds one member's evaluation and the per-start cache.
``transcription``
    the nonlinear programs in scaled variables (time-optimal, fixed final
    time, state bounds) and the job-local evaluation cache ``_Point``.
``sqp``, ``qp``, ``solve``, ``fixed``
    the SQP (damped BFGS, or the exact Hessian of the Lagrangian: Newton's
    step on the KKT conditions) and its active-set QP (``qp``); the terminal
    polish, least-violation (feasibility) solves (``solve``); their chains
    for the fixed-final-time problems.
``kkt``
    the first-order certificate, the bound multipliers eliminated in
    closed form (O(nz) where one dense bounded least-squares solve was O(nz^4)).
``starts``, ``switching``, ``fine_grid``
    the robust time-optimal search on N intervals: starts on a coarse grid
    until one converges (``starts``), then the coarse optimum carried to N by its switch
    times (``switching``) and finished by Newton's KKT step (``fine_grid``).
``sample_time``, ``quadratic``, ``adjoint``
    the fixed-T (least N, least energy) and quadratic-cost problems; large
    quadratic problems take their gradients by adjoint sweeps (O(N) memory).
``coarse``
    the T-independent coarse solve of fixed-T problems as a reusable
    :class:`CoarseSolution` (:func:`coarse_time_optimal`; sweeps pass it to
    ``optimize(..., coarse=...)``).
``driver``
    :func:`optimize`: dispatch on the objective, recompute the states,
    classify convergence.
``footprint``
    the memory and least time of these arrays, checked before a solve (:mod:`dlqg_cli.budget`).

Convergence and failure
-----------------------
:func:`optimize` *raises* :class:`~dlqg_cli.errors.NumericalError` when the
target is unreachable (no start reaches ``x_final``; the message names the
binding constraint and the terminal error left). A run that reaches
``x_final`` to ``terminal_tol`` but whose optimiser did not report
convergence is *returned* with ``converged=False`` and an explanatory
``message``: the CLI must refuse to write it as a converged artifact.
"""

from .coarse import CoarseSolution, coarse_time_optimal
from .driver import optimize
from .problem import OptimizeProblem, OptimizeResult, StartRecord

__all__ = [
    "OptimizeProblem",
    "OptimizeResult",
    "StartRecord",
    "optimize",
    "CoarseSolution",
    "coarse_time_optimal",
]


# calling this module runs the API's stage function of its name (dlqg_cli._stage_module)
import sys as _sys  # noqa: E402

from .._stage_module import StageModule as _StageModule  # noqa: E402

_sys.modules[__name__].__class__ = _StageModule
