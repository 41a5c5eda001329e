"""Windowed reachability and reconstructibility of a sampled linearization, against independent truth.

Truth: the Gramians written out as explicit sums of explicit products; the
rank verdicts of python-control's ctrb/obsv on the sampled system; the
Kalman-Ho-Narendra condition (a lightly damped oscillator sampled at
omega_d T = pi loses both properties); the continuous finite-time Gramians in
closed form through Lyapunov equations; and the invariances (units, and
sampling never reaching more than continuous inputs of the same energy).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_lyapunov

from dlqg_cli.analysis import (analyse, lost_intervals, reachability_gramians, reconstructibility_gramians,
                               scaled_spectrum)

EPS = np.finfo(float).eps


def _sampled(A, B, T):
    """Phi = e^{AT}, Gamma = int_0^T e^{As} ds B (Van Loan's block exponential)."""
    n, m = B.shape
    E = expm(np.block([[A, B], [np.zeros((m, n + m))]]) * T)
    return E[:n, :n], E[:n, n:]


def _lti_case(A, B, C, T, N, s=4):
    """The arguments of analyse() for an LTI plant sampled every T (the grid and Jacobians constant)."""
    n, m = B.shape
    Phi, Gamma = _sampled(A, B, T)
    t = T * np.arange(N + 1)
    t_grid = t[:-1, None] + (T / s) * np.arange(2 * s + 1)[None, :] / 2
    G = 2 * s + 1
    return dict(t_samples=t, t_grid=t_grid, A=np.broadcast_to(A, (N, G, n, n)), B=np.broadcast_to(B, (N, G, n, m)),
                C=np.broadcast_to(C, (N,) + C.shape), Phi=np.broadcast_to(Phi, (N, n, n)),
                Gamma=np.broadcast_to(Gamma, (N, n, m)), substeps=s)


def _oscillator(zeta=0.02, omega=2.0):
    A = np.array([[0.0, 1.0], [-omega**2, -2 * zeta * omega]])
    return A, np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]), omega * np.sqrt(1 - zeta**2)


def _random_ltv(rng, N, n, m, p):
    Phi = np.eye(n) + 0.3 * rng.standard_normal((N, n, n))
    return Phi, rng.standard_normal((N, n, m)), rng.standard_normal((N, p, n))


def _transition(Phi, j, i):
    """Phi(j, i) = Phi_{j-1} ... Phi_i, written out."""
    P = np.eye(Phi.shape[1])
    for q in range(i, j):
        P = Phi[q] @ P
    return P


def test_gramians_are_the_explicit_sums():
    rng = np.random.default_rng(1)
    N, n, m, p, J = 9, 3, 2, 2, 4
    Phi, Gamma, C = _random_ltv(rng, N, n, m, p)
    T = rng.uniform(0.05, 0.2, N)
    R0 = np.array([[2.0, 0.3], [0.3, 0.5]])
    Theta = np.array([[1e-2, 2e-3], [2e-3, 4e-3]])
    Wr = reachability_gramians(Phi, Gamma, R0, T, J)
    Wo = reconstructibility_gramians(Phi, C, Theta, J)
    assert Wr.shape == Wo.shape == (N - J + 1, n, n)
    for k in range(N - J + 1):
        want_r = sum(_transition(Phi, k + J, i + 1) @ Gamma[i] @ np.linalg.inv(R0 * T[i]) @ Gamma[i].T
                     @ _transition(Phi, k + J, i + 1).T for i in range(k, k + J))
        want_o = sum(_transition(Phi, i, k).T @ C[i].T @ np.linalg.inv(Theta) @ C[i] @ _transition(Phi, i, k)
                     for i in range(k, k + J))
        # a sum of J products of about J matrices of norm ~2: round-off of some 1e-13 relative
        np.testing.assert_allclose(Wr[k], want_r, rtol=1e-11, atol=1e-11 * np.abs(want_r).max())
        np.testing.assert_allclose(Wo[k], want_o, rtol=1e-11, atol=1e-11 * np.abs(want_o).max())


@pytest.mark.parametrize("ratio", [0.3, 0.6, 1.0, 1.45, 2.0])
def test_rank_verdicts_agree_with_ctrb_and_obsv(ratio):
    """At every T the scaled verdict says what the rank of python-control's ctrb/obsv says.

    ``ratio = omega_d T / pi``: 1 and 2 are pathological sample times.
    """
    import control  # here, not at the top: importing it costs each test process seconds
    A, B, C, wd = _oscillator(zeta=0.0004)
    case = _lti_case(A, B, C, ratio * np.pi / wd, N=6)
    res = analyse(**case, R0=np.eye(1), Theta=np.eye(1) * 1e-4, window=2)
    Phi, Gamma = case["Phi"][0], case["Gamma"][0]
    full_c = np.linalg.matrix_rank(control.ctrb(Phi, Gamma)) == 2
    full_o = np.linalg.matrix_rank(control.obsv(Phi, C)) == 2
    assert full_c == full_o == (ratio not in (1.0, 2.0))
    assert bool((res.reachability.sigma > 1e-8).all()) == full_c
    assert bool((res.reconstructibility.sigma > 1e-8).all()) == full_o


