"""optimize: the ideal input-state response under a piecewise-constant input (docs/mathematics.md section 3).

The unknowns are the held inputs and, for free final time, ``t_f``; the states are the exact
output of the fixed-step RK4 map of :mod:`dlqg_cli.integrate`, so
:func:`~dlqg_cli.integrate.integrate_zoh` of the returned input reproduces the returned states to
round-off. Problems (:class:`OptimizeProblem`): least ``t_f`` on N intervals; least N at a sample
time T, then least energy; a quadratic cost over a fixed final time.

:func:`optimize` raises :class:`~dlqg_cli.errors.NumericalError` when no start reaches
``x_final``; a result that fails a check (terminal error, state bounds, solver convergence, KKT
certificate) is returned with ``converged=False`` and a ``message`` saying why.
"""

from .driver import optimize
from .problem import OptimizeProblem, OptimizeResult, StartRecord

__all__ = ["OptimizeProblem", "OptimizeResult", "StartRecord", "optimize"]


# calling this module runs the API's stage function of its name (dlqg_cli._stage_module)
import sys as _sys  # noqa: E402

from .._stage_module import StageModule as _StageModule  # noqa: E402

_sys.modules[__name__].__class__ = _StageModule
