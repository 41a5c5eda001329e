"""The controller computer's timing: computation delay, the current estimator, aperiodic samples.

References share no code with dlqg: the augmented sampled-data problem built here from
scipy.linalg.expm on the state (x, du_{k-1}, du_k) (one block exponential per sub-interval,
composed as flows of that big state), the recursions written out, python-control's dlqr and
dlqe for the stationary limits, a fine simulation of the continuous loop with the input
switching at t_k + tau, and Monte-Carlo of the linear sampled loop.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.linalg as sla

from dlqg_cli.design import (design, expected_cost_moments, switching_grid, timing_integrals,
                             van_loan_integrals)
from dlqg_cli.design.timing import timing_design

TOL = 1e-10  # exact exponentials and recursions on both sides: only round-off remains


def rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / np.abs(b).max())


# a lightly damped mode and a real one, two inputs, one output: every block of Omega is nonzero
PLANT = dict(
    A=np.array([[0.0, 1.0, 0.0], [-4.0, -0.4, 1.0], [0.0, 0.0, -1.5]]),
    B=np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 1.0]]),
    C=np.array([[1.0, 0.0, 0.5]]),
    Q0=np.diag([2.0, 0.5, 1.0]), R0=np.diag([0.2, 0.5]), F0=np.diag([5.0, 1.0, 1.0]),
    Xi=np.diag([0.0, 0.3, 0.1]), Theta=np.array([[1e-3]]), Sigma0=np.diag([0.02, 0.05, 0.01]),
    mu0=np.array([0.3, -0.2, 0.1]),
)
S = 2  # RK4 steps per (sub-)interval: irrelevant for LTI (Van Loan), kept small for speed


def lti_inputs(t, p=PLANT, **over):
    p = p | over
    t = np.asarray(t, float)
    N = t.size - 1
    n, m = p["B"].shape
    tg = t[:-1, None] + np.diff(t)[:, None] * np.arange(2 * S + 1) / (2 * S)
    A = np.broadcast_to(p["A"], (N, 2 * S + 1, n, n))
    B = np.broadcast_to(p["B"], (N, 2 * S + 1, n, m))
    C = np.broadcast_to(p["C"], (N,) + p["C"].shape)
    return (t, tg, A, B, C, p["Q0"], p["R0"], p["F0"], p["Xi"], p["Sigma0"], p["Theta"], p["mu0"], S)


# --------------------------------------------------------------------------- references
def vl_cost(F, Qb, h):
    """Van Loan: int_0^h expm(F s)' Qb expm(F s) ds for any square F."""
    d = F.shape[0]
    E = sla.expm(np.block([[-F.T, Qb], [np.zeros((d, d)), F]]) * h)
    return E[d:, d:].T @ E[:d, d:]


@functools.lru_cache(maxsize=256)
def _ref_cached(T, tau):
    p = PLANT
    return _ref_interval(p["A"], p["B"], p["Q0"], p["R0"], p["Xi"], T, tau)


def ref_interval(A, B, Q0, R0, Xi, T, tau):
    if all(X is PLANT[k] for X, k in ((A, "A"), (B, "B"), (Q0, "Q0"), (R0, "R0"), (Xi, "Xi"))):
        return _ref_cached(float(T), float(tau))
    return _ref_interval(A, B, Q0, R0, Xi, T, tau)