def test_the_oscillator_loses_both_at_omega_T_pi_and_recovers_on_both_sides():
    A, B, C, wd = _oscillator()
    figures = {}
    for ratio in (0.7, 0.9, 1.0, 1.1, 1.3):
        res = analyse(**_lti_case(A, B, C, ratio * np.pi / wd, N=8), R0=np.eye(1) * 0.1, Theta=np.eye(1) * 1e-4,
                      window=2)
        figures[ratio] = res
    at = figures[1.0]
    # Kalman-Ho-Narendra: the eigenvalues -zeta omega +- i omega_d alias at omega_d T = pi
    assert at.reachability.sigma.max() < 1e-12 and at.reconstructibility.sigma.max() < 1e-12
    assert at.losses() and "not 2-step controllable" in at.messages()[0]
    for ratio in (0.7, 0.9, 1.1, 1.3):
        res = figures[ratio]
        assert res.reachability.sigma.min() > 1e-3, ratio
        assert res.reconstructibility.sigma.min() > 1e-3, ratio
        assert not res.losses()
    # closer to pi is worse, on both sides
    assert figures[0.9].reachability.sigma.min() < figures[0.7].reachability.sigma.min()
    assert figures[1.1].reachability.sigma.min() < figures[1.3].reachability.sigma.min()
    # the continuous counterparts do not see the sample time's pathology
    for res in figures.values():
        assert res.reachability.sigma_continuous.min() > 1e-2
        assert res.reconstructibility.sigma_continuous.min() > 1e-2


