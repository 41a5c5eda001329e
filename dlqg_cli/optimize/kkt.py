"""The first-order (KKT) certificate of an end point, in O(nz) memory and time.

For ``min f s.t. ceq = 0, cin >= 0, lo <= z <= hi`` the multipliers (``lambda`` free for the
equalities, ``nu >= 0`` for the active inequalities and bounds) are fitted to
``g = J' lambda + A' nu (+ bound terms)``; the residual is the largest misfit relative to ``max |g|``.

A bound's unit column absorbs only its own row's misfit, of the sign it allows, so the bound
multipliers are eliminated exactly: a row on its upper bound contributes ``max(r_i, 0)^2``, on its
lower ``min(r_i, 0)^2``, a free one ``r_i^2`` (``r = g - D x``, D the few dense columns). With the
unit columns, one bounded solve (BVLS) is O(nz^4) at a bang-bang optimum: 6.5 s of a 7.8 s solve
(double integrator, N = 600). The convex C^1 piecewise quadratic left is minimised by semismooth
Newton steps with backtracking until the contributing rows settle; its fitted ``D x`` are unique, so
the residual is the dense solve's (to its 1e-14). Unsettled, the last misfit is returned, no smaller
than the minimum: the certificate may then refuse a point, never wrongly pass it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from .engine import _Eval


_MAX_NEWTON = 50  # semismooth Newton steps at most (3-6 seen: the rows change little)


def _kkt_residual(nlp: Any, ev: _Eval, z: NDArray, g: NDArray, active_tol: float = 1e-9) -> float:
    """``max |g - J' lambda - A' nu - bound terms| / max(max |g|, 1)`` at the best multipliers.

    ``nlp`` gives ``jeq`` (ne, nz), ``cin``/``jin`` (state bounds), ``lo``, ``hi``; ``ev`` is its
    evaluation at ``z`` (nz,) with sensitivities, ``g`` (nz,) the objective gradient there. Also
    certifies vertices (every variable on a bound, the double integrator), where the free variables
    alone do not determine the multipliers."""
    Je, act = nlp.jeq(ev, z), nlp.cin(ev, z) <= 1e-9  # the active state bounds (none without state bounds)
    D = np.concatenate([Je, nlp.jin(ev, z)[act]]).T  # the dense columns, one per multiplier (F-ordered)
    lo_b = np.append(np.full(Je.shape[0], -np.inf), np.zeros(int(act.sum())))  # their lower bounds
    upper = nlp.hi - z <= active_tol  # g = ... - nu_u e_i for an upper bound z_i <= hi_i
    lower = z - nlp.lo <= active_tol
    D = D / np.maximum(np.sqrt(np.sum(D * D, axis=0)), 1e-300)
    r = _reduced_fit(D, g, upper, lower, lo_b)
    # the objectives are scaled to O(1) with O(1) variables: an absolute floor of 1
    return float(np.max(np.abs(r), initial=0.0)) / max(float(np.max(np.abs(g))), 1.0)


def _projected_gradient_residual(z: NDArray, g: NDArray, lo: NDArray, hi: NDArray, active_tol: float = 1e-9) -> float:
    """The certificate of ``min f s.t. lo <= z <= hi`` alone (no dense columns): the largest
    gradient component no bound multiplier of the right sign balances, relative to ``max(|g|, 1)``."""
    r = _one_sided(g, hi - z <= active_tol, z - lo <= active_tol)
    return float(np.max(np.abs(r), initial=0.0)) / max(float(np.max(np.abs(g), initial=0.0)), 1.0)


def _one_sided(r: NDArray, upper: NDArray, lower: NDArray) -> NDArray:
    """The misfit left once the bound multipliers absorbed what their sign allows."""
    return np.where((upper & (r < 0.0)) | (lower & (r > 0.0)), 0.0, r)


def _reduced_fit(D: NDArray, g: NDArray, upper: NDArray, lower: NDArray, lo_b: NDArray) -> NDArray:
    """Semismooth Newton on the dense multipliers; the residual (of the last step if it did not settle)."""
    x = np.zeros(D.shape[1])  # feasible: nu >= 0 holds at 0

    def merit(x: NDArray) -> tuple[float, NDArray]:
        rr = _one_sided(g - D @ x, upper, lower)
        return float(rr @ rr), rr

    free = ~(upper | lower)
    F, rr = merit(x)
    for _ in range(_MAX_NEWTON):
        C = free | (rr != 0.0)  # the rows that contribute curvature at x
        xn = _fit_rows(D[C], g[C], lo_b)
        Fn, rn = merit(xn)
        d, alpha = xn - x, 1.0
        while Fn > F and alpha > 1e-12:  # F is convex and C^1: a short enough step descends
            alpha *= 0.5
            Fn, rn = merit(x + alpha * d)
        if Fn > F:
            return rr  # no descent left at round-off: x is the minimum
        x = x + alpha * d
        if alpha == 1.0 and np.array_equal(free | (rn != 0.0), C):  # settled
            return rn
        F, rr = Fn, rn
    return rr


def _fit_rows(Dc: NDArray, gc: NDArray, lo_b: NDArray) -> NDArray:
    """Least squares of the contributing rows (zeros if none), ``nu >= 0`` for the inequality multipliers."""
    if not np.any(np.isfinite(lo_b)):
        return np.linalg.lstsq(Dc, gc, rcond=None)[0]
    from scipy.optimize import lsq_linear  # only problems with state bounds get here

    return lsq_linear(Dc, gc, bounds=(lo_b, np.full(lo_b.size, np.inf)), method="bvls", tol=1e-14, lsmr_tol=None).x