def _ref_interval(A, B, Q0, R0, Xi, T, tau):
    """The augmented problem of one interval in the big state (x, du_{k-1}, du_k), independently.

    Sub-interval a: dx = A x + B du_{k-1}, integrand x'Q0x + du_{k-1}'R0 du_{k-1};
    sub-interval b: dx = A x + B du_k, integrand x'Q0x + du_k'R0 du_k. Both inputs are
    states with zero derivative, so each sub-interval is one exponential of the big state.
    """
    n, m = B.shape
    d = n + 2 * m
    Z = np.zeros((d, d))
    Fa, Fb = Z.copy(), Z.copy()
    Fa[:n, :n], Fa[:n, n:n + m] = A, B
    Fb[:n, :n], Fb[:n, n + m:] = A, B
    Qa, Qb = sla.block_diag(Q0, R0, np.zeros((m, m))), sla.block_diag(Q0, np.zeros((m, m)), R0)
    Ea = sla.expm(Fa * tau)
    Eb = sla.expm(Fb * (T - tau))
    Om = vl_cost(Fb, Qb, T - tau)
    if tau > 0:
        Om = vl_cost(Fa, Qa, tau) + Ea.T @ Om @ Ea
    E = Eb @ Ea
    # the noise over the whole interval (no input involved): W by Van Loan, V = int tr(Q0 W) from the
    # vectorised W equation d vec(W)/dt = (I kron A + A kron I) vec(W) + vec(Xi) as one exponential
    G = sla.expm(np.block([[-A, Xi], [np.zeros((n, n)), A.T]]) * T)
    W = G[n:, n:].T @ G[:n, n:]
    nn = n * n + 2
    H = np.zeros((nn, nn))
    H[0, 1:1 + n * n] = Q0.T.ravel(order="F")
    H[1:1 + n * n, 1:1 + n * n] = np.kron(np.eye(n), A) + np.kron(A, np.eye(n))
    H[1:1 + n * n, -1] = Xi.ravel(order="F")
    V = sla.expm(H * T)[0, -1]
    return dict(Phi=E[:n, :n], Gamma1=E[:n, n:n + m], Gamma2=E[:n, n + m:], Omega=0.5 * (Om + Om.T),
                Wk=0.5 * (W + W.T), Vk=V)


def ref_design(refs, C, F0, Theta, Sigma0, mu0, estimator):
    """Augmented Riccati, Kalman predictor/filter and the closed cost, written out per interval."""
    N = len(refs)
    n, m = refs[0]["Gamma2"].shape
    nz = n + m
    Sk = np.zeros((nz, nz))
    Sk[:n, :n] = F0
    Ss, Ls, Lams = [Sk], [], []
    for r in refs[::-1]:
        Ab = np.block([[r["Phi"], r["Gamma1"]], [np.zeros((m, n)), np.zeros((m, m))]])
        Bb = np.vstack([r["Gamma2"], np.eye(m)])
        Q, M, R = r["Omega"][:nz, :nz], r["Omega"][:nz, nz:], r["Omega"][nz:, nz:]
        Lam = R + Bb.T @ Sk @ Bb
        L = np.linalg.solve(Lam, Bb.T @ Sk @ Ab + M.T)
        Sk = Q + Ab.T @ Sk @ Ab - (Ab.T @ Sk @ Bb + M) @ L
        Ss.append(Sk), Ls.append(L), Lams.append(Lam)
    S_, L_, Lam_ = np.array(Ss[::-1]), np.array(Ls[::-1]), np.array(Lams[::-1])
    P, Pf, K, H = [Sigma0], [], [], []
    for k, r in enumerate(refs):
        Pk = P[-1]
        Kk = Pk @ C.T @ np.linalg.inv(C @ Pk @ C.T + Theta)
        Pfk = (np.eye(n) - Kk @ C) @ Pk
        K.append(Kk), Pf.append(Pfk), H.append(r["Phi"] @ Kk)
        P.append(r["Phi"] @ Pfk @ r["Phi"].T + r["Wk"])
    Pu = Pf if estimator == "current" else P[:N]
    Lx = L_[:, :, :n]
    cost = mu0 @ S_[0, :n, :n] @ mu0 + np.trace(S_[0, :n, :n] @ Sigma0) + sum(
        np.trace(S_[k + 1, :n, :n] @ refs[k]["Wk"]) + np.trace(Lx[k].T @ Lam_[k] @ Lx[k] @ Pu[k]) + refs[k]["Vk"]
        for k in range(N))
    return dict(S=S_, Lx=Lx, Lu=L_[:, :, n:], P=np.array(P), K=np.array(K), H=np.array(H), Pf=np.array(Pf),
                cost=cost)


