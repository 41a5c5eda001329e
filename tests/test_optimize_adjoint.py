"""The adjoint path of the quadratic objective (dlqg_cli.optimize.adjoint): gradients equal to
the forward sensitivities', and large problems solved to the optimum that dynamic programming
gives independently. Every tolerance carries a one-line reason.
"""

from __future__ import annotations

import numpy as np
import pytest

from dlqg_cli.integrate import integrate_zoh
from dlqg_cli.models import LTI, TwoLink
from dlqg_cli.optimize import OptimizeProblem, optimize
from dlqg_cli.optimize import quadratic as quad
from dlqg_cli.optimize.adjoint import _input_gradient
from dlqg_cli.optimize.engine import _Engine, _Request


def test_adjoint_gradient_equals_forward_sensitivities():
    robot = TwoLink()
    rng = np.random.default_rng(3)
    N, s = 6, 5
    U = rng.uniform(-1, 1, (N, 2)) * [25.0, 9.0]
    eng = _Engine(robot, np.array([0.1, -0.2, 0.3, 0.0]), s)
    ev = eng.evaluate([_Request(U, 0.01, jac=True, nodes=True)])[0]  # forward: every node
    lam = rng.standard_normal(4)
    g_adj = _input_gradient(eng, ev, lam)
    g_fwd = (lam @ ev.S_nodes[-1])[: N * 2].reshape(N, 2)  # row lam' dx_L/dU of the forward sensitivities
    # two orderings of the same products of exact step Jacobians: round-off apart
    np.testing.assert_allclose(g_adj, g_fwd, rtol=1e-11, atol=1e-13 * np.abs(g_fwd).max())


def _dp_reference(A, B, Q, R, F, x0, xT, T_f, N, s):
    """The RK4-discretised LQ problem solved by dynamic programming (backward Riccati).

    One interval of the plant with its running cost appended as a quadrature state,
    integrated by the shared integrate_zoh, is linear in (x, u) for the state and exactly
    quadratic for the cost: both are identified from (n+m)(n+m+3)/2 one-interval runs."""
    n, m = B.shape

    def f_aug(x, u, t):
        xs = x[..., :n]
        L = np.einsum("...i,ij,...j->...", xs, Q, xs) + np.einsum("...i,ij,...j->...", u, R, u)
        return np.concatenate([xs @ A.T + u @ B.T, L[..., None]], axis=-1)

    T = T_f / N

    def interval(z):
        x, u = z[:n], z[n:]
        return integrate_zoh(f_aug, np.concatenate([x, [0.0]]), u[None], np.array([0.0, T]), s)[-1]

    k = n + m
    E = np.eye(k)
    ends = [interval(E[i]) for i in range(k)]
    Phi_Gam = np.stack([e[:n] for e in ends], axis=1)  # x_{+} = [Phi Gamma] z
    M = np.empty((k, k))
    for i in range(k):
        M[i, i] = ends[i][n]
        for j in range(i + 1, k):
            M[i, j] = M[j, i] = (interval(E[i] + E[j])[n] - ends[i][n] - ends[j][n]) / 2.0
    # augmented with a constant 1 for the affine terminal cost
    At = np.zeros((n + 1, n + 1))
    At[:n, :n], At[n, n] = Phi_Gam[:, :n], 1.0
    Bt = np.zeros((n + 1, m))
    Bt[:n] = Phi_Gam[:, n:]
    Mt = np.zeros((n + 1 + m, n + 1 + m))
    idx = list(range(n)) + list(range(n + 1, n + 1 + m))
    Mt[np.ix_(idx, idx)] = M
    P = np.zeros((n + 1, n + 1))
    P[:n, :n], P[:n, n], P[n, :n], P[n, n] = F, -F @ xT, -xT @ F, xT @ F @ xT
    gains = []
    for _ in range(N):
        AB = np.concatenate([At, Bt], axis=1)
        H = Mt + AB.T @ P @ AB
        Hxx, Hxu, Huu = H[: n + 1, : n + 1], H[: n + 1, n + 1 :], H[n + 1 :, n + 1 :]
        K = np.linalg.solve(Huu, Hxu.T)
        gains.append(K)
        P = Hxx - Hxu @ K
        P = 0.5 * (P + P.T)
    x = np.concatenate([x0, [1.0]])
    u = []
    for K in reversed(gains):
        uk = -K @ x
        u.append(uk)
        x = At @ x + Bt @ uk
    return np.array(u)


@pytest.mark.slow
def test_large_quadratic_matches_dynamic_programming():
    # 2 x 50 = 100 inputs: above the dense limit, so adjoint gradients and L-BFGS-B
    A = np.array([[0, 1, 0, 0], [-2, -0.1, 1, 0], [0, 0, 0, 1], [1, 0, -2, -0.1]], float)
    B = np.array([[0, 0], [1, 0], [0, 0], [0, 1]], float)
    Q, R, F = np.diag([1.0, 0.1, 1.0, 0.1]), np.diag([0.1, 0.1]), np.diag([10.0, 1.0, 10.0, 1.0])
    x0, xT = np.array([1.0, 0.0, -0.5, 0.0]), np.zeros(4)
    N, s, T_f = 50, 4, 10.0
    assert N * 2 > quad._DENSE_MAX_INPUTS
    P = OptimizeProblem(objective="quadratic", x_initial=x0, u_max=[np.inf, np.inf], final_time=T_f, segments=N,
                        substeps=s, Qx=Q, Ru=R, Fx=F)
    r = optimize(LTI(A, B), P)
    assert r.converged, r.message
    u_dp = _dp_reference(A, B, Q, R, F, x0, xT, T_f, N, s)
    # the same discrete problem by a Riccati recursion: agreement to solver round-off
    np.testing.assert_allclose(r.u, u_dp, rtol=0, atol=1e-8)


@pytest.mark.slow
def test_bounded_inputs_agree_with_the_dense_path(monkeypatch):
    # an input bound that is active over part of the horizon; the dense SQP + Newton
    # path (forced by raising the limit) is an independent solver of the same problem
    di = LTI([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])
    P = OptimizeProblem(objective="quadratic", x_initial=[1.0, 0.0], u_max=[0.3], final_time=6.0, segments=70,
                        Qx=[1.0, 0.1], Ru=[0.01], Fx=[10.0, 10.0])
    r = optimize(di, P)
    assert r.converged, r.message
    assert np.mean(np.abs(r.u) >= 0.3 * (1 - 1e-9)) > 0.1  # the bound matters
    monkeypatch.setattr(quad, "_DENSE_MAX_INPUTS", 10**6)
    dense = optimize(di, P)
    assert dense.converged, dense.message
    # two solvers, each certified to a KKT residual below 1e-6 relative; the costs agree far closer
    assert abs(r.objective - dense.objective) <= 1e-10 * abs(dense.objective)
    np.testing.assert_allclose(r.u, dense.u, rtol=0, atol=1e-6)
