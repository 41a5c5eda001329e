"""van_loan_integrals against references written here from scipy.linalg.expm and the vectorised ODE.

The references differ from the product's formulas: Phi, Gamma, Q, M, R from one
(2(n+m))-block exponential without scaling; W from kalmd's block; V from the
exponential of the vectorised W equation (n^2 + 2 states), which shares nothing
with the product's triple-block double integral.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from dlqg_cli.design import van_loan_integrals


def ref_lqrd(A, B, Q0, R0, T):
    n, m = B.shape
    F = np.zeros((n + m, n + m))
    F[:n, :n], F[:n, n:] = A, B
    E = sla.expm(np.block([[-F.T, sla.block_diag(Q0, R0)], [np.zeros_like(F), F]]) * T)
    E12, E22 = E[: n + m, n + m:], E[n + m:, n + m:]
    Om = E22.T @ E12
    return dict(Phi=E22[:n, :n], Gamma=E22[:n, n:], Qk=Om[:n, :n], Mk=Om[:n, n:], Rk=Om[n:, n:])


def ref_W(A, Xi, T):
    n = A.shape[0]
    E = sla.expm(np.block([[-A, Xi], [np.zeros((n, n)), A.T]]) * T)
    return E[n:, n:].T @ E[:n, n:]


def ref_V(A, Xi, Q0, T):
    """v(T) of dv/dt = tr(Q0 W), dW/dt = A W + W A' + Xi, vectorised into one exponential."""
    n = A.shape[0]
    K = np.kron(np.eye(n), A) + np.kron(A, np.eye(n))
    d = n * n + 2
    G = np.zeros((d, d))
    G[0, 1:1 + n * n] = Q0.T.ravel(order="F")
    G[1:1 + n * n, 1:1 + n * n] = K
    G[1:1 + n * n, -1] = Xi.ravel(order="F")
    return sla.expm(G * T)[0, -1]


def rel(a, b):
    return float(np.abs(np.asarray(a) - b).max() / np.abs(b).max())


def oscillator(omega=10.0, zeta=0.02):
    return np.array([[0.0, 1.0], [-omega**2, -2 * zeta * omega]]), np.array([[0.0], [1.0]])


CASES = {
    # omega T = 3: the exponential rotates by half a turn within the interval
    "oscillator_wT3": (*oscillator(), np.diag([1.0, 0.01]), np.array([[0.1]]), np.diag([0.0, 4.0]), 0.3),
    "unstable_pendulum": (np.array([[0.0, 1.0], [9.81 / 0.5, -0.1]]), np.array([[0.0], [4.0]]),
                          np.eye(2), np.array([[1.0]]), np.diag([1e-3, 0.2]), 0.1),
    "triple_integrator": (np.diag([1.0, 1.0], 1), np.array([[0.0], [0.0], [1.0]]), np.eye(3),
                          np.array([[1e-2]]), np.diag([0.0, 0.0, 1.0]), 0.5),
    # weights over twelve decades
    "wide_weights": (np.array([[-0.5, 1.0, 0.0], [0.0, -1.0, 2.0], [0.3, 0.0, -2.0]]),
                     np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]]), np.diag([1e6, 1.0, 1e-6]),
                     np.diag([1e-6, 1e6]), np.diag([1e-6, 1.0, 1e6]), 0.2),
}


@pytest.mark.parametrize("case", list(CASES))
def test_van_loan_equals_independent_exponentials(case):
    A, B, Q0, R0, Xi, T = CASES[case]
    vl = van_loan_integrals(A, B, Q0, R0, Xi, T)
    want = ref_lqrd(A, B, Q0, R0, T) | {"Wk": ref_W(A, Xi, T)}
    # both sides are expm to round-off; 1e-12 relative to each matrix's largest entry leaves
    # room for the different block sizes and scalings (measured <= 2e-14)
    for name, W in want.items():
        assert rel(getattr(vl, name)[0], W) < 1e-12, name
    assert abs(vl.Vk[0] - ref_V(A, Xi, Q0, T)) < 1e-12 * abs(ref_V(A, Xi, Q0, T))
    assert vl.error[0] == 0.0 and vl.exact[0]


def test_van_loan_many_lengths_at_once():
    A, B, Q0, R0, Xi, _ = CASES["oscillator_wT3"]
    Ts = np.array([0.01, 0.3, 1.7])
    vl = van_loan_integrals(A, B, Q0, R0, Xi, Ts)
    assert vl.Phi.shape == (3, 2, 2) and vl.Vk.shape == (3,)
    for k, T in enumerate(Ts):
        assert rel(vl.Phi[k], sla.expm(A * T)) < 1e-13  # round-off of one expm
        assert rel(vl.Wk[k], ref_W(A, Xi, T)) < 1e-12  # as above


def _grid(ts, s):
    frac = np.arange(2 * s + 1) / (2 * s)
    return ts[:-1, None] + np.diff(ts)[:, None] * frac


@pytest.mark.parametrize("s", [1, 3, 10])
def test_interval_integrals_of_an_lti_plant_are_exact_whatever_the_substeps(s):
    from dlqg_cli.design import interval_integrals

    A, B, Q0, R0, Xi, T = CASES["oscillator_wT3"]
    ts = np.arange(5) * T
    tg = _grid(ts, s)
    ii = interval_integrals(ts, tg, np.broadcast_to(A, tg.shape + A.shape), np.broadcast_to(B, tg.shape + B.shape),
                            Q0, R0, Xi, s)
    want = ref_lqrd(A, B, Q0, R0, T) | {"Wk": ref_W(A, Xi, T)}
    # RK4 with s = 1 at omega T = 3 would be off by O(1): only the exponentials pass 1e-12
    for name, W in want.items():
        for k in range(4):
            assert rel(getattr(ii, name)[k], W) < 1e-12, name
    assert np.all(ii.exact) and np.all(ii.error == 0.0) and ii.coarse is None


def test_a_time_varying_interval_is_integrated_and_gets_an_error_estimate():
    from dlqg_cli.design import interval_integrals

    A, B, Q0, R0, Xi, T = CASES["oscillator_wT3"]
    ts, s = np.array([0.0, 0.05, 0.1]), 10
    tg = _grid(ts, s)
    AA = np.array(np.broadcast_to(A, tg.shape + A.shape))
    AA[1] *= (1 + 0.1 * tg[1])[:, None, None]  # interval 1 varies in time, interval 0 does not
    ii = interval_integrals(ts, tg, AA, np.broadcast_to(B, tg.shape + B.shape), Q0, R0, Xi, s)
    assert ii.exact.tolist() == [True, False]
    assert ii.error[0] == 0.0 and 0.0 < ii.error[1] < 1e-4