def check_against_reference(d, t, tau, estimator, p=PLANT):
    T = np.diff(t)
    refs = [ref_interval(p["A"], p["B"], p["Q0"], p["R0"], p["Xi"], Tk, tau) for Tk in T]
    for name in ("Phi", "Gamma1", "Gamma2", "Omega", "Wk", "Vk"):
        got = getattr(d.timing, name)
        want = np.array([r[name] for r in refs])
        if name == "Gamma1" and tau == 0:
            assert np.all(got == 0)
            continue
        assert rel(got, want) < TOL, (name, rel(got, want))
    ref = ref_design(refs, p["C"], p["F0"], p["Theta"], p["Sigma0"], p["mu0"], estimator)
    assert rel(d.L, ref["Lx"]) < TOL
    if tau > 0:
        assert rel(d.Lu, ref["Lu"]) < TOL
    else:
        assert np.abs(d.Lu).max() < TOL * np.abs(d.L).max()  # nothing is held over from the last interval
    assert rel(d.S_aug, ref["S"]) < TOL
    assert rel(d.P, ref["P"]) < TOL and rel(d.H, ref["H"]) < TOL
    if estimator == "current":
        assert rel(d.K, ref["K"]) < TOL and rel(d.P_filtered, ref["Pf"]) < TOL
    # the product's moment propagation against the reference's closed formula
    assert abs(d.expected_cost - ref["cost"]) < TOL * ref["cost"]
    assert abs(d.expected_cost_closed - ref["cost"]) < TOL * ref["cost"]


# --------------------------------------------------------------------------- predictor, delay 0
def test_predictor_without_delay_is_the_unchanged_design_bit_for_bit():
    t = np.arange(31) * 0.1
    args = lti_inputs(t)
    old = design(*args)
    new = design(*args, estimator="predictor", delay=0)
    for name in ("L", "S", "Lambda", "cost_to_go", "H", "P", "t_samples"):
        assert np.array_equal(getattr(old, name), getattr(new, name)), name
    assert old.expected_cost == new.expected_cost and old.expected_cost_closed == new.expected_cost_closed
    assert new.timing is None and new.Lu is None and new.K is None
    # the general timing machinery, forced on the same problem, agrees to round-off
    gen = timing_design(*args, "digital", "predictor", 0.0)
    for name in ("L", "S", "H", "P"):
        assert rel(getattr(gen, name), getattr(old, name)) < 1e-12, name  # exact zero blocks added: round-off
    assert abs(gen.expected_cost - old.expected_cost) < 1e-12 * old.expected_cost


@pytest.mark.parametrize("method", ["digital", "discrete", "emulated"])
def test_moment_propagation_for_any_gains_equals_the_existing_one_without_delay(method):
    from dlqg_cli.design import expected_cost_timing

    t = np.arange(26) * 0.12
    args = lti_inputs(t)
    d = design(*args, method=method)
    ti = timing_integrals(t, 0.0, args[1], args[2], args[3], PLANT["Q0"], PLANT["R0"], PLANT["Xi"], S)
    got = expected_cost_timing(ti, d.L, np.zeros((25, 2, 2)), "predictor", d.H, args[4], PLANT["Theta"],
                               PLANT["Sigma0"], PLANT["mu0"], PLANT["F0"])
    want = expected_cost_moments(d.integrals, d.L, d.H, args[4], PLANT["Theta"], PLANT["Sigma0"], PLANT["mu0"],
                                 PLANT["F0"])
    assert abs(got.cost - want.cost) < 1e-12 * want.cost  # two propagations of the same moments: round-off
    assert rel(got.dx_second_moment, want.dx_second_moment) < 1e-12
    assert rel(got.error_second_moment, want.error_second_moment) < 1e-12


