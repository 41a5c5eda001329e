"""Tests of the design stage's numerical core (docs/mathematics.md section 5): dlqg_cli.design.

Independent references used here: Van Loan block-matrix exponentials (as in
MATLAB's lqrd/kalmd) written from scratch with scipy.linalg.expm, scipy's
algebraic Riccati solvers, scipy.integrate.solve_ivp at tight tolerance, and
a Monte-Carlo run of the compensator equations of docs/mathematics.md 5.4.

Input contract: the per-interval half-step grid of the linearize stage,
``t_grid`` (N, 2s+1), ``A`` (N, 2s+1, n, n), ``B`` (N, 2s+1, n, m). The
two-link inputs are built by the real pipeline: a nominal from
``integrate_zoh`` under a piecewise-constant input, linearised by
``dlqg_cli.linearize.linearize``.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from dlqg_cli.design import (
    Design,
    IntervalIntegrals,
    cost_to_go,
    design,
    digital_regulator,
    discrete_weights,
    emulated_gains,
    expected_cost_moments,
    expected_cost_optimal,
    interval_integrals,
    one_step_predictor,
)
from dlqg_cli.errors import NumericalError
from dlqg_cli.integrate import integrate_zoh
from dlqg_cli.linearize import linearize
from dlqg_cli.models import TwoLink

# ----------------------------------------------------------------------------- helpers


def half_grid(t_samples: np.ndarray, s: int) -> np.ndarray:
    """The per-interval half-step grid of the input contract, shape (N, 2s+1)."""
    t = np.asarray(t_samples, float)
    frac = np.arange(2 * s + 1) / (2 * s)
    return t[:-1, None] + np.diff(t)[:, None] * frac


def rel(a, b) -> float:
    """Largest entry error relative to the largest entry of the reference."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / np.abs(b).max())


def vanloan_lqrd(A, B, Q0, R0, T):
    """Phi, Gamma, Q, M, R of one interval by Van Loan (1978), as MATLAB's lqrd does."""
    n, m = B.shape
    F = np.zeros((n + m, n + m))
    F[:n, :n], F[:n, n:] = A, B
    W = sla.block_diag(Q0, R0)
    E = sla.expm(np.block([[-F.T, W], [np.zeros_like(F), F]]) * T)
    E12, E22 = E[: n + m, n + m :], E[n + m :, n + m :]
    Om = E22.T @ E12  # int_0^T e^{F's} blkdiag(Q0,R0) e^{Fs} ds
    return E22[:n, :n], E22[:n, n:], Om[:n, :n], Om[:n, n:], Om[n:, n:]


def vanloan_kalmd(A, Xi, T):
    """Discrete process-noise covariance int_0^T e^{As} Xi e^{A's} ds (Van Loan, as in kalmd)."""
    n = A.shape[0]
    E = sla.expm(np.block([[-A, Xi], [np.zeros((n, n)), A.T]]) * T)
    return E[n:, n:].T @ E[:n, n:]


def closed_V(A, Xi, Q0, T):
    """V = int_0^T tr(Q0 W(t)) dt from one bigger exponential of the vectorised W equation.

    With w = vec(W): dw/dt = (I kron A + A kron I) w + vec(Xi) c, dc/dt = 0,
    dv/dt = vec(Q0')' w; v(T) is one entry of expm(.) applied to (v, w, c) = (0, 0, 1).
    """
    n = A.shape[0]
    K = np.kron(np.eye(n), A) + np.kron(A, np.eye(n))  # column-major vec
    d = n * n + 2
    G = np.zeros((d, d))
    G[0, 1 : 1 + n * n] = Q0.T.ravel(order="F")
    G[1 : 1 + n * n, 1 : 1 + n * n] = K
    G[1 : 1 + n * n, -1] = Xi.ravel(order="F")
    return sla.expm(G * T)[0, -1]


def lti_problem(seed: int = 0, n: int = 3, m: int = 2, p: int = 2, scale: float = 1.0):
    """A small, well-scaled random LTI plant with weights and noise."""
    rng = np.random.default_rng(seed)
    A = scale * (0.6 * rng.standard_normal((n, n)) - 0.2 * np.eye(n))
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((p, n))
    G = rng.standard_normal((n, n))
    Q0 = G @ G.T / n + 0.5 * np.eye(n)
    R0 = np.diag(rng.uniform(0.5, 2.0, m))
    F0 = 3.0 * np.eye(n)
    H = rng.standard_normal((n, n))
    Xi = 0.3 * (H @ H.T / n + 0.2 * np.eye(n))
    Sigma0 = 0.2 * np.eye(n)
    Theta = 0.05 * np.eye(p)
    dx0_mean = rng.standard_normal(n)
    return dict(A=A, B=B, C=C, Q0=Q0, R0=R0, F0=F0, Xi=Xi, Sigma0=Sigma0, Theta=Theta, dx0_mean=dx0_mean)


def lti_design_inputs(prob: dict, t_samples: np.ndarray, s: int) -> dict:
    """The design() keyword arguments for an LTI plant on a given sampling grid."""
    tg = half_grid(t_samples, s)
    N = t_samples.size - 1
    return dict(
        t_samples=t_samples,
        t_grid=tg,
        A=np.broadcast_to(prob["A"], tg.shape + prob["A"].shape),
        B=np.broadcast_to(prob["B"], tg.shape + prob["B"].shape),
        C=np.broadcast_to(prob["C"], (N,) + prob["C"].shape),
        Q0=prob["Q0"], R0=prob["R0"], F0=prob["F0"], Xi=prob["Xi"], Sigma0=prob["Sigma0"],
        Theta=prob["Theta"], dx0_mean=prob["dx0_mean"], substeps=s,
    )