def test_continuous_gramians_are_the_closed_forms():
    """int_0^tau e^{As} X e^{A's} ds = P - e^{A tau} P e^{A' tau}, A P + P A' + X = 0 (A stable)."""
    A, B, C, wd = _oscillator(zeta=0.3)
    T, N, J = 0.25, 7, 3
    R0, Theta = np.eye(1) * 0.5, np.eye(1) * 2e-3
    res = analyse(**_lti_case(A, B, C, T, N), R0=R0, Theta=Theta, window=J)
    tau = J * T
    E = expm(A * tau)
    P = solve_continuous_lyapunov(A, -B @ np.linalg.inv(R0) @ B.T)
    Y = solve_continuous_lyapunov(A.T, -C.T @ np.linalg.inv(Theta * T) @ C)
    # Van Loan on each interval is exact: agreement to round-off of the recursions
    np.testing.assert_allclose(res.reachability.continuous[0], P - E @ P @ E.T, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(res.reconstructibility.continuous[0], Y - E.T @ Y @ E, rtol=1e-10,
                               atol=1e-10 * np.abs(Y).max())


def test_sampling_never_reaches_more_than_continuous_inputs_of_the_same_energy():
    rng = np.random.default_rng(4)
    A = rng.standard_normal((3, 3)) - 2 * np.eye(3)
    B, C = rng.standard_normal((3, 2)), rng.standard_normal((1, 3))
    for T in (0.05, 0.3, 1.0):
        res = analyse(**_lti_case(A, B, C, T, N=8), R0=np.diag([0.3, 2.0]), Theta=np.eye(1), window=3)
        for W, Wc in zip(res.reachability.sampled, res.reachability.continuous):
            gap = np.linalg.eigvalsh(Wc - W)
            assert gap.min() >= -1e-12 * np.abs(Wc).max(), (T, gap)


def test_the_figures_do_not_depend_on_units():
    """Radians to degrees, N m to mN m, metres to millimetres: the same scaled figures to round-off."""
    rng = np.random.default_rng(7)
    A = rng.standard_normal((3, 3)) - np.eye(3)
    B, C = rng.standard_normal((3, 2)), rng.standard_normal((2, 3))
    R0, Theta = np.diag([0.1, 0.4]), np.diag([1e-4, 4e-4])
    D = np.diag([180 / np.pi, 1.0, 1e3])  # states in new units: x' = D x
    Su = np.diag([1e3, 1.0])  # inputs: u' = Su u
    Sy = np.diag([180 / np.pi, 1e3])  # outputs: y' = Sy y
    base = analyse(**_lti_case(A, B, C, 0.2, N=10), R0=R0, Theta=Theta, window=4)
    Di, Sui = np.linalg.inv(D), np.linalg.inv(Su)
    other = analyse(**_lti_case(D @ A @ Di, D @ B @ Sui, Sy @ C @ Di, 0.2, N=10), R0=Sui @ R0 @ Sui,
                    Theta=Sy @ Theta @ Sy, window=4)
    for kind in ("reachability", "reconstructibility"):
        a, b = getattr(base, kind), getattr(other, kind)
        for name in ("sigma", "cond", "sigma_continuous", "cond_continuous"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=1e-12, err_msg=f"{kind}.{name}")
        np.testing.assert_allclose(b.sigma_horizon, a.sigma_horizon, rtol=1e-12)


def test_a_state_no_output_sees_is_flagged_whatever_its_scale():
    """An integrator state that nothing measures (theta1 of the horizontal arm measured by velocities only)."""
    A = np.array([[0.0, 1.0], [0.0, -0.5]])  # angle, velocity; nothing depends on the angle
    B, C = np.array([[0.0], [1.0]]), np.array([[0.0, 1.0]])  # only the velocity is measured
    res = analyse(**_lti_case(A, B, C, 0.1, N=10), R0=np.eye(1), Theta=np.eye(1) * 1e-4, window=4)
    assert res.reconstructibility.sigma.max() == 0.0 and res.reconstructibility.sigma_horizon == 0.0
    assert res.reconstructibility.sigma_continuous.max() == 0.0  # no measurement sees it in continuous time either
    assert res.reachability.sigma.min() > 1e-4  # it is controllable
    [(kind, window, a, b, s)] = res.losses()
    assert (kind, window, a, b) == ("reconstructibility", 4, 0.0, pytest.approx(1.0))


def test_scaled_spectrum_of_a_correlation_matrix():
    W = np.array([[4.0, 2.0 * 0.6], [2.0 * 0.6, 1.0]])  # correlation 0.6
    sigma, cond = scaled_spectrum(W)
    assert sigma == pytest.approx(0.4, rel=1e-14) and cond == pytest.approx(1.6 / 0.4, rel=1e-14)
    sigma, cond = scaled_spectrum(np.diag([1.0, 0.0]))
    assert sigma == 0.0 and cond == np.inf
    # a diagonal entry at round-off of its own magnitude is no reach at all
    sigma, _ = scaled_spectrum(np.diag([1.0, 1e-40]), magnitude=np.diag([1.0, 1.0]))
    assert sigma == 0.0


def test_lost_windows_merge_into_stretches():
    t0, t1 = np.arange(6.0), np.arange(6.0) + 2
    sigma = np.array([1.0, 1e-12, 1e-10, 1.0, 1.0, 1e-14])
    assert lost_intervals(t0, t1, sigma, 1e-8) == [(1.0, 4.0, 1e-12), (5.0, 7.0, 1e-14)]


def test_a_window_longer_than_the_horizon_is_a_value_error():
    A, B, C, _ = _oscillator()
    with pytest.raises(ValueError, match="window must be an integer in 1 .. N = 4"):
        analyse(**_lti_case(A, B, C, 0.3, N=4), R0=np.eye(1), Theta=np.eye(1), window=5)


def test_continuous_reconstructibility_of_a_time_varying_plant_against_an_ode_solver():
    """The reversed-time integral of the module against int Phi' C' (Theta T)^-1 C Phi ds by DOP853."""
    from scipy.integrate import solve_ivp

    def A_of(t):
        return np.array([[0.0, 1.0], [-4.0 - np.sin(3 * t), -0.3 + 0.2 * np.cos(2 * t)]])

    N, s, T = 3, 80, 0.4
    t = T * np.arange(N + 1)
    t_grid = t[:-1, None] + (T / s) * np.arange(2 * s + 1)[None, :] / 2
    A = np.array([[A_of(tau) for tau in row] for row in t_grid])
    B = np.ones(A.shape[:2] + (2, 1))  # not in what the outputs see; nonzero, so the reachability half is regular
    C = np.array([[[1.0, 0.2]], [[0.5, 1.0]], [[1.0, -0.3]]])
    Theta = np.eye(1) * 1e-2
    Phi, Gamma = np.broadcast_to(np.eye(2), (N, 2, 2)), np.ones((N, 2, 1))  # the sampled side: not compared here
    # one-interval windows: the continuous Gramian of the window starting at t_k is that interval's integral
    got = analyse(t, t_grid, A, B, C, Phi, Gamma, np.eye(1), Theta, s, window=1).reconstructibility.continuous
    for k in range(N):
        Q = C[k].T @ np.linalg.inv(Theta * T) @ C[k]

        def rhs(tau, y):
            Phi = y[:4].reshape(2, 2)
            return np.concatenate([(A_of(tau) @ Phi).ravel(), (Phi.T @ Q @ Phi).ravel()])

        sol = solve_ivp(rhs, (t[k], t[k + 1]), np.concatenate([np.eye(2).ravel(), np.zeros(4)]),
                        method="DOP853", rtol=1e-12, atol=1e-12)
        want = sol.y[4:, -1].reshape(2, 2)
        # RK4 with 80 steps of 5 ms on a smooth A(t): the error, fourth order, is ~1e-9 of the integral
        np.testing.assert_allclose(got[k], want, rtol=1e-8, atol=1e-8 * np.abs(want).max())