# --------------------------------------------------------------------------- current, delay 0
def test_current_estimator_without_delay_matches_python_control_stationary_limits():
    import control  # here, not at the top: importing it costs each test process seconds
    T = 0.1
    r = van_loan_integrals(PLANT["A"], PLANT["B"], PLANT["Q0"], PLANT["R0"], PLANT["Xi"], T)
    Phi, G, Q, M, R, W = (getattr(r, k)[0] for k in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk"))
    Klqr, Sdare, _ = control.dlqr(Phi, G, Q, R, M)
    Lpred, Pdare, _ = control.dlqe(Phi, np.eye(3), PLANT["C"], W, PLANT["Theta"])
    C = PLANT["C"]
    Kfilt = Pdare @ C.T @ np.linalg.inv(C @ Pdare @ C.T + PLANT["Theta"])  # the filter form of dlqe's solution
    assert rel(Phi @ Kfilt, Lpred) < 1e-12  # dlqe's gain is the predictor form, H = Phi K
    # started at the stationary solutions, the finite-horizon recursions stay there
    t = np.arange(41) * T
    d = design(*lti_inputs(t, F0=Sdare, Sigma0=Pdare), estimator="current")
    assert rel(d.L, np.broadcast_to(Klqr, d.L.shape)) < TOL
    assert rel(d.K, np.broadcast_to(Kfilt, d.K.shape)) < TOL
    assert rel(d.H, np.broadcast_to(Lpred, d.H.shape)) < TOL
    # a long horizon from other ends converges to them (closed-loop and filter poles well inside the circle)
    t = np.arange(401) * T
    d = design(*lti_inputs(t), estimator="current")
    assert rel(d.L[0], Klqr) < TOL and rel(d.K[-1], Kfilt) < TOL


@pytest.mark.parametrize("method", ["digital", "discrete", "emulated"])
def test_current_estimator_is_defined_for_every_method(method):
    t = np.arange(21) * 0.1
    args = lti_inputs(t)
    pred = design(*args, method=method)
    cur = design(*args, method=method, estimator="current")
    assert rel(cur.L, pred.L) < 1e-12  # the regulator does not depend on the estimator
    assert rel(cur.H, pred.H) < 1e-12 and rel(cur.P, pred.P) < 1e-12
    # the newest measurement helps (here by a clear margin: Theta is small against P)
    assert cur.expected_cost < pred.expected_cost


def test_current_estimator_finite_horizon_matches_recursions_written_out():
    t = np.arange(31) * 0.15
    d = design(*lti_inputs(t), estimator="current")
    check_against_reference(d, t, 0.0, "current")


# --------------------------------------------------------------------------- delay > 0
@pytest.mark.parametrize("estimator", ["predictor", "current"])
@pytest.mark.parametrize("frac", [0.05, 0.5, 0.95])
def test_delayed_design_matches_independent_augmented_construction(estimator, frac):
    T = 0.2
    t = np.arange(26) * T
    tau = frac * T
    d = design(*lti_inputs(t), estimator=estimator, delay=tau)
    assert d.delay == tau and d.estimator == estimator and np.all(d.timing.exact)
    check_against_reference(d, t, tau, estimator)
    # the whole-interval integrals (one input held over the interval) are those of 5.1
    vl = van_loan_integrals(PLANT["A"], PLANT["B"], PLANT["Q0"], PLANT["R0"], PLANT["Xi"], T)
    for name in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk"):
        got = getattr(d.integrals, name)
        assert rel(got, np.broadcast_to(getattr(vl, name)[0], got.shape)) < TOL, name


def test_delayed_regulator_long_horizon_matches_dlqr_of_the_augmented_system():
    import control  # here, not at the top: importing it costs each test process seconds
    T, tau = 0.1, 0.03
    r = ref_interval(PLANT["A"], PLANT["B"], PLANT["Q0"], PLANT["R0"], PLANT["Xi"], T, tau)
    n, m = 3, 2
    Ab = np.block([[r["Phi"], r["Gamma1"]], [np.zeros((m, n + m))]])
    Bb = np.vstack([r["Gamma2"], np.eye(m)])
    Om = r["Omega"]
    K, _, _ = control.dlqr(Ab, Bb, Om[:n + m, :n + m], Om[n + m:, n + m:], Om[:n + m, n + m:])
    d = design(*lti_inputs(np.arange(401) * T), delay=tau)
    assert rel(np.hstack([d.L[0], d.Lu[0]]), K) < TOL


@pytest.mark.slow
def test_delay_tends_to_the_undelayed_design_at_first_order():
    T = 0.1
    t = np.arange(21) * T
    args = lti_inputs(t)
    for est in ("predictor", "current"):
        d0 = design(*args, estimator=est)
        taus = T * np.array([1e-2, 1e-3, 1e-4])
        dL, dJ = [], []
        for tau in taus:
            d = design(*args, estimator=est, delay=tau)
            dL.append(rel(d.L, d0.L))
            dJ.append(abs(d.expected_cost - d0.expected_cost) / d0.expected_cost)
        # first order: the distance falls 10x per decade of tau (to 5 %: the O(tau^2) term at tau = T/100)
        for x in (dL, dJ):
            assert 9.5 < x[0] / x[1] < 10.5 and 9.5 < x[1] / x[2] < 10.5, x
        assert dL[-1] < 1e-3


def test_delayed_cost_equals_a_fine_simulation_of_the_continuous_loop():
    """Noise-free (Sigma0 = Xi = 0): the predicted cost is the loop's cost (9), simulated between the samples."""
    p = PLANT | dict(Xi=np.zeros((3, 3)), Sigma0=np.zeros((3, 3)))
    T, tau, N = 0.2, 0.07, 15
    t = np.arange(N + 1) * T
    for est in ("predictor", "current"):
        d = design(*lti_inputs(t, p), estimator=est, delay=tau)
        A, B, Q0, R0, F0 = p["A"], p["B"], p["Q0"], p["R0"], p["F0"]
        x, xhat, du_prev = p["mu0"].copy(), p["mu0"].copy(), np.zeros(2)
        J = 0.0
        steps = 200  # Simpson on 200 steps of an exact flow: error ~ (h^4) * |d4 cost| ~ 1e-11 relative
        for k in range(N):
            y = p["C"] @ x  # no measurement noise: the estimate stays exact
            xu = xhat if est == "predictor" else xhat + d.K[k] @ (y - p["C"] @ xhat)
            du = -d.L[k] @ xu - d.Lu[k] @ du_prev
            for lo, hi, u in ((0.0, tau, du_prev), (tau, T, du)):
                h = (hi - lo) / steps
                E = sla.expm(np.block([[A, B @ u[:, None]], [np.zeros((1, 4))]]) * h)
                xs = [x]
                for _ in range(steps):
                    xs.append(E[:3, :3] @ xs[-1] + E[:3, 3])
                f = np.array([z @ Q0 @ z for z in xs]) + u @ R0 @ u
                J += h / 3 * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())
                x = xs[-1]
            xhat = d.Phi[k] @ xu + d.timing.Gamma1[k] @ du_prev + d.timing.Gamma2[k] @ du
            du_prev = du
        J += x @ F0 @ x
        assert abs(J - d.expected_cost) < 1e-9 * J, (est, J, d.expected_cost)


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ["predictor", "current"])
def test_delayed_predicted_cost_matches_monte_carlo_of_the_linear_sampled_loop(estimator):
    T, tau, N, runs = 0.2, 0.08, 20, 20000
    t = np.arange(N + 1) * T
    d = design(*lti_inputs(t), estimator=estimator, delay=tau)
    ti = d.timing
    C, Th = PLANT["C"], PLANT["Theta"]
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        x = PLANT["mu0"] + rng.multivariate_normal(np.zeros(3), PLANT["Sigma0"], runs)
        xhat = np.broadcast_to(PLANT["mu0"], (runs, 3)).copy()
        up = np.zeros((runs, 2))
        J = np.zeros(runs)
        for k in range(N):
            y = x @ C.T + rng.multivariate_normal(np.zeros(1), Th, runs)
            innov = y - xhat @ C.T
            xu = xhat if estimator == "predictor" else xhat + innov @ d.K[k].T
            du = -xu @ d.L[k].T - up @ d.Lu[k].T
            v = np.hstack([x, up, du])
            J += np.einsum("ri,ij,rj->r", v, ti.Omega[k], v) + ti.Vk[k]
            w = rng.multivariate_normal(np.zeros(3), ti.Wk[k], runs)
            xn = x @ ti.Phi[k].T + up @ ti.Gamma1[k].T + du @ ti.Gamma2[k].T + w
            # predictor: Phi xhat + ... + H innov; current: Phi xhat_{k|k} + ... (the same, H = Phi K)
            xhat = xu @ ti.Phi[k].T + up @ ti.Gamma1[k].T + du @ ti.Gamma2[k].T
            if estimator == "predictor":
                xhat += innov @ d.H[k].T
            x, up = xn, du
        J += np.einsum("ri,ij,rj->r", x, PLANT["F0"], x)
        z = (J.mean() - d.expected_cost) / (J.std(ddof=1) / np.sqrt(runs))
        assert abs(z) <= 3.0, (seed, z)  # unbiased: within three standard errors


