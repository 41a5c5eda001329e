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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import NumericalError
from .models import Model

__all__ = ["Equilibrium", "equilibrium_input"]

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