# The two-link arm (docs/mathematics.md 2, TwoLink() defaults: the IBM 7535 B 04) linearised as the pipeline
# does it: a nominal from integrate_zoh under a piecewise-constant input, then linearize() on the
# design's per-interval half-step grid. The input jumps at every sample and A0 = df/dx depends on
# u (through M^-1 (u - T)), so A0 jumps there too. The arm starts moving (2, -3 rad/s) so that
# |A0| reaches ~30 1/s and the RK4 errors stand far above round-off.
TWOLINK = TwoLink()
TF = 0.8
TL_X0 = np.array([0.0, 0.5, 2.0, -3.0])


def tl_input(ts):
    """A staircase of smooth torques: u_k is sampled at the midpoint of interval k."""
    tau = 0.5 * (ts[:-1] + ts[1:]) / TF
    return np.stack([20 * np.cos(2 * np.pi * tau), 5 * np.sin(2 * np.pi * tau)], -1)


def tl_linearization(ts, u, s, x0=TL_X0):
    """The linearize stage's output along the RK4 (integrate_zoh) nominal with `s` substeps."""
    return linearize(TWOLINK, ts, u, integrate_zoh(TWOLINK.f, x0, u, ts, s), s)


def tl_reference_AB(ts, u, x0=TL_X0):
    """``AB(k, t) -> (A0(t), B0(t))`` on interval k along the exact nominal.

    The nominal is integrated interval by interval (the input is held on each) by solve_ivp
    (DOP853, rtol 1e-13) with dense output; interval k's Jacobians use u_k, i.e. the one-sided
    values at the samples.
    """
    sols, x = [], np.asarray(x0, float)
    for k in range(ts.size - 1):
        sol = solve_ivp(lambda t, y, k=k: TWOLINK.f(y, u[k], t), (ts[k], ts[k + 1]), x,
                        method="DOP853", rtol=1e-13, atol=1e-13, dense_output=True)
        sols.append(sol.sol)
        x = sol.y[:, -1]

    def AB(k, t):
        xk = sols[k](t)
        return TWOLINK.dfdx(xk, u[k], t), TWOLINK.dfdu(xk, u[k], t)

    return AB


def tl_Xi(t):
    """Time-varying process-noise intensity: the paper's eq. 42 modulated in time."""
    return np.diag([0.235, 0.563, 3.20, 34.3]) * (1 + 0.5 * np.sin(3 * np.asarray(t, float)))[..., None, None]


TL_Q0 = np.diag([10.0, 1.0, 0.1, 0.1])  # paper eqs. 45-47
TL_R0 = 0.1 * np.eye(2)
TL_F0 = np.diag([100.0, 10.0, 1.0, 1.0])


def tl_design_inputs(N: int, s: int, xi_scale: float = 1e-2) -> dict:
    """design() keyword arguments for the two-link linearisation, angles measured (eq. 37).

    The nominal input is :func:`tl_input` on N equal intervals of [0, TF].
    """
    ts = np.linspace(0.0, TF, N + 1)
    lin = tl_linearization(ts, tl_input(ts), s)
    tg = lin.t_grid
    return dict(
        t_samples=ts, t_grid=tg, A=lin.A, B=lin.B,
        C=np.broadcast_to(np.eye(4)[:2], (N, 2, 4)),
        Q0=TL_Q0, R0=TL_R0, F0=TL_F0, Xi=xi_scale * tl_Xi(tg),
        Sigma0=xi_scale * np.diag([0.01, 0.01, 0.09, 0.09]),
        Theta=xi_scale * 1e-4 * np.eye(2),
        dx0_mean=np.array([0.02, -0.01, 0.05, 0.0]), substeps=s,
    )


def integrals_of(kw: dict) -> IntervalIntegrals:
    return interval_integrals(kw["t_samples"], kw["t_grid"], kw["A"], kw["B"], kw["Q0"], kw["R0"],
                              kw["Xi"], kw["substeps"])


def simulate_cost(t_samples, L, dx0, Q0, R0, F0, AB):
    """Cost (9) of the linear plant under ZOH state feedback u_k = -L_k dx(t_k), by solve_ivp.

    AB(k, t) -> (A(t), B(t)) on interval k. Integrates (dx, running cost) interval by
    interval with DOP853 at rtol 1e-12, then adds the terminal term.
    """
    dx = np.array(dx0, float)
    n = dx.size
    J = 0.0
    for k in range(t_samples.size - 1):
        u = -L[k] @ dx

        def rhs(t, y, u=u, k=k):
            A, B = AB(k, t)
            x = y[:n]
            return np.concatenate([A @ x + B @ u, [x @ Q0 @ x + u @ R0 @ u]])

        sol = solve_ivp(rhs, (t_samples[k], t_samples[k + 1]), np.concatenate([dx, [0.0]]),
                        method="DOP853", rtol=1e-12, atol=1e-14)
        dx, J = sol.y[:n, -1], J + sol.y[n, -1]
    return J + dx @ F0 @ dx


# ----------------------------------------------------------------------------- 5.1 exactness