# --------------------------------------------------------------------------- aperiodic instants
@pytest.mark.parametrize("tau", [0.0, 0.04])
@pytest.mark.parametrize("estimator", ["predictor", "current"])
def test_aperiodic_instants_match_per_interval_van_loan(tau, estimator):
    rng = np.random.default_rng(7)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.05, 0.3, 24))])
    d = design(*lti_inputs(t), estimator=estimator, delay=tau)
    if tau == 0 and estimator == "predictor":
        for k, Tk in enumerate(np.diff(t)):
            vl = van_loan_integrals(PLANT["A"], PLANT["B"], PLANT["Q0"], PLANT["R0"], PLANT["Xi"], Tk)
            for name in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk"):
                assert rel(getattr(d.integrals, name)[k], getattr(vl, name)[0]) < TOL
    else:
        check_against_reference(d, t, tau, estimator)


@pytest.mark.parametrize("tau", [0.0, 0.03])
def test_equidistant_instants_given_explicitly_reproduce_the_design_bit_for_bit(tau):
    N, T = 30, 0.1
    t_sample_time = np.arange(N + 1) * T
    t_explicit = np.array([k * T for k in range(N + 1)])  # as a list in a config
    assert np.array_equal(t_sample_time, t_explicit)
    for est in ("predictor", "current"):
        a = design(*lti_inputs(t_sample_time), estimator=est, delay=tau)
        b = design(*lti_inputs(list(t_explicit)), estimator=est, delay=tau)
        for name in ("L", "H", "P", "S"):
            assert np.array_equal(getattr(a, name), getattr(b, name))
        assert a.expected_cost == b.expected_cost


