"""Independent references for the Monte-Carlo tests of a linear time-invariant plant.

* :func:`exact_integrals`: the interval integrals of docs/mathematics.md 5.1 (Phi, Gamma, Q_k,
  M_k, R_k, W_k, V_k) from matrix exponentials and 64-point Gauss-Legendre
  quadrature: exact to round-off for the smooth integrands of a short interval,
  and sharing no code with dlqg's design (fixed-step RK4 there).
* :class:`Oscillator`: a lightly damped oscillator
  (omega = 10 rad/s, zeta = 0.02, T = 0.3 s, 10 substeps) with a digital
  design, its compensator built from the *exact* Phi and Gamma (so that the
  exact expected cost of the loop is :func:`dlqg_cli.design.expected_cost_moments`
  of the exact integrals), and that exact expected cost.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from dlqg_cli.design import IntervalIntegrals, design, expected_cost_moments
from dlqg_cli.integrate import integrate_zoh
from dlqg_cli.linearize import linearize
from dlqg_cli.models import LTI
from dlqg_cli.simulate import Compensator, Uncertainty

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(64)


def exact_integrals(A, B, Q0, R0, Xi, T):
    """docs/mathematics.md 5.1's integrals over one interval of length T for dx/dt = A x + B u + w.

    Returns a dict of ``Phi, Gamma, Qk, Mk, Rk, Wk, Vk`` (single interval).
    """
    n, m = B.shape
    # E(t) = expm([[A, B], [0, 0]] t) = [[Phi(t), Gamma(t)], [0, I]]
    big = np.zeros((n + m, n + m))
    big[:n, :n], big[:n, n:] = A, B
    s = 0.5 * T * (_GL_NODES + 1.0)
    wts = 0.5 * T * _GL_WEIGHTS
    Qk = np.zeros((n, n))
    Mk = np.zeros((n, m))
    Rk = R0 * T
    Wk = np.zeros((n, n))
    Vk = 0.0
    for si, wi in zip(s, wts):
        E = expm(big * si)
        Ph, Ga = E[:n, :n], E[:n, n:]
        Qk = Qk + wi * Ph.T @ Q0 @ Ph
        Mk = Mk + wi * Ph.T @ Q0 @ Ga
        Rk = Rk + wi * Ga.T @ Q0 @ Ga
        S = Ph @ Xi @ Ph.T  # noise of age si
        Wk = Wk + wi * S
        # V = int_0^T tr(Q0 W(t)) dt = int_0^T (T - s) tr(Q0 Phi(s) Xi Phi(s)') ds
        Vk += wi * (T - si) * np.trace(Q0 @ S)
    E = expm(big * T)
    return {"Phi": E[:n, :n], "Gamma": E[:n, n:], "Qk": Qk, "Mk": Mk, "Rk": Rk, "Wk": Wk, "Vk": Vk}


class Oscillator:
    """A lightly damped oscillator, a digital design, and the exact expected cost of the loop."""

    def __init__(self, N=20, T=0.3, s=10, omega=10.0, zeta=0.02, Q0=((1.0, 0.1), (0.1, 0.02)),
                 Xi=((0.01, 0.0), (0.0, 2.0)), Sigma0=(0.01, 0.5), F0=(5.0, 0.05)):
        A = np.array([[0.0, 1.0], [-omega**2, -2 * zeta * omega]])
        B = np.array([[0.0], [1.0]])
        C = np.array([[1.0, 0.0]])
        self.model = LTI(A, B, C)
        self.t = np.arange(N + 1) * T
        self.s, self.N = s, N
        self.u0 = 0.5 * np.sin(0.7 * np.arange(N))[:, None]
        x_init = np.array([0.1, 0.0])
        self.xn = integrate_zoh(self.model.f, x_init, self.u0, self.t, s)
        lin = linearize(self.model, self.t, self.u0, self.xn, s)
        self.Q0 = np.array(Q0, dtype=float)
        self.R0 = np.array([[0.01]])
        self.F0 = np.diag(F0)
        self.Sigma0 = np.diag(Sigma0)
        self.Xi = np.array(Xi, dtype=float)
        self.Theta = np.array([[1e-3]])
        self.dx0_mean = np.array([0.05, -0.2])
        d = design(self.t, lin.t_grid, lin.A, lin.B, lin.C, self.Q0, self.R0, self.F0, self.Xi,
                   self.Sigma0, self.Theta, self.dx0_mean, s, "digital")
        ex = exact_integrals(A, B, self.Q0, self.R0, self.Xi, T)
        ii = IntervalIntegrals(**{k: np.broadcast_to(v, (N,) + np.shape(v)).copy() for k, v in ex.items()})
        self.exact_Phi, self.exact_Gamma = ii.Phi, ii.Gamma
        self.comp = Compensator(self.t, s, self.u0, self.xn, lin.y_nominal, ii.Phi, ii.Gamma, lin.C,
                                d.L, d.H, self.dx0_mean)
        self.unc = Uncertainty(self.xn[0] + self.dx0_mean, self.Sigma0, self.Xi, self.Theta)
        self.expected_cost = float(expected_cost_moments(ii, d.L, d.H, lin.C, self.Theta, self.Sigma0,
                                                         self.dx0_mean, self.F0).cost)
        self.design = d

    def scheme_cost(self, step_cov, q: int = 1) -> float:
        """Exact expected cost of the simulator's scheme on this plant, for increments of covariance
        ``step_cov(h)`` after each RK4 step (trapezoid cost on the design nodes, as simulated).

        No Monte-Carlo error: it isolates the scheme's bias. ``step_cov = lambda h: Xi * h`` is the
        Euler-Maruyama scheme dlqg used before (first order).
        """
        A, B, n, m = self.model.A, self.model.B, 2, 1
        comp, T, s, N = self.comp, self.t[1] - self.t[0], self.s, self.N
        h = T / s
        hf = h / q
        Ah = A * hf
        P = np.eye(n) + Ah + Ah @ Ah / 2 + Ah @ Ah @ Ah / 6 + Ah @ Ah @ Ah @ Ah / 24  # RK4 on a linear plant
        G = hf * (np.eye(n) + Ah / 2 + Ah @ Ah / 6 + Ah @ Ah @ Ah / 24) @ B
        S = step_cov(hf)
        wn = h * np.r_[0.5, np.ones(s - 1), 0.5]
        mu = np.r_[self.dx0_mean, comp.dxhat0]
        M = np.outer(mu, mu)
        M[:n, :n] += self.Sigma0
        cost = 0.0
        for k in range(N):
            Phi, Gam, C, L, H = comp.Phi[k], comp.Gamma[k], comp.C[k], comp.L[k], comp.H[k]
            Gm = np.zeros((2 * n + m, 2 * n))
            Gm[:n, :n] = np.eye(n)
            Gm[n : 2 * n, :n] = H @ C
            Gm[n : 2 * n, n:] = Phi - H @ C - Gam @ L
            Gm[2 * n :, n:] = -L
            M = Gm @ M @ Gm.T
            M[n : 2 * n, n : 2 * n] += H @ self.Theta @ H.T
            cost += T * np.trace(self.R0 @ M[2 * n :, 2 * n :])
            F = np.eye(2 * n + m)
            F[:n, :n], F[:n, 2 * n :] = P, G
            cost += wn[0] * np.trace(self.Q0 @ M[:n, :n])
            for j in range(s):
                for _ in range(q):
                    M = F @ M @ F.T
                    M[:n, :n] += S
                cost += wn[j + 1] * np.trace(self.Q0 @ M[:n, :n])
            M = M[: 2 * n, : 2 * n]
        return float(cost + np.trace(self.F0 @ M[:n, :n]))
