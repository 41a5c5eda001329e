"""optimize: the ideal input-state response under a piecewise-constant input (docs/mathematics.md section 3).

Control parameterisation: the unknowns are the held inputs ``u_0 .. u_{N-1}``
and, for free final time, ``t_f``; the states are the exact output of the
fixed-step RK4 map of :mod:`dlqg_cli.integrate` (``substeps`` steps of
``h = t_f / (N s)`` per interval), so :func:`~dlqg_cli.integrate.integrate_zoh`
of the returned input reproduces the returned states to round-off.

Problems: ``time`` with fixed N (least ``t_f``, ``|u_i| <= u_max_i``,
``x(t_f) = x_final``, optional state bounds at every node); ``time`` with fixed
T (least N reaching ``x_final``, then least energy ``sum_k |u_k|^2 T``);
``quadratic`` with fixed ``final_time`` (least
``(x(t_f) - x_T)' Fx (...) + int (x - x_ref)' Qx (...) + (u - u_ref)' Ru (...) dt``,
no factors 1/2, ``x_T = x_final`` if given else ``x_ref``, ``x_ref`` defaulting
to ``x_final`` or 0, ``u_ref`` to 0; optionally ``x(t_f) = x_final``).

Modules: ``problem`` (in/out types), ``driver`` (:func:`optimize`), ``engine``,
``rk4map`` (the RK4 map and its derivatives), ``transcription``
(the scaled NLP), ``sqp``, ``qp``, ``solve``, ``kkt`` (SQP, QP, polish,
certificate), ``starts``, ``switching`` (fixed N),
``sample_time`` (fixed T), ``quadratic``, ``adjoint`` (fixed final time),
``footprint`` (memory and time estimate).

:func:`optimize` raises :class:`~dlqg_cli.errors.NumericalError` when no start
reaches ``x_final``; a result that fails a check (terminal error, state bounds,
solver convergence, KKT certificate) is returned with ``converged=False`` and a
``message`` saying why, and the CLI must not write it as converged.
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