# --------------------------------------------------------------------------- time-varying sub-intervals
def test_jacobians_that_jump_at_the_switch_are_exact_on_the_switching_grid():
    """A0 with the nominal input u0_{k-1} before t_k + tau and u0_k after: each sub-interval constant."""
    T, tau, N = 0.2, 0.05, 10
    t = np.arange(N + 1) * T
    tg = switching_grid(t, tau, S)
    A1 = PLANT["A"]
    A2 = PLANT["A"] + np.diag([0.0, -0.5, 0.3])
    A = np.empty((2 * N, 2 * S + 1, 3, 3))
    A[0::2], A[1::2] = A1, A2  # [t_k, t_k + tau] under one Jacobian, [t_k + tau, t_{k+1}] under the other
    B = np.broadcast_to(PLANT["B"], (2 * N, 2 * S + 1, 3, 2))
    ti = timing_integrals(t, tau, tg, A, B, PLANT["Q0"], PLANT["R0"], PLANT["Xi"], S)
    assert np.all(ti.exact)
    # reference: the big-state flows with the two Jacobians
    n, m = 3, 2
    d = n + 2 * m
    Fa, Fb = np.zeros((d, d)), np.zeros((d, d))
    Fa[:n, :n], Fa[:n, n:n + m] = A1, PLANT["B"]
    Fb[:n, :n], Fb[:n, n + m:] = A2, PLANT["B"]
    Qa = sla.block_diag(PLANT["Q0"], PLANT["R0"], np.zeros((m, m)))
    Qb = sla.block_diag(PLANT["Q0"], np.zeros((m, m)), PLANT["R0"])
    Ea = sla.expm(Fa * tau)
    E = sla.expm(Fb * (T - tau)) @ Ea
    Om = vl_cost(Fa, Qa, tau) + Ea.T @ vl_cost(Fb, Qb, T - tau) @ Ea
    assert rel(ti.Phi[3], E[:n, :n]) < TOL and rel(ti.Gamma1[3], E[:n, n:n + m]) < TOL
    assert rel(ti.Gamma2[3], E[:n, n + m:]) < TOL and rel(ti.Omega[3], Om) < TOL
    Ga = sla.expm(np.block([[-A1, PLANT["Xi"]], [np.zeros((n, n)), A1.T]]) * tau)
    Gb = sla.expm(np.block([[-A2, PLANT["Xi"]], [np.zeros((n, n)), A2.T]]) * (T - tau))
    Pb = sla.expm(A2 * (T - tau))
    W = Pb @ (Ga[n:, n:].T @ Ga[:n, n:]) @ Pb.T + Gb[n:, n:].T @ Gb[:n, n:]
    assert rel(ti.Wk[3], W) < TOL