@pytest.mark.parametrize("spacing", ["equidistant", "random"])
def test_lti_interval_integrals_equal_van_loan(spacing):
    prob = lti_problem(seed=1)
    rng = np.random.default_rng(7)
    N, s = 12, 40
    if spacing == "equidistant":
        ts = np.linspace(0.0, 1.2, N + 1)
    else:  # non-equidistant sampling: random interval lengths in [0.02, 0.15]
        ts = np.concatenate([[0.3], 0.3 + np.cumsum(rng.uniform(0.02, 0.15, N))])
    kw = lti_design_inputs(prob, ts, s)
    ii = integrals_of(kw)
    A, B, Q0, R0, Xi = (prob[k] for k in ("A", "B", "Q0", "R0", "Xi"))
    for k in range(N):
        T = ts[k + 1] - ts[k]
        Phi, Gam, Q, M, R = vanloan_lqrd(A, B, Q0, R0, T)
        # time-invariant intervals are Van Loan's exponentials: round-off only (measured 1e-15)
        for got, want in ((ii.Phi[k], Phi), (ii.Gamma[k], Gam), (ii.Qk[k], Q), (ii.Mk[k], M),
                          (ii.Rk[k], R), (ii.Wk[k], vanloan_kalmd(A, Xi, T))):
            assert rel(got, want) < 1e-13
        assert abs(ii.Vk[k] - closed_V(A, Xi, Q0, T)) < 1e-13 * abs(closed_V(A, Xi, Q0, T))  # as above
    for X in (ii.Qk, ii.Rk, ii.Wk):
        assert np.array_equal(X, np.swapaxes(X, 1, 2))  # symmetrised exactly
    assert ii.Phi.shape == (N, 3, 3) and ii.Gamma.shape == (N, 3, 2) and ii.Vk.shape == (N,)


def test_piecewise_constant_jacobians_use_each_intervals_own_row():
    """A0, B0 constant on each interval but different from one interval to the next.

    Each interval's integrals must equal Van Loan with that interval's (A_k, B_k), whatever the
    neighbours hold at the shared instants; and the emulated gain at t_k must use B0(t_k+) = B_k.
    """
    prob = lti_problem(seed=13)
    N, s, n, m = 6, 40, 3, 2
    rng = np.random.default_rng(21)
    Ak = prob["A"] + 0.5 * rng.standard_normal((N, n, n))
    Bk = prob["B"] * rng.uniform(0.3, 3.0, (N, 1, m))  # input gains jump by up to 10x
    ts = np.linspace(0.0, 0.9, N + 1)
    tg = half_grid(ts, s)
    A = np.ascontiguousarray(np.broadcast_to(Ak[:, None], (N, 2 * s + 1, n, n)))
    B = np.ascontiguousarray(np.broadcast_to(Bk[:, None], (N, 2 * s + 1, n, m)))
    Q0, R0, Xi, F0 = prob["Q0"], prob["R0"], prob["Xi"], prob["F0"]
    ii = interval_integrals(ts, tg, A, B, Q0, R0, Xi, s)
    for k in range(N):
        T = ts[k + 1] - ts[k]
        Phi, Gam, Q, M, R = vanloan_lqrd(Ak[k], Bk[k], Q0, R0, T)
        # each interval is time-invariant on its own row, so exact (round-off, measured 1e-15);
        # reading a neighbour's A or B at a shared instant would be off by ~1e-2
        for got, want in ((ii.Phi[k], Phi), (ii.Gamma[k], Gam), (ii.Qk[k], Q), (ii.Mk[k], M),
                          (ii.Rk[k], R), (ii.Wk[k], vanloan_kalmd(Ak[k], Xi, T))):
            assert rel(got, want) < 1e-13, k
        assert abs(ii.Vk[k] - closed_V(Ak[k], Xi, Q0, T)) < 1e-13 * closed_V(Ak[k], Xi, Q0, T)

    L, K = emulated_gains(ts, tg, A, B, Q0, R0, F0, s)
    Kref, Rinv = [F0], np.linalg.inv(R0)
    for k in range(N - 1, -1, -1):
        def rhs(t, y, k=k):
            Kt = y.reshape(n, n)
            return -(Kt @ Ak[k] + Ak[k].T @ Kt + Q0 - Kt @ Bk[k] @ Rinv @ Bk[k].T @ Kt).ravel()

        sol = solve_ivp(rhs, (ts[k + 1], ts[k]), Kref[-1].ravel(), method="DOP853", rtol=1e-12,
                        atol=1e-12)
        Kref.append(sol.y[:, -1].reshape(n, n))
    Kref = np.array(Kref[::-1])
    # exact exponentials on each (time-invariant) interval: the reference's 1e-12 tolerance is
    # the limit; the gain with B_{k-1} (the other side of t_k) instead of B_k would be off by 1.4
    assert rel(K, Kref) < 1e-9
    assert rel(L, Rinv @ np.swapaxes(Bk, 1, 2) @ Kref[:-1]) < 1e-9


def tl_reference_integrals(ts, u, x0=TL_X0):
    """The docs/mathematics.md 5.1 ODEs for the two-link linearisation by solve_ivp (DOP853, rtol 1e-13).

    The exact nominal is integrated along (continuous across the samples, input u_k held on
    interval k), so A0, B0 are the exact Jacobians with interval k's input: the one-sided limits
    at the sampling instants, as in the per-interval grid of the design stage.
    """
    n, m = 4, 2
    nz = n * (n + m)
    out, x = [], np.asarray(x0, float)
    for k in range(ts.size - 1):
        def rhs(t, y, uk=u[k]):
            xx = y[:n]
            A, B = TWOLINK.dfdx(xx, uk, t), TWOLINK.dfdu(xx, uk, t)
            Z = y[n : n + nz].reshape(n, n + m)
            W = y[n + nz : n + nz + n * n].reshape(n, n)
            dZ = A @ Z
            dZ[:, n:] += B
            dO = Z.T @ TL_Q0 @ Z
            dO[n:, n:] += TL_R0
            return np.concatenate([TWOLINK.f(xx, uk, t), dZ.ravel(),
                                   (A @ W + W @ A.T + tl_Xi(t)).ravel(), dO.ravel(),
                                   [np.trace(TL_Q0 @ W)]])
        y0 = np.zeros(n + nz + n * n + (n + m) ** 2 + 1)
        y0[:n] = x
        y0[n : n + nz] = np.hstack([np.eye(n), np.zeros((n, m))]).ravel()
        sol = solve_ivp(rhs, (ts[k], ts[k + 1]), y0, method="DOP853", rtol=1e-13, atol=1e-13)
        y = sol.y[:, -1]
        x = y[:n]
        Z = y[n : n + nz].reshape(n, n + m)
        O = y[n + nz + n * n : -1].reshape(n + m, n + m)
        out.append(dict(Phi=Z[:, :n], Gamma=Z[:, n:], Qk=O[:n, :n], Mk=O[:n, n:], Rk=O[n:, n:],
                        Wk=y[n + nz : n + nz + n * n].reshape(n, n), Vk=y[-1]))
    return {key: np.array([o[key] for o in out]) for key in out[0]}


