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

The modules, in the order of a solve
------------------------------------
``problem``      :class:`OptimizeProblem` (in), :class:`OptimizeResult` (out), :class:`StartRecord`.
``driver``       :func:`optimize`: dispatch on the objective, recompute the states, classify.
``engine``       the RK4 map of many (U, h) at once and its exact derivatives (``rk4map``: the
                 compiled loop of a model with numba kernels); ``trajectory``: one member's
                 evaluation, the request for it and the per-start cache.
``transcription`` the nonlinear programs in scaled variables, the job-local cache ``_Point``, scales.
``sqp``, ``qp``   the SQP (damped BFGS, or the exact Hessian of the Lagrangian: Newton's step on
                 the KKT conditions) and its active-set QP.
``solve``, ``kkt``  the terminal polish and least violation; the first-order certificate.
``starts``, ``switching``, ``fine_grid``  time-optimal on N intervals: starts on a coarse grid, the
                 coarse optimum carried to N by its switch times, finished by Newton's KKT step.
``sample_time``  fixed T: least N, then least energy; the reusable T-independent coarse solve
                 (:class:`CoarseSolution`, :func:`coarse_time_optimal`).
``quadratic``, ``adjoint``  fixed final time: the solver chain, the quadratic cost; large problems
                 take their gradients by adjoint sweeps (O(N) memory).
``footprint``    the memory and least time of these arrays (:mod:`dlqg_cli.budget`).

Convergence and failure
-----------------------
:func:`optimize` *raises* :class:`~dlqg_cli.errors.NumericalError` when the
target is unreachable (no start reaches ``x_final``; the message names the
binding constraint and the terminal error left). A run that reaches
``x_final`` to ``terminal_tol`` but whose optimiser did not report
convergence is *returned* with ``converged=False`` and an explanatory
``message``: the CLI must refuse to write it as a converged artifact.
"""

from .driver import optimize
from .problem import OptimizeProblem, OptimizeResult, StartRecord
from .sample_time import CoarseSolution, coarse_time_optimal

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