def test_time_varying_sub_intervals_have_a_step_doubling_error_estimate():
    T, tau, N = 0.25, 0.06, 6
    t = np.arange(N + 1) * T

    def integrals(s):
        tg = switching_grid(t, tau, s)
        A = PLANT["A"] + np.sin(3.0 * tg)[..., None, None] * np.diag([0.0, 0.8, -0.4])
        B = np.broadcast_to(PLANT["B"], tg.shape + (3, 2))
        return timing_integrals(t, tau, tg, A, B, PLANT["Q0"], PLANT["R0"], PLANT["Xi"], s)

    fine, ref = integrals(4), integrals(64)
    assert not np.any(fine.exact)
    actual = max(rel(getattr(fine, k), getattr(ref, k)) for k in ("Phi", "Gamma1", "Gamma2", "Omega", "Wk"))
    est = float(fine.error.max())
    # Richardson's estimate of a 4th-order method times the design's safety factor 2
    # (design.common.DOUBLING_SAFETY): above the true error, and not by more than 3 x 2
    assert actual < est < 6 * actual, (est, actual)
    # and the design carries it to the gains and the cost
    tg = switching_grid(t, tau, 4)
    A = PLANT["A"] + np.sin(3.0 * tg)[..., None, None] * np.diag([0.0, 0.8, -0.4])
    B = np.broadcast_to(PLANT["B"], tg.shape + (3, 2))
    C = np.broadcast_to(PLANT["C"], (N, 1, 3))
    d = design(t, tg, A, B, C, PLANT["Q0"], PLANT["R0"], PLANT["F0"], PLANT["Xi"], PLANT["Sigma0"],
               PLANT["Theta"], PLANT["mu0"], 4, delay=tau, estimator="current")
    assert 0 < d.uncertainty["expected_cost"] < 1e-4 and 0 < d.uncertainty["L"] < 1e-3


def test_time_varying_jacobians_on_the_sampling_grid_are_refused_with_a_delay():
    t = np.arange(6) * 0.2
    args = list(lti_inputs(t))
    A = np.array(args[2])
    A[2, 3] += 0.1  # varies within interval 2
    args[2] = A
    with pytest.raises(ValueError, match=r"k=2.*switching grid"):
        design(*args, delay=0.05)
    design(*args, delay=0.0, estimator="current")  # without a delay the sampling grid is the right one


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("tau", [-1e-3, 0.05, 0.06, float("nan"), float("inf"), "soon"])
def test_delay_out_of_range_names_delay(tau):
    t = np.array([0.0, 0.1, 0.15, 0.3])  # shortest interval 0.05
    with pytest.raises(ValueError, match=r"^delay"):
        design(*lti_inputs(t), delay=tau)


def test_instants_not_increasing_are_named_as_such_not_as_a_bad_delay():
    t = np.array([0.0, 0.2, 0.1, 0.3])
    for est in ("predictor", "current"):
        with pytest.raises(ValueError, match="t_samples must be strictly increasing"):
            design(t, *lti_inputs(np.arange(4) * 0.1)[1:], estimator=est)


