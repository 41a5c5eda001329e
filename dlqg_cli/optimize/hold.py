"""``objective = "hold"``: the nominal is the plant at rest at ``x_initial``, no nonlinear program.

The held input is the one that makes ``f(x_initial, u, t_0) = 0``
(:func:`~dlqg_cli.equilibrium.equilibrium_input`, least-squares Newton on the
model's Jacobian), over ``segments`` samples of ``sample_time``. The nominal
state is ``x_initial`` at every integration node: exactly constant, so the
design finds every interval time-invariant and computes its integrals
exactly (Van Loan), however long the horizon.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..equilibrium import equilibrium_input
from ..errors import NumericalError
from ..integrate import node_times
from .problem import OptimizeResult

__all__ = ["hold"]


def hold(
    model: Any,
    x_initial: ArrayLike,
    segments: int,
    sample_time: float,
    substeps: int,
    *,
    u_max: ArrayLike | None = None,
    initial_time: float = 0.0,
    section: str = "trajectory",
) -> OptimizeResult:
    """The equilibrium at ``x_initial`` held over ``segments`` intervals of ``sample_time``.

    Parameters
    ----------
    model : Model
    x_initial : array_like, shape (n,)
    segments : int
        N.
    sample_time : float
        T; the horizon is ``N T``.
    substeps : int
        RK4 steps per interval of the returned ``x_nodes`` (all equal to ``x_initial``).
    u_max : array_like, shape (m,), optional
        Input bounds the holding input must respect.
    initial_time : float
        ``t_0``; the equilibrium is solved there (a time-varying model may not
        stay at rest: that is checked at every sample).
    section : str
        Config section named in errors.

    Returns
    -------
    OptimizeResult
        ``converged`` true, ``objective`` 0, ``iterations`` the Newton steps.

    Raises
    ------
    NumericalError
        No input holds ``x_initial`` (``trajectory.x_initial``), the holding
        input exceeds ``u_max`` (``trajectory.u_max``), or a time-varying
        model does not stay at rest under it.
    """
    start = time.perf_counter()
    N, s, T = int(segments), int(substeps), float(sample_time)
    eq = equilibrium_input(model, x_initial, initial_time, key=f"{section}.x_initial")
    if u_max is not None:
        over = np.abs(eq.u) > np.asarray(u_max, dtype=float)
        if np.any(over):
            i = int(np.argmax(over))
            raise NumericalError(
                f"{section}.u_max: holding x_initial needs {model.input_names[i]} = {eq.u[i]:.6g}, beyond its "
                f"bound {float(np.asarray(u_max)[i]):.6g}")
    t = initial_time + T * np.arange(N + 1)
    t[-1] = initial_time + N * T
    # a time-varying model must be at rest at every sample under the same input
    drift = np.abs(np.asarray(model.f(np.broadcast_to(eq.x, (N + 1, model.n)), np.broadcast_to(eq.u, (N + 1, model.m)),
                                      t), dtype=float)).max()
    if not drift <= 1e-10 * eq.scale:
        raise NumericalError(f"{section}.x_initial: the model does not stay at rest there under the holding input "
                             f"(|dx/dt| reaches {drift:.3g} during the horizon: a time-varying equilibrium)")
    u = np.broadcast_to(eq.u, (N, model.m)).copy()
    x_nodes = np.broadcast_to(eq.x, (N * s + 1, model.n)).copy()
    return OptimizeResult(
        t_samples=t, u=u, t_nodes=node_times(t, s), x_nodes=x_nodes, objective=0.0, final_time=N * T,
        sample_time=T, segments=N, converged=True, iterations=eq.iterations, max_terminal_error=0.0,
        solve_seconds=time.perf_counter() - start, starts=[],
        message=f"held at rest: equilibrium input by least-squares Newton, residual {eq.residual:.1e}",
        substeps=s, energy=float(np.sum(u**2) * T), bound_fraction=0.0 if u_max is None else float(
            np.mean(np.any(np.abs(u) >= np.asarray(u_max) * (1 - 1e-6), axis=1))),
        info={"equilibrium_residual": eq.residual})
