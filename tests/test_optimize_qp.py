"""The SQP and its subproblem against independent truth: the KKT conditions of a convex QP
(necessary and sufficient), scipy's SLSQP on the same random problems, and a closed-form
minimum of a nonlinear program."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from dlqg_cli.optimize.qp import _Hessian, _qp


def _problem(seed: int, n: int = 8, me: int = 2, mi: int = 3):
    """A strictly convex QP with equalities, inequalities and bounds, feasible at y0 = 0."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    q = rng.normal(size=n) * 3.0
    E = rng.normal(size=(me, n))
    G = rng.normal(size=(mi, n))
    h = -rng.uniform(0.0, 1.0, mi)  # G 0 >= h: y0 = 0 is feasible
    lo, hi = -rng.uniform(0.2, 1.0, n), rng.uniform(0.2, 1.0, n)
    return H, q, E, np.zeros(me), G, h, lo, hi


@pytest.mark.parametrize("seed", range(12))
@pytest.mark.parametrize("mi", [3, 30])  # 30 rows > 8 unknowns: the working sets by QR
def test_qp_satisfies_the_kkt_conditions(seed, mi):
    H, q, E, e, G, h, lo, hi = _problem(seed, mi=mi)
    n = q.size
    y, lam, nu, convex = _qp(_Hessian(np.zeros(n), np.arange(n), H), q, E, e, G, h, lo, hi, np.zeros(n), 200)
    assert convex
    tol = 1e-9  # round-off of O(1) data through a few dense solves
    assert np.max(np.abs(E @ y - e)) <= tol
    assert np.min(G @ y - h) >= -tol and np.all(y >= lo - tol) and np.all(y <= hi + tol)
    assert np.all(nu >= -tol) and np.max(np.abs(nu * (G @ y - h))) <= tol  # sign, complementarity
    r = H @ y + q - E.T @ lam - G.T @ nu  # what the bound multipliers must absorb
    assert np.all(np.where(y <= lo + tol, -r, 0.0) <= tol)  # on a lower bound: r >= 0
    assert np.all(np.where(y >= hi - tol, r, 0.0) <= tol)  # on an upper bound: r <= 0
    free = (y > lo + tol) & (y < hi - tol)
    assert np.max(np.abs(r[free]), initial=0.0) <= tol


@pytest.mark.parametrize("seed", range(6))
def test_qp_agrees_with_slsqp(seed):
    H, q, E, e, G, h, lo, hi = _problem(seed)
    n = q.size
    y, *_ = _qp(_Hessian(np.zeros(n), np.arange(n), H), q, E, e, G, h, lo, hi, np.zeros(n), 200)
    ref = minimize(lambda x: 0.5 * x @ H @ x + q @ x, np.zeros(n), jac=lambda x: H @ x + q, method="SLSQP",
                   bounds=list(zip(lo, hi)), options={"ftol": 1e-14, "maxiter": 500},
                   constraints=[{"type": "eq", "fun": lambda x: E @ x - e, "jac": lambda x: E},
                                {"type": "ineq", "fun": lambda x: G @ x - h, "jac": lambda x: G}])
    assert ref.success
    # a strictly convex QP has one minimiser; SLSQP's own stopping test leaves ~1e-7 in y
    assert np.max(np.abs(y - ref.x)) <= 1e-6


def test_structured_hessian_matches_the_dense_one():
    rng = np.random.default_rng(3)
    n, idx = 9, np.array([1, 4, 6])
    A = rng.normal(size=(3, 3))
    D = rng.uniform(1.0, 2.0, n)
    H = _Hessian(D, idx, A @ A.T)
    dense = np.diag(np.where(np.isin(np.arange(n), idx), 0.0, D))
    dense[np.ix_(idx, idx)] = A @ A.T
    y = rng.normal(size=n)
    assert np.allclose(H.dot(y), dense @ y, rtol=0, atol=1e-14)
    F = np.array([0, 1, 4, 8])
    assert np.allclose(H.sub(F), dense[np.ix_(F, F)], rtol=0, atol=1e-15)


class _Circle:
    """``min z0 + z1 s.t. z0^2 + z1^2 = 2, z1 <= hi1`` (the point is its own evaluation):
    the minimum is (-1, -1) while hi1 >= -1, else (-sqrt(2 - hi1^2), hi1) on the bound."""

    brows = False

    def __init__(self, hi1: float = 3.0):
        self.lo, self.hi = np.array([-3.0, -3.0]), np.array([3.0, hi1])
        self.ctx = type("ctx", (), {"x_scale": np.ones(1)})()

    def ceq(self, ev):
        return np.array([ev @ ev - 2.0])

    def jeq(self, ev, z=None):
        return 2.0 * ev[None, :]

    def t_f(self, z):
        return 0.0


class _Same:
    nodes = False

    def at(self, z, jac):
        return np.asarray(z, float)


@pytest.mark.parametrize("hi1, z_star", [(3.0, (-1.0, -1.0)), (-1.2, (-np.sqrt(2.0 - 1.44), -1.2))])
def test_sqp_reaches_the_closed_form_minimum(hi1, z_star):
    from dlqg_cli.optimize.sqp import _sqp

    nlp = _Circle(hi1)
    z, status, its, msg = _sqp(_Same(), nlp, np.array([2.0, -0.5]), fun=lambda z, ev: float(z.sum()),
                               grad=lambda z, ev: np.ones(2), maxiter=100, ftol=1e-12, emit=lambda e: None,
                               tag={})
    assert status == 0, msg
    assert np.max(np.abs(z - np.array(z_star))) <= 1e-7  # a first-order stop: |z - z*| ~ sqrt(ftol)


def test_qp_saddle_is_not_convex():
    # H = diag(-1, 1), q = 0: y0 = 0 is stationary, a saddle; the QP must say so
    H = np.diag([-1.0, 1.0])
    *_, convex = _qp(_Hessian(np.zeros(2), np.arange(2), H), np.zeros(2), np.zeros((0, 2)), np.zeros(0),
                     np.zeros((0, 2)), np.zeros(0), -np.ones(2), np.ones(2), np.zeros(2), 50)
    assert not convex


def _velocity_bound_time(N: int, vmax: float) -> float:
    """The double integrator 0 -> 1 at rest, |u| <= 1, v <= vmax on N equal intervals of
    length T: the position is T times the sum of the node velocities (the trapezoid is exact
    for piecewise-constant input), each at most min(k T, (N - k) T, vmax), so the least t_f
    = N T solves T sum_k min(k T, (N - k) T, vmax) = 1 (increasing in T: bisection)."""
    k = np.arange(1, N)
    lo, hi = 1e-6, 10.0
    for _ in range(200):
        T = 0.5 * (lo + hi)
        lo, hi = (T, hi) if T * np.minimum(np.minimum(k, N - k) * T, vmax).sum() < 1.0 else (lo, T)
    return N * 0.5 * (lo + hi)


@pytest.mark.parametrize("N", [10, 50])
def test_velocity_bound_time_is_the_closed_form(N):
    # a coast arc on the bound, an LP in disguise
    from dlqg_cli.models import LTI
    from dlqg_cli.optimize import OptimizeProblem, optimize

    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[1.0], segments=N,
                        x_max=[2.0, 0.7])
    r = optimize(LTI([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]]), P)
    assert r.converged, r.message
    # 1e-12: Newton's finish stops at the vertex's semidefinite working sets, so the SQP's
    # optimality_tol and the polish of the terminal state decide (1e-15 here, 6e-13 at N = 100)
    assert abs(r.final_time - _velocity_bound_time(N, 0.7)) <= 1e-12 * r.final_time