def test_emulated_has_no_delayed_form_and_unknown_estimator():
    t = np.arange(6) * 0.2
    with pytest.raises(ValueError, match="emulated.*delay"):
        design(*lti_inputs(t), method="emulated", delay=0.05)
    with pytest.raises(ValueError, match="estimator"):
        design(*lti_inputs(t), estimator="filter")
    d = design(*lti_inputs(t), method="discrete", delay=0.05, estimator="current")
    assert d.regulator_weights is not None and d.Lu is not None


def test_timing_datasets_are_described_and_absent_for_the_paper_design():
    from dlqg_cli.design import dataset_descriptions

    t = np.arange(6) * 0.2
    assert design(*lti_inputs(t)).timing_datasets() == {}
    d = design(*lti_inputs(t), delay=0.05, estimator="current")
    data = d.timing_datasets()
    assert set(data) == {"Gamma1", "Gamma2", "Omega", "Lu", "S_aug", "cost_to_go_aug", "K", "P_filtered"}
    assert set(data) <= set(dataset_descriptions("digital"))
    assert data["Omega"].shape == (5, 7, 7) and data["K"].shape == (5, 3, 1)


@pytest.mark.slow
def test_two_link_arm_linearized_on_the_switching_grid():
    """The integration recipe on a nonlinear plant: linearize on the switching grid, design with the delay.

    The nominal input switches at t_k + tau (row 2k of the grid holds u0_{k-1}); as tau -> 0 the
    design tends to the one on the sampling grid at first order, and the step-doubling estimate
    matches the error of the gains (and bounds that of the cost) against 32 RK4 steps.
    """
    from dlqg_cli.design import switching_instants
    from dlqg_cli.integrate import integrate_zoh
    from dlqg_cli.linearize import linearize
    from dlqg_cli.models import TwoLink

    model = TwoLink()
    N, T = 12, 0.07
    t = np.arange(N + 1) * T
    u0 = np.array([[25.0 if k < 6 else -25.0, 9.0 if k % 4 < 2 else -9.0] for k in range(N)])
    Q0, R0, F0 = np.diag([1.0, 1.0, 0.1, 0.1]), np.diag([1e-3, 1e-2]), np.diag([10.0, 10.0, 1.0, 1.0])
    Xi, Sigma0, Theta = np.diag([0.0, 0.0, 1.0, 1.0]), 1e-4 * np.eye(4), 1e-4 * np.eye(4)

    def lin_design(tau, s):
        if tau == 0:
            ts, us = t, u0
        else:
            ts = switching_instants(t, tau)
            us = np.empty((2 * N, 2))
            us[1::2], us[2::2], us[0] = u0, u0[:-1], u0[0]
        lin = linearize(model, ts, us, integrate_zoh(model.f, np.zeros(4), us, ts, s), s)
        C = lin.C if tau == 0 else lin.C[0::2]  # the samples are the even switching instants
        return design(t, lin.t_grid, lin.A, lin.B, C, Q0, R0, F0, Xi, Sigma0, Theta, np.zeros(4), s,
                      estimator="current", delay=tau)

    d0 = lin_design(0.0, 8)
    dist = [abs(lin_design(tau, 8).expected_cost - d0.expected_cost) / d0.expected_cost for tau in (7e-6, 7e-7)]
    assert 9.5 < dist[0] / dist[1] < 10.5 and dist[1] < 1e-5, dist  # first order in tau
    tau = 0.3 * T
    ref, d = lin_design(tau, 32), lin_design(tau, 4)
    actual_L = rel(d.L, ref.L)
    assert actual_L / 3 < d.uncertainty["L"] < 3 * actual_L  # Richardson: the right size
    # the cost's estimate is conservative here (its leading errors partly cancel in the cost)
    assert abs(d.expected_cost - ref.expected_cost) / ref.expected_cost < d.uncertainty["expected_cost"] < 1e-5
