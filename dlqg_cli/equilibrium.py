"""The input that holds a plant at rest: solve ``f(x, u, t) = 0`` for ``u`` at a given ``x``.

A state ``x`` is an equilibrium of the plant when some constant input makes
its derivative vanish. With ``n`` equations and ``m <= n`` unknowns the
system is over-determined in general, so it is solved in the least-squares
sense by Gauss-Newton on the model's own Jacobian ``df/du`` (exact, analytic
or complex-step), with a backtracking line search on ``|f|^2``. For a plant
affine in ``u`` (every mechanical model: ``M(q) qdd = u - T(q, qd)``) the
first step is already exact, so the iteration only polishes round-off.

Either the residual reaches round-off level (an equilibrium: the held input is
returned) or it stalls above it (none exists: no input can cancel the part of
``f(x, .)`` outside the range of ``df/du``, e.g. a non-zero velocity); the
latter raises :class:`~dlqg_cli.errors.NumericalError` naming the config key
the state came from and the state components that cannot be held.

:func:`rest_nominal` is the nominal of ``objective = "hold"``: that input held
over ``segments`` samples, the state ``x_initial`` at every integration node
(exactly constant, so the design finds every interval time-invariant and
computes its integrals exactly, however long the horizon). No nonlinear program.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import NumericalError
from .models import Model

if TYPE_CHECKING:
    from .optimize import OptimizeResult

__all__ = ["Equilibrium", "equilibrium_input", "rest_nominal"]

_EPS = float(np.finfo(float).eps)


@dataclass(frozen=True)
class Equilibrium:
    """A state held at rest and the input that holds it.

    Attributes
    ----------
    x : ndarray, shape (n,)
    u : ndarray, shape (m,)
        ``f(x, u, t) = 0`` to :attr:`residual`.
    residual : float
        ``max |f(x, u, t)|`` at the solution.
    scale : float
        The size of the terms of ``f`` the residual is judged against.
    iterations : int
        Gauss-Newton steps taken.
    """

    x: NDArray
    u: NDArray
    residual: float
    scale: float
    iterations: int


def equilibrium_input(
    model: Model,
    x: ArrayLike,
    t: float = 0.0,
    *,
    u_guess: ArrayLike | None = None,
    key: str = "trajectory.x_initial",
    rtol: float = 1e-10,
    max_iter: int = 50,
) -> Equilibrium:
    """The constant input ``u`` with ``f(x, u, t) = 0``, by least-squares Newton.

    Parameters
    ----------
    model : Model
    x : array_like, shape (n,)
        The state to hold.
    t : float
        Time at which ``f`` is evaluated (models may be time-varying).
    u_guess : array_like, shape (m,), optional
        Starting input (default zero).
    key : str
        The config key ``x`` came from, named in the error.
    rtol : float
        Accept when ``max |f| <= rtol * scale``, ``scale`` the largest of
        ``1``, ``max |f(x, 0)|`` and ``max |df/du u|``: the size of the
        terms that have to cancel.
    max_iter : int

    Returns
    -------
    Equilibrium

    Raises
    ------
    NumericalError
        No input holds ``x`` (the least-squares residual stalls above the
        tolerance), or ``f``/``df/du`` are not finite there.
    ValueError
        ``x`` or ``u_guess`` has the wrong shape.
    """
    x = np.array(x, dtype=float)
    n, m = model.n, model.m
    if x.shape != (n,):
        raise ValueError(f"x must have shape ({n},), got {x.shape}")
    u = np.zeros(m) if u_guess is None else np.array(u_guess, dtype=float)
    if u.shape != (m,):
        raise ValueError(f"u_guess must have shape ({m},), got {u.shape}")

    def residual(u: NDArray) -> NDArray:
        r = np.asarray(model.f(x, u, t), dtype=float)
        if not np.all(np.isfinite(r)):
            raise NumericalError(f"{key}: the model's f(x, u) is not finite at x = {x.tolist()}, u = {u.tolist()}")
        return r

    r = residual(u)
    scale = max(1.0, float(np.abs(residual(np.zeros(m))).max()))
    it = 0
    for it in range(1, max_iter + 1):
        J = np.asarray(model.dfdu(x, u, t), dtype=float)
        if not np.all(np.isfinite(J)):
            raise NumericalError(f"{key}: the model's df/du is not finite at x = {x.tolist()}")
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        scale = max(scale, float(np.abs(J @ u).max(initial=0.0)))
        # backtracking on |f|^2: a Gauss-Newton step is a descent direction
        lam, r2 = 1.0, float(r @ r)
        while True:
            u_try = u + lam * step
            r_try = residual(u_try)
            if float(r_try @ r_try) <= r2 or lam < 1e-8:
                break
            lam *= 0.5
        converged_step = np.abs(lam * step).max(initial=0.0) <= 8 * _EPS * max(1.0, np.abs(u_try).max())
        u, r = u_try, r_try
        if np.abs(r).max() <= rtol * scale or converged_step:
            break
    res = float(np.abs(r).max())
    if not res <= rtol * scale:
        worst = np.argsort(-np.abs(r))[: min(3, n)]
        names = getattr(model, "state_names", tuple(f"x{i + 1}" for i in range(n)))
        held = ", ".join(f"d{names[i]}/dt = {r[i]:.3g}" for i in worst if abs(r[i]) > rtol * scale)
        raise NumericalError(
            f"{key}: no constant input holds the plant at rest there (best least-squares input leaves "
            f"{held}; an equilibrium needs f(x, u) = 0, e.g. zero velocities)"
        )
    u.setflags(write=False)
    x.setflags(write=False)
    return Equilibrium(x=x, u=u, residual=res, scale=scale, iterations=it)


def rest_nominal(model: Model, x_initial: ArrayLike, segments: int, sample_time: float, substeps: int, *,
                 u_max: ArrayLike | None = None, initial_time: float = 0.0,
                 section: str = "trajectory") -> "OptimizeResult":
    """The equilibrium at ``x_initial`` held over ``segments`` intervals of ``sample_time``.

    ``x_nodes`` (``segments * substeps + 1`` nodes) all equal ``x_initial``; the
    equilibrium is solved at ``initial_time``. Returns an
    :class:`~dlqg_cli.optimize.OptimizeResult`, ``converged`` true, ``objective`` 0,
    ``iterations`` the Newton steps. Raises :class:`~dlqg_cli.errors.NumericalError`
    when no input holds ``x_initial`` (``<section>.x_initial``), the holding input
    exceeds ``u_max`` (``<section>.u_max``), or a time-varying model does not stay
    at rest under it during the horizon.
    """
    from .integrate import node_times
    from .optimize.problem import OptimizeResult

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