def tl_integrals(ts, u, s, x0=TL_X0, shared_boundary=False):
    """interval_integrals along the two-link nominal re-integrated and re-linearised with `s`.

    ``shared_boundary=True`` imitates a flat grid, which holds ONE Jacobian per sampling
    instant: the end point of interval k-1 gets interval k's start value (the Jacobian under
    u_k instead of u_{k-1}).
    """
    lin = tl_linearization(ts, u, s, x0)
    A, B = lin.A, lin.B
    if shared_boundary:
        A, B = A.copy(), B.copy()
        A[:-1, -1], B[:-1, -1] = A[1:, 0], B[1:, 0]
    return interval_integrals(ts, lin.t_grid, A, B, TL_Q0, TL_R0, tl_Xi(lin.t_grid), s)


def test_time_varying_integrals_converge_at_fourth_order():
    ts = np.linspace(0.0, TF, 5)  # 4 intervals of 0.2 s: large enough for errors far above round-off
    u = tl_input(ts)
    ref = tl_reference_integrals(ts, u)
    errors = {}
    for s in (16, 32, 64):
        ii = tl_integrals(ts, u, s)  # the nominal is re-integrated: x_nodes changes with s
        errors[s] = {key: rel(getattr(ii, key), ref[key]) for key in ref}
    for key in ref:
        for s in (32, 64):
            order = np.log2(errors[s // 2][key] / errors[s][key])
            # Classical RK4 (A0, B0, Xi at node, midpoint, node) is 4th order for every component
            # of the coupled system, and so are the RK4 nominal and its Hermite midpoints; the
            # observed ratio (measured 3.96-4.05, h|A0| up to 0.3 at s = 16) carries
            # pre-asymptotic h^5 terms, hence the band [3.5, 4.5].
            assert 3.5 < order < 4.5, (key, s, order, errors)
    assert max(errors[64].values()) < 1e-7  # sanity: the finest grid is accurate


@pytest.mark.slow
def test_bang_bang_nominal_keeps_fourth_order():
    """Why the grid is per interval: the Jacobians jump at the samples with the input.

    Two-link arm from rest under a bang-bang torque (u1 = +25 -> -25 N m at k = 5, u2 = +9 -> -9
    -> +9 N m at k = 3 and 7), 10 samples of 0.07 s. A0 depends on u (qdd = M^-1 (u - T) enters
    df/dx through dM/dtheta2), so A0(t_k-) under u_{k-1} and A0(t_k+) under u_k differ by up to
    ~30 1/s. The per-interval grid gives each interval its own one-sided end values and RK4 stays
    fourth order. A grid point shared by the two intervals feeds one of them the other side's
    Jacobian at one RK4 stage: an O(h) local error (the stage weight h/6 times the jump) that does
    not shrink faster than h, so the interval integrals drop to FIRST order.
    """
    N, T = 10, 0.07
    ts = T * np.arange(N + 1)
    k = np.arange(N)
    u = np.stack([np.where(k < 5, 25.0, -25.0), np.where((k < 3) | (k >= 7), 9.0, -9.0)], -1)
    x0 = np.zeros(4)
    lin = tl_linearization(ts, u, 8, x0)
    assert np.abs(lin.A[1:, 0] - lin.A[:-1, -1]).max() > 10.0  # the jump is real and large
    ref = tl_reference_integrals(ts, u, x0)
    for shared in (False, True):
        errors = {s: {key: rel(getattr(tl_integrals(ts, u, s, x0, shared), key), ref[key])
                      for key in ref} for s in (8, 16, 32)}
        for key in ref:
            orders = [np.log2(errors[s // 2][key] / errors[s][key]) for s in (16, 32)]
            if not shared or key in ("Qk", "Mk", "Rk", "Vk"):
                # measured 3.90-4.01 (errors 6e-10 .. 2e-8 at s = 32, the reference ~1e-12);
                # Q, M, R, V never use A0 at the stage that reads the shared point, so the shared
                # variant leaves them alone
                assert all(3.5 < o < 4.5 for o in orders), (shared, key, orders, errors)
            else:
                # Phi, Gamma, W with the shared point: measured order 1.00, error ~6e-3 at s = 32
                assert all(0.8 < o < 1.2 for o in orders), (shared, key, orders, errors)
                assert errors[32][key] > 1e-5
        if not shared:
            assert max(errors[32].values()) < 1e-7


# ----------------------------------------------------------------------------- 5.2/5.3 limits


def test_lti_long_horizon_converges_to_algebraic_riccati():
    prob = lti_problem(seed=2)
    N, s, T = 300, 10, 0.1
    kw = lti_design_inputs(prob, np.linspace(0.0, N * T, N + 1), s)
    ii = integrals_of(kw)
    L, S, Lam = digital_regulator(ii.Phi, ii.Gamma, ii.Qk, ii.Mk, ii.Rk, prob["F0"])
    Phi, Gam, Q, M, R = ii.Phi[0], ii.Gamma[0], ii.Qk[0], ii.Mk[0], ii.Rk[0]
    X = sla.solve_discrete_are(Phi, Gam, Q, R, s=M)
    Linf = np.linalg.solve(R + Gam.T @ X @ Gam, Gam.T @ X @ Phi + M.T)
    # 30 s horizon against closed-loop time constants ~1 s: converged to round-off,
    # 1e-8 allows for the conditioning of the DARE.
    assert rel(S[0], X) < 1e-8
    assert rel(L[0], Linf) < 1e-8

    H, P = one_step_predictor(ii.Phi, kw["C"], ii.Wk, prob["Theta"], prob["Sigma0"])
    C, W, Th = prob["C"], ii.Wk[0], prob["Theta"]
    Pinf = sla.solve_discrete_are(Phi.T, C.T, W, Th)  # the dual (filter) DARE
    Hinf = Phi @ Pinf @ C.T @ np.linalg.inv(C @ Pinf @ C.T + Th)
    assert rel(P[-1], Pinf) < 1e-8  # same reason as above, forwards in time
    assert rel(H[-1], Hinf) < 1e-8

    # Athans' continuous Riccati: the exact exponential keeps the CARE fixed point.
    Le, K = emulated_gains(kw["t_samples"], kw["t_grid"], kw["A"], kw["B"], prob["Q0"], prob["R0"],
                           prob["F0"], s)
    Kinf = sla.solve_continuous_are(prob["A"], prob["B"], prob["Q0"], prob["R0"])
    assert rel(K[0], Kinf) < 1e-8  # converged over 30 s, as above
    assert rel(Le[0], np.linalg.solve(prob["R0"], prob["B"].T @ Kinf)) < 1e-8


def tl_riccati_reference(ts, Q0, R0, F0, n=4, tol=1e-12):
    """K(t_k) of the continuous Riccati equation along the exact two-link nominal (Radau at ``tol``)."""
    AB = tl_reference_AB(ts, tl_input(ts))
    Rinv = np.linalg.inv(R0)
    # backwards interval by interval: K is continuous at t_k, A0 and B0 jump with the input
    Kref = [F0]
    for k in range(ts.size - 2, -1, -1):
        def rhs(t, y, k=k):
            A, B = AB(k, t)
            Kt = y.reshape(n, n)
            return -(Kt @ A + A.T @ Kt + Q0 - Kt @ B @ Rinv @ B.T @ Kt).ravel()

        sol = solve_ivp(rhs, (ts[k + 1], ts[k]), Kref[-1].ravel(), method="Radau", rtol=tol, atol=tol)
        Kref.append(sol.y[:, -1].reshape(n, n))
    return np.array(Kref[::-1]), AB


@pytest.mark.slow
def test_emulated_riccati_matches_solve_ivp_time_varying():
    N = 16
    ts = np.linspace(0.0, TF, N + 1)
    Kref, AB = tl_riccati_reference(ts, TL_Q0, TL_R0, TL_F0)
    # With the paper's F0 = 100 on theta1 the equation is stiff near t_f (closed-loop eigenvalue
    # ~ -165 1/s): fixed-step RK4 was 2e-4 off at s = 10. The Magnus exponentials of the
    # Hamiltonian measured 1.4e-9 at s = 10 and 8.9e-11 at s = 20 (4.0 orders of two).
    kw = tl_design_inputs(N=N, s=10)
    L, K = emulated_gains(ts, kw["t_grid"], kw["A"], kw["B"], TL_Q0, TL_R0, TL_F0, 10)
    e10 = rel(K, Kref)
    assert e10 < 1e-8
    # the gain at t_k uses B0(t_k+), the Jacobian under the input u_k it is applied with
    Bk = np.array([AB(k, ts[k])[1] for k in range(N)])
    # 1e-7: B0(t_k) along the RK4 nominal (10 substeps) is itself ~1e-8 off the exact nominal's
    assert rel(L, np.linalg.inv(TL_R0) @ np.swapaxes(Bk, 1, 2) @ Kref[:-1]) < 1e-7
    kw = tl_design_inputs(N=N, s=20)
    _, K20 = emulated_gains(ts, kw["t_grid"], kw["A"], kw["B"], TL_Q0, TL_R0, TL_F0, 20)
    assert np.log2(e10 / rel(K20, Kref)) > 3.5  # fourth order (measured 4.0)


@pytest.mark.slow
def test_emulated_riccati_does_not_blow_up_when_stiff():
    """R0 = 0.01, F0 = 100: fixed-step RK4 at the default 10 substeps blew up (exit 1)."""
    N = 16
    ts = np.linspace(0.0, TF, N + 1)
    R0, F0 = 0.01 * np.eye(2), 100.0 * np.eye(4)
    Kref, _ = tl_riccati_reference(ts, TL_Q0, R0, F0, tol=1e-9)  # stiff: Radau at 1e-12 took 10 s
    kw = tl_design_inputs(N=N, s=10)
    _, K = emulated_gains(ts, kw["t_grid"], kw["A"], kw["B"], TL_Q0, R0, F0, 10)
    assert rel(K, Kref) < 1e-7  # measured 3.4e-9 against Radau at 1e-12
    # an LTI oscillator (omega = 10, zeta = 0.02, T = 0.3): one exact exponential per interval
    # (cut into pieces of |h H| <= 2) reaches the algebraic solution over 6 s
    A, B = np.array([[0.0, 1.0], [-100.0, -0.4]]), np.array([[0.0], [1.0]])
    ts = np.arange(21) * 0.3
    tg = half_grid(ts, 10)
    _, K = emulated_gains(ts, tg, np.broadcast_to(A, tg.shape + A.shape), np.broadcast_to(B, tg.shape + B.shape),
                          np.eye(2), 0.01 * np.eye(1), 100 * np.eye(2), 10)
    # converged far below round-off (closed-loop time constant < 0.2 s): 1e-12 for round-off
    assert rel(K[0], sla.solve_continuous_are(A, B, np.eye(2), 0.01 * np.eye(1))) < 1e-12


# ----------------------------------------------------------------------------- cost identities


@pytest.mark.parametrize("case", ["lti", "time-varying"])
def test_deterministic_cost_equals_quadratic_form(case):
    if case == "lti":
        prob = lti_problem(seed=3)
        kw = lti_design_inputs(prob, np.linspace(0.0, 2.0, 21), 10)
        AB = lambda k, t: (prob["A"], prob["B"])  # noqa: E731
        dx0 = np.array([1.0, -0.5, 0.3])
    else:
        kw = tl_design_inputs(N=16, s=10)
        AB = tl_reference_AB(kw["t_samples"], tl_input(kw["t_samples"]))
        dx0 = np.array([0.05, -0.03, 0.2, 0.1])
    ii = integrals_of(kw)
    L, S, _ = digital_regulator(ii.Phi, ii.Gamma, ii.Qk, ii.Mk, ii.Rk, kw["F0"])
    J = simulate_cost(kw["t_samples"], L, dx0, kw["Q0"], kw["R0"], kw["F0"], AB)
    # design error O(h^4): measured 3e-9 (LTI) and 7e-10 (arm, h|A0| <= 0.16), solve_ivp at
    # rtol 1e-12: 1e-6 is safe
    assert abs(J - dx0 @ S[0] @ dx0) < 1e-6 * J

    # The same identity for a gain that is not optimal (emulated): cost_to_go and the moment
    # route without noise both give the simulated cost.
    Le, _ = emulated_gains(kw["t_samples"], kw["t_grid"], kw["A"], kw["B"], kw["Q0"], kw["R0"],
                           kw["F0"], kw["substeps"])
    Je = simulate_cost(kw["t_samples"], Le, dx0, kw["Q0"], kw["R0"], kw["F0"], AB)
    X = cost_to_go(ii, Le, kw["F0"])
    assert abs(Je - dx0 @ X[0] @ dx0) < 1e-6 * Je  # as above
    quiet = IntervalIntegrals(ii.Phi, ii.Gamma, ii.Qk, ii.Mk, ii.Rk, 0 * ii.Wk, 0 * ii.Vk)
    n, p, N = ii.n, kw["C"].shape[1], ii.N
    mom = expected_cost_moments(quiet, Le, np.zeros((N, n, p)), kw["C"], np.zeros((p, p)),
                                np.zeros((n, n)), dx0, kw["F0"])
    assert abs(mom.cost - Je) < 1e-6 * Je  # as above
    assert S.shape == (N + 1, n, n) and L.shape == (N, ii.m, n)


@pytest.mark.parametrize("case", ["lti", "time-varying"])
def test_closed_formula_equals_moment_propagation(case):
    if case == "lti":
        kw = lti_design_inputs(lti_problem(seed=4), np.linspace(0.0, 3.0, 31), 10)
    else:
        kw = tl_design_inputs(N=16, s=10, xi_scale=1.0)
    d = design(**kw, method="digital")
    assert np.any(d.dx0_mean != 0)
    # two algebraically identical routes, each summing O(N) well-conditioned terms: round-off only
    assert abs(d.expected_cost - d.expected_cost_closed) < 1e-10 * d.expected_cost
    # with the Kalman gains the error block of the second moment is the predictor's P
    assert rel(d.moments.error_second_moment, d.P) < 1e-10  # round-off, as above
    assert np.allclose(d.moments.dx_mean[0], kw["dx0_mean"], rtol=0, atol=0)
    cov0 = d.moments.dx_cov[0]
    assert rel(cov0, kw["Sigma0"]) < 1e-12  # E[dx0 dx0'] - mu mu' = Sigma0 up to one rounding


@pytest.mark.slow
def test_moment_route_agrees_with_monte_carlo_of_the_compensator():
    """docs/mathematics.md 5.4 simulated literally (dxhat recursion, not the e recursion) with exact noise."""
    prob = lti_problem(seed=5)
    kw = lti_design_inputs(prob, np.linspace(0.0, 2.0, 21), 10)
    d = design(**kw, method="emulated")
    # a deliberately poor gain (half the emulated one): the moment route must hold for any gain,
    # and a poor one makes every coupling term matter (dropping the W cross-covariance between
    # dx and e in the moment recursion moves the prediction by ~20 standard errors here)
    ii, L, H = d.integrals, 0.5 * d.L, d.H
    mom = expected_cost_moments(ii, L, H, kw["C"], prob["Theta"], prob["Sigma0"],
                                prob["dx0_mean"], prob["F0"])
    rng = np.random.default_rng(11)
    R, N, n = 40000, ii.N, ii.n
    C, Th = prob["C"], prob["Theta"]
    dx = prob["dx0_mean"] + rng.multivariate_normal(np.zeros(n), prob["Sigma0"], R)
    xh = np.broadcast_to(prob["dx0_mean"], (R, n)).copy()
    J = np.zeros(R)
    for k in range(N):
        du = -xh @ L[k].T
        z = np.hstack([dx, du])
        Om = np.block([[ii.Qk[k], ii.Mk[k]], [ii.Mk[k].T, ii.Rk[k]]])
        # the sampled stage cost plus V_k has the expectation of the continuous interval cost
        J += np.einsum("ri,ij,rj->r", z, Om, z) + ii.Vk[k]
        dy = dx @ C.T + rng.multivariate_normal(np.zeros(C.shape[0]), Th, R)
        w = rng.multivariate_normal(np.zeros(n), ii.Wk[k], R)
        xh = xh @ ii.Phi[k].T + du @ ii.Gamma[k].T + (dy - xh @ C.T) @ H[k].T
        dx = dx @ ii.Phi[k].T + du @ ii.Gamma[k].T + w
    J += np.einsum("ri,ij,rj->r", dx, prob["F0"], dx)
    se = J.std() / np.sqrt(R)
    assert abs(J.mean() - mom.cost) < 4 * se  # 4 standard errors: fails by chance < 1e-4
    emp = dx.T @ dx / R
    assert rel(emp, mom.dx_second_moment[-1]) < 0.05  # 40000 samples: ~1% sampling error
    sd = np.sqrt(np.diag(mom.dx_cov[-1]) / R)
    assert np.all(np.abs(dx.mean(0) - mom.dx_mean[-1]) < 4 * sd)  # 4 standard errors, as above


# ----------------------------------------------------------------------------- optimality


def test_digital_design_is_optimal_among_the_three_and_locally():
    kw = tl_design_inputs(N=16, s=10, xi_scale=1.0)
    ii = integrals_of(kw)
    dig = design(**kw, method="digital", integrals=ii)
    disc = design(**kw, method="discrete", integrals=ii)
    emu = design(**kw, method="emulated", integrals=ii)
    # optimality is exact; the margin is round-off of the moment sums (1e-12 relative)
    assert dig.expected_cost <= disc.expected_cost * (1 + 1e-12)
    assert dig.expected_cost <= emu.expected_cost * (1 + 1e-12)
    assert dig.expected_cost < emu.expected_cost  # the paper's point: emulation costs something

    rng = np.random.default_rng(3)
    args = (ii, dig.H, kw["C"], kw["Theta"], kw["Sigma0"], kw["dx0_mean"], kw["F0"])
    scale = np.abs(dig.L).max()
    for _ in range(30):
        dL = 1e-2 * scale * rng.standard_normal(dig.L.shape)
        J = expected_cost_moments(ii, dig.L + dL, *args[1:]).cost
        # the increase is E sum dxhat' dL' Lambda dL dxhat ~ 1e-4 J, far above round-off 1e-12 J
        assert J > dig.expected_cost * (1 + 1e-12)


def test_designs_approach_each_other_as_sample_time_shrinks():
    prob = lti_problem(seed=6)
    gaps = []
    for N in (10, 20, 40):  # T = 0.2, 0.1, 0.05 on a fixed 2 s horizon
        kw = lti_design_inputs(prob, np.linspace(0.0, 2.0, N + 1), 10)
        ii = integrals_of(kw)
        J = {mth: design(**kw, method=mth, integrals=ii).expected_cost
             for mth in ("digital", "discrete", "emulated")}
        gaps.append([(J["discrete"] - J["digital"]) / J["digital"],
                     (J["emulated"] - J["digital"]) / J["digital"]])
    gaps = np.array(gaps)
    assert np.all(gaps > 0)
    assert np.all(np.diff(gaps, axis=0) < 0), gaps  # strictly decreasing for both baselines


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31), n=st.integers(1, 4), m=st.integers(1, 3), p=st.integers(1, 3))
@pytest.mark.slow
def test_random_lti_designs_satisfy_the_identities(seed, n, m, p):
    prob = lti_problem(seed=seed, n=n, m=m, p=p)
    rng = np.random.default_rng(seed)
    ts = np.concatenate([[0.0], np.cumsum(rng.uniform(0.05, 0.2, 8))])
    kw = lti_design_inputs(prob, ts, 8)
    ii = integrals_of(kw)
    dig = design(**kw, method="digital", integrals=ii)
    # round-off only (see test_closed_formula_equals_moment_propagation); 1e-9 for random conditioning
    assert abs(dig.expected_cost - dig.expected_cost_closed) < 1e-9 * dig.expected_cost
    for mth in ("discrete", "emulated"):
        assert dig.expected_cost <= design(**kw, method=mth, integrals=ii).expected_cost * (1 + 1e-12)


# ----------------------------------------------------------------------------- breakdowns


def test_singular_lambda_raises_naming_k():
    prob = lti_problem(seed=8)
    ts = np.linspace(0.0, 1.0, 11)
    for B in (np.column_stack([prob["B"][:, 0], np.zeros(3)]),  # exactly singular: zero column
              np.column_stack([prob["B"][:, 0], prob["B"][:, 0]])):  # duplicated input: rank 1
        kw = lti_design_inputs(dict(prob, B=B, R0=np.zeros((2, 2))), ts, 10)
        ii = integrals_of(kw)
        with pytest.raises(NumericalError, match=r"regulator: Lambda_k at k=9 is not positive "
                                                 r"definite \(condition number .*\)"):
            digital_regulator(ii.Phi, ii.Gamma, ii.Qk, ii.Mk, ii.Rk, prob["F0"])
        with pytest.raises(NumericalError, match=r"k=9"):
            design(**kw, method="digital")
        with pytest.raises(NumericalError, match=r"R0"):
            design(**kw, method="emulated")


def test_singular_innovation_covariance_raises_naming_k():
    prob = lti_problem(seed=9)
    ts = np.linspace(0.0, 1.0, 11)
    C = np.vstack([prob["C"][0], prob["C"][0]])  # two identical sensors, no measurement noise
    kw = lti_design_inputs(dict(prob, C=C, Theta=np.zeros((2, 2))), ts, 10)
    with pytest.raises(NumericalError, match=r"predictor: .* at k=0 is not positive definite "
                                             r"\(condition number .*\)"):
        design(**kw)
    # singular only later: exact initial state, noise-free sensors -> C P_0 C' + Theta = 0 at k=0
    kw = lti_design_inputs(dict(prob, Theta=np.zeros((2, 2)), Sigma0=np.zeros((3, 3))), ts, 10)
    ii = integrals_of(kw)
    with pytest.raises(NumericalError, match=r"k=0"):
        one_step_predictor(ii.Phi, kw["C"], ii.Wk, kw["Theta"], kw["Sigma0"])


def test_indefinite_S_is_reported():
    prob = lti_problem(seed=10)
    kw = lti_design_inputs(dict(prob, F0=-np.eye(3), R0=100 * np.eye(2)), np.linspace(0, 1, 11), 10)
    with pytest.raises(NumericalError, match=r"S_k at k=10 is not positive semidefinite"):
        design(**kw)


def test_design_object_and_contract():
    kw = lti_design_inputs(lti_problem(seed=12), np.linspace(0.0, 1.0, 11), 4)
    N, n, m, p = 10, 3, 2, 2
    for mth in ("digital", "discrete", "emulated"):
        d = design(**kw, method=mth)
        assert isinstance(d, Design) and d.method == mth
        assert d.L.shape == (N, m, n) and d.S.shape == (N + 1, n, n)
        assert d.H.shape == (N, n, p) and d.P.shape == (N + 1, n, n)
        assert d.Phi is d.integrals.Phi and d.Vk.shape == (N,)
        assert d.moments.dx_second_moment.shape == (N + 1, n, n)
        assert d.moments.dx_mean.shape == (N + 1, n) and d.moments.stage_cost.shape == (N,)
        assert (d.Lambda is None) == (mth == "emulated")
        assert (d.expected_cost_closed is None) == (mth != "digital")
        with pytest.raises(ValueError):
            d.L[0, 0, 0] = 1.0  # read-only
    d = design(**kw, method="digital")
    assert np.array_equal(d.cost_to_go, d.S)
    Qd, Md, Rd = discrete_weights(kw["t_samples"], kw["Q0"], kw["R0"])
    disc = design(**kw, method="discrete")
    L2, S2, _ = digital_regulator(d.Phi, d.Gamma, Qd, Md, Rd, kw["F0"])
    assert np.array_equal(disc.L, L2) and np.array_equal(disc.S, S2)
    with pytest.raises(ValueError, match="unknown design method"):
        design(**kw, method="continuous")
    with pytest.raises(ValueError):
        interval_integrals(kw["t_samples"], kw["t_grid"][:-1], kw["A"], kw["B"], kw["Q0"],
                           kw["R0"], kw["Xi"], 4)
    # the grid contract is per interval: (N, 2s+1) times, (N, 2s+1, n, .) Jacobians
    assert kw["t_grid"].shape == (N, 9) and kw["A"].shape == (N, 9, n, n)
    ts = kw["t_samples"]
    flat_t = np.concatenate([kw["t_grid"][:, :-1].ravel(), ts[-1:]])  # a flat grid (one Jacobian per instant)
    flat_A = np.broadcast_to(kw["A"][0, 0], (flat_t.size, n, n))
    flat_B = np.broadcast_to(kw["B"][0, 0], (flat_t.size, n, m))
    ii_args = (kw["Q0"], kw["R0"], kw["Xi"], 4)
    with pytest.raises(ValueError, match=r"t_grid must have shape \(10, 9\)"):
        interval_integrals(ts, flat_t, flat_A, flat_B, *ii_args)
    with pytest.raises(ValueError, match=r"A must have shape \(10, 9, n, n\)"):
        interval_integrals(ts, kw["t_grid"], flat_A, kw["B"], *ii_args)
    with pytest.raises(ValueError, match=r"B must have shape \(10, 9, 3, m\)"):
        emulated_gains(ts, kw["t_grid"], kw["A"], flat_B, kw["Q0"], kw["R0"], kw["F0"], 4)
    with pytest.raises(ValueError, match=r"t_grid\[k, 0\]"):  # rows shifted by one interval
        interval_integrals(ts, kw["t_grid"] + 0.1, kw["A"], kw["B"], *ii_args)
    with pytest.raises(ValueError, match=r"half-step grids of their intervals"):  # midpoints off
        interval_integrals(ts, half_grid(ts, 4)[:, [0, 2, 1, 3, 4, 5, 6, 7, 8]], kw["A"],
                           kw["B"], *ii_args)
    with pytest.raises(ValueError, match=r"Xi must have shape"):
        interval_integrals(ts, kw["t_grid"], kw["A"], kw["B"], kw["Q0"], kw["R0"],
                           np.broadcast_to(kw["Xi"], (flat_t.size, n, n)), 4)
    # a time-varying Theta/Xi given as stacks equals the constant one
    stacked = dict(kw, Theta=np.broadcast_to(kw["Theta"], (N, p, p)),
                   Xi=np.broadcast_to(kw["Xi"], kw["t_grid"].shape + (n, n)))
    d2 = design(**stacked, method="digital")
    assert np.array_equal(d2.P, d.P) and d2.expected_cost == d.expected_cost
    # the closed formula is also callable on its own
    c = expected_cost_optimal(d.S, d.L, d.Lambda, d.P, d.Wk, d.Vk, kw["Sigma0"], kw["dx0_mean"])
    assert c == d.expected_cost_closed
