"""LTI plants a new user would write, against references that share no code with dlqg.

References: Van Loan's block exponentials written here from scipy.linalg.expm
(unscaled, one block per quantity, V from the vectorised W equation), the
finite-horizon recursions of docs/mathematics.md 5.2/5.3 and the closed cost formula of docs/mathematics.md
5.5 written here, and python-control's dlqr, dare and dlqe for the stationary
limits. The inputs come from the real linearize stage (an LTI model held at
rest), at the default substeps. Everything must agree to 1e-10 relative
(largest entry error over largest entry of the reference, per quantity).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from dlqg_cli.config import KEYS
from dlqg_cli.design import design
from dlqg_cli.linearize import linearize
from dlqg_cli.models import LTI

TRAJ_SUBSTEPS = KEYS["trajectory"]["substeps"].default
JAC_SUBSTEPS = KEYS["linearize"]["substeps"].default
TOL = 1e-10  # the target; the exponentials are exact, so only round-off remains


def rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.abs(a - b).max() / np.abs(b).max())


def ref_integrals(A, B, Q0, R0, Xi, T):
    n, m = B.shape
    F = np.zeros((n + m, n + m))
    F[:n, :n], F[:n, n:] = A, B
    E = sla.expm(np.block([[-F.T, sla.block_diag(Q0, R0)], [np.zeros_like(F), F]]) * T)
    Om = E[n + m:, n + m:].T @ E[: n + m, n + m:]
    G = sla.expm(np.block([[-A, Xi], [np.zeros((n, n)), A.T]]) * T)
    K = np.kron(np.eye(n), A) + np.kron(A, np.eye(n))
    d = n * n + 2
    H = np.zeros((d, d))
    H[0, 1:1 + n * n] = Q0.T.ravel(order="F")
    H[1:1 + n * n, 1:1 + n * n] = K
    H[1:1 + n * n, -1] = Xi.ravel(order="F")
    Ez = sla.expm(F * T)
    Om, W = 0.5 * (Om + Om.T), G[n:, n:].T @ G[:n, n:]
    return dict(Phi=Ez[:n, :n], Gamma=Ez[:n, n:], Qk=Om[:n, :n], Mk=Om[:n, n:], Rk=Om[n:, n:],
                Wk=0.5 * (W + W.T), Vk=sla.expm(H * T)[0, -1])


def ref_design(r, C, F0, Theta, Sigma0, mu0, N):
    """docs/mathematics.md 5.2, 5.3 and the closed formula of 5.5, written out for constant matrices."""
    Phi, G, Q, M, R, W, V = (r[k] for k in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk"))
    n, m = G.shape
    S = [F0]
    L, Lam = [], []
    for _ in range(N):
        Sk = S[-1]
        La = R + G.T @ Sk @ G
        Lk = np.linalg.solve(La, G.T @ Sk @ Phi + M.T)
        S.append(Q + Phi.T @ Sk @ Phi - (Phi.T @ Sk @ G + M) @ Lk)
        L.append(Lk)
        Lam.append(La)
    S, L, Lam = np.array(S[::-1]), np.array(L[::-1]), np.array(Lam[::-1])
    P = [Sigma0]
    H = []
    for _ in range(N):
        Pk = P[-1]
        Hk = Phi @ Pk @ C.T @ np.linalg.inv(C @ Pk @ C.T + Theta)
        P.append((Phi - Hk @ C) @ Pk @ (Phi - Hk @ C).T + Hk @ Theta @ Hk.T + W)
        H.append(Hk)
    P, H = np.array(P), np.array(H)
    cost = mu0 @ S[0] @ mu0 + np.trace(S[0] @ Sigma0) + sum(
        np.trace(S[k + 1] @ W) + np.trace(L[k].T @ Lam[k] @ L[k] @ P[k]) + V for k in range(N))
    return dict(S=S, L=L, P=P, H=H, cost=cost)


def oscillator():
    omega, zeta = 10.0, 0.02
    return dict(A=[[0.0, 1.0], [-omega**2, -2 * zeta * omega]], B=[[0.0], [1.0]], C=[[1.0, 0.0]],
                Q0=np.diag([1.0, 0.01]), R0=[[0.1]], F0=np.diag([10.0, 0.1]), Xi=np.diag([0.0, 4.0]),
                Theta=[[1e-4]], Sigma0=np.diag([0.01, 0.1]), mu0=[0.05, 0.0], T=0.3, N=400)  # omega T = 3


CASES = {
    "oscillator_wT3": oscillator(),
    # pendulum balanced upright: eigenvalues +-4.4 1/s
    "unstable_pendulum": dict(A=[[0.0, 1.0], [9.81 / 0.5, -0.1]], B=[[0.0], [4.0]], C=[[1.0, 0.0]],
                              Q0=np.diag([10.0, 1.0]), R0=[[0.1]], F0=np.diag([100.0, 1.0]),
                              Xi=np.diag([1e-4, 0.1]), Theta=[[1e-4]], Sigma0=np.diag([1e-3, 1e-2]),
                              mu0=[0.02, 0.0], T=0.05, N=200),
    "three_states_two_inputs_one_output": dict(
        A=[[-0.5, 1.0, 0.0], [0.0, -1.0, 2.0], [0.3, 0.0, -2.0]], B=[[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]],
        C=[[1.0, 1.0, 0.0]], Q0=np.diag([1.0, 2.0, 0.5]), R0=np.diag([0.5, 1.0]), F0=np.eye(3),
        Xi=np.diag([0.1, 0.2, 0.3]), Theta=[[0.01]], Sigma0=0.1 * np.eye(3), mu0=[0.1, -0.1, 0.2], T=0.2, N=100),
    "triple_integrator": dict(A=np.diag([1.0, 1.0], 1), B=[[0.0], [0.0], [1.0]], C=[[1.0, 0.0, 0.0]],
                              Q0=np.diag([1.0, 0.1, 0.01]), R0=[[0.01]], F0=np.diag([10.0, 1.0, 0.1]),
                              Xi=np.diag([0.0, 0.0, 1.0]), Theta=[[1e-4]], Sigma0=np.diag([1e-2, 1e-2, 1e-2]),
                              mu0=[0.1, 0.0, 0.0], T=0.1, N=300),
    "weights_1e-6_to_1e6": dict(
        A=[[-0.5, 1.0, 0.0], [0.0, -1.0, 2.0], [0.3, 0.0, -2.0]], B=[[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]],
        C=[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], Q0=np.diag([1e6, 1.0, 1e-6]), R0=np.diag([1e-6, 1e6]),
        F0=np.diag([1e6, 1.0, 1e-6]), Xi=np.diag([1e-6, 1.0, 1e6]), Theta=np.diag([1e-6, 1e6]),
        Sigma0=np.diag([1e-6, 1.0, 1e6]), mu0=[1e-3, 1.0, 1e3], T=0.2, N=100),
    # N = 2000 samples: the finite-horizon solution converges to the stationary one at both ends
    # (weights that damp the oscillator within the 20 s horizon)
    "oscillator_N2000": oscillator() | dict(Q0=np.diag([100.0, 1.0]), R0=[[0.01]], T=0.01, N=2000),
}


def lti_design(case: str, method: str = "digital"):
    c = {k: np.asarray(v, float) if k not in ("T", "N") else v for k, v in CASES[case].items()}
    N, T = c["N"], c["T"]
    t = np.arange(N + 1) * T
    plant = LTI(c["A"], c["B"], c["C"])
    # the plant held at rest at the origin (u = 0): the linearize stage on the default grids
    x_nodes = np.zeros((N * TRAJ_SUBSTEPS + 1, plant.n))
    lin = linearize(plant, t, np.zeros((N, plant.m)), x_nodes, TRAJ_SUBSTEPS, JAC_SUBSTEPS)
    d = design(t, lin.t_grid, lin.A, lin.B, lin.C, c["Q0"], c["R0"], c["F0"], c["Xi"], c["Sigma0"], c["Theta"],
               c["mu0"], JAC_SUBSTEPS, method)
    return c, d


@pytest.mark.parametrize("case", list(CASES))
def test_lti_design_matches_independent_van_loan_and_recursions(case):
    c, d = lti_design(case)
    r = ref_integrals(c["A"], c["B"], c["Q0"], c["R0"], c["Xi"], c["T"])
    assert np.all(d.integrals.exact) and d.uncertainty == {"expected_cost": 0.0, "L": 0.0, "H": 0.0}
    for name in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk"):
        got = getattr(d.integrals, name)
        want = np.broadcast_to(r[name], got.shape)
        assert rel(got, want) < TOL, (name, rel(got, want))
    ref = ref_design(r, c["C"], c["F0"], c["Theta"], c["Sigma0"], c["mu0"], c["N"])
    for name in ("S", "L", "P", "H"):
        assert rel(getattr(d, name), ref[name]) < TOL, (name, rel(getattr(d, name), ref[name]))
    # two routes to the predicted cost: the product's moment propagation, the reference's closed formula
    assert abs(d.expected_cost - ref["cost"]) < TOL * ref["cost"]


@pytest.mark.parametrize("case", list(CASES))
def test_lti_design_converges_to_python_control_dlqr_dare_dlqe(case):
    import control  # here, not at the top: importing it costs each test process seconds
    c, d = lti_design(case)
    r = ref_integrals(c["A"], c["B"], c["Q0"], c["R0"], c["Xi"], c["T"])
    K, S, _ = control.dlqr(r["Phi"], r["Gamma"], r["Qk"], r["Rk"], r["Mk"])
    X, _, _ = control.dare(r["Phi"], r["Gamma"], r["Qk"], r["Rk"], r["Mk"])
    Hs, P, _ = control.dlqe(r["Phi"], np.eye(len(c["A"])), c["C"], r["Wk"], c["Theta"])
    # every horizon is long against the closed-loop and estimator time constants: the first
    # sample's regulator and the last sample's predictor are stationary to round-off
    assert rel(S, X) < TOL
    assert rel(d.S[0], S) < TOL and rel(d.L[0], K) < TOL
    assert rel(d.P[-1], P) < TOL and rel(d.H[-1], Hs) < TOL


def test_emulated_and_discrete_on_an_lti_plant_match_care_and_their_own_weights():
    import control  # here, not at the top: importing it costs each test process seconds
    c, d = lti_design("oscillator_wT3", "emulated")
    Kc = sla.solve_continuous_are(c["A"], c["B"], c["Q0"], c["R0"])
    assert rel(d.S[0], Kc) < TOL  # exact exponentials of the Hamiltonian: the CARE fixed point
    c, dd = lti_design("oscillator_wT3", "discrete")
    Qd, Md, Rd = dd.regulator_weights
    np.testing.assert_array_equal(Qd, c["Q0"] * np.diff(dd.t_samples)[:, None, None])  # Q0 T_k
    assert not Md.any()
    r = ref_integrals(c["A"], c["B"], c["Q0"], c["R0"], c["Xi"], c["T"])
    K, _, _ = control.dlqr(r["Phi"], r["Gamma"], c["Q0"] * c["T"], c["R0"] * c["T"])
    assert rel(dd.L[0], K) < TOL
