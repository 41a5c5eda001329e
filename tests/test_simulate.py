"""Tests of the Monte-Carlo simulation (docs/mathematics.md 5.4, 5.5, 6).

Two references judge the simulator:

* ``design.expected_cost`` and ``design.moments`` (docs/mathematics.md 5.5): the exact
  expectation for the continuous-time linear(ised) loop;
* :func:`scheme_moments` below: the exact mean and second moment of the
  simulator's own *discrete* scheme (RK4 steps, each followed by an increment
  ``N(0, W_h)``, trapezoid cost on the nodes) for the linearisation about the
  nominal, by propagating the second moment through every RK4 step. It has
  no Monte-Carlo error, so it separates the two things a Monte-Carlo
  comparison mixes: the sampling error (simulation vs scheme, z-scores) and
  the discretisation bias of the scheme (scheme vs design, deterministic).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from scipy.linalg import expm

from dlqg_cli.design import design
from dlqg_cli.errors import ConfigError
from dlqg_cli.integrate import integrate_zoh, rk4_step
from dlqg_cli.linearize import linearize
from dlqg_cli.models import LTI, LinearOutput, TwoLink, complex_step_jacobian
from dlqg_cli.simulate import BLOCK_SIZE, Compensator, Uncertainty, simulate, sqrt_psd


# --------------------------------------------------------------------------- helpers
class Problem:
    """A nominal, its linearisation, digital design and the compensator built from them."""

    def __init__(self, model, u0, t, s, x_init, Q0, R0, F0, Sigma0, Xi, Theta, dx0_mean):
        self.model, self.u0, self.t, self.s = model, u0, t, s
        self.N = len(t) - 1
        self.xn = integrate_zoh(model.f, x_init, u0, t, s)
        self.lin = linearize(model, t, u0, self.xn, s)
        self.C, self.y0 = self.lin.C, self.lin.y_nominal
        self.Q0, self.R0, self.F0 = Q0, R0, F0
        self.Sigma0, self.Xi, self.Theta = Sigma0, Xi, Theta
        self.dx0_mean = np.asarray(dx0_mean, dtype=float)

    def design(self, scale=1.0, method="digital"):
        lin = self.lin
        return design(self.t, lin.t_grid, lin.A, lin.B, lin.C, self.Q0, self.R0, self.F0,
                      scale * self.Xi, scale * self.Sigma0, scale * self.Theta, self.dx0_mean,
                      self.s, method)

    def compensator(self, d):
        return Compensator(self.t, self.s, self.u0, self.xn, self.y0, d.Phi, d.Gamma, self.C,
                           d.L, d.H, self.dx0_mean)

    def uncertainty(self, scale=1.0):
        return Uncertainty(self.xn[0] + self.dx0_mean, scale * self.Sigma0, scale * self.Xi,
                           scale * self.Theta)

    def run(self, plant, comp, unc, **kw):
        return simulate(plant, comp, unc, self.Q0, self.R0, self.F0, **kw)


def scheme_moments(model, comp, unc, Q0, R0, F0, q):
    """Exact expectation of the simulator's discrete scheme for the linearised loop.

    The state ``(dx, dxhat)`` is propagated in mean and second moment through
    the sample update (``du = -L dxhat``, predictor with ``Theta``) and every
    fine RK4 step, whose Jacobian along the fine-grid nominal is taken by the
    complex step (exact to round-off); each step adds ``W_h/q`` to the ``dx``
    block: the Van Loan exponential of ``A`` = the complex-step Jacobian of ``f``
    averaged over the design step's two nodes (the simulator's definition, by
    another method). The cost is accumulated exactly as the simulator does:
    trapezoid weights on the design nodes, the input term per interval, the
    terminal term.

    Returns
    -------
    cost : float
    mean : ndarray, shape (N+1, n)
    second : ndarray, shape (N+1, n, n)
        ``E[dx_k]`` and ``E[dx_k dx_k']`` at the samples.
    """
    t, s, N, n, m = comp.t_samples, comp.substeps, comp.N, comp.n, comp.m
    T = np.diff(t)
    h = T / s
    w = np.zeros(N * s + 1)
    for k in range(N):
        w[k * s : (k + 1) * s + 1] += h[k] * np.r_[0.5, np.ones(s - 1), 0.5]
    xf = integrate_zoh(model.f, comp.x_nominal[0], comp.u_nominal, t, s * q)
    dx0 = unc.x0_mean - comp.x_nominal[0]
    mu = np.r_[dx0, comp.dxhat0]
    M = np.outer(mu, mu)
    M[:n, :n] += unc.Sigma0
    Th = np.broadcast_to(unc.Theta, (N,) + unc.Theta.shape[-2:])
    def noise_cov(k, j):
        hf = h[k] / q
        u = comp.u_nominal[k]
        A = sum(complex_step_jacobian(lambda xc: model.f(xc, u, t[k]), comp.x_nominal[k * s + j + e])
                for e in (0, 1)) / 2
        big = np.zeros((2 * n, 2 * n))
        big[:n, :n], big[:n, n:], big[n:, n:] = -A, unc.Xi, A.T
        E = expm(big * hf)
        return E[n:, n:].T @ E[:n, n:]

    cost = 0.0
    means, seconds = [], []
    for k in range(N):
        means.append(mu[:n].copy())
        seconds.append(M[:n, :n].copy())
        cost += w[k * s] * np.trace(Q0 @ M[:n, :n])
        Phi, Gam, C, L, H = comp.Phi[k], comp.Gamma[k], comp.C[k], comp.L[k], comp.H[k]
        # sample: (dx, dxhat) -> (dx, dxhat_{k+1}, du)
        G = np.zeros((2 * n + m, 2 * n))
        G[:n, :n] = np.eye(n)
        G[n : 2 * n, :n] = H @ C
        G[n : 2 * n, n:] = Phi - H @ C - Gam @ L
        G[2 * n :, n:] = -L
        mu = G @ mu
        M = G @ M @ G.T
        M[n : 2 * n, n : 2 * n] += H @ Th[k] @ H.T
        cost += T[k] * np.trace(R0 @ M[2 * n :, 2 * n :])
        hf = h[k] / q
        Wj = [noise_cov(k, j) for j in range(s)]
        for i in range(s * q):
            fi = (k * s) * q + i
            z = np.r_[xf[fi], comp.u_nominal[k]]
            J = complex_step_jacobian(
                lambda zc: rk4_step(model.f, zc[..., :n], zc[..., n:], t[k] + i * hf, hf), z)
            F = np.eye(2 * n + m)
            F[:n, :n] = J[:, :n]
            F[:n, 2 * n :] = J[:, n:]
            mu = F @ mu
            M = F @ M @ F.T
            M[:n, :n] += Wj[i // q]
            if (i + 1) % q == 0 and (i + 1) // q < s:
                cost += w[k * s + (i + 1) // q] * np.trace(Q0 @ M[:n, :n])
        mu, M = mu[: 2 * n], M[: 2 * n, : 2 * n]
    means.append(mu[:n].copy())
    seconds.append(M[:n, :n].copy())
    cost += w[N * s] * np.trace(Q0 @ M[:n, :n]) + np.trace(F0 @ M[:n, :n])
    return cost, np.array(means), np.array(seconds)


def moment_z_scores(emp_second, mean, second, runs):
    """z-scores of empirical second moments against Gaussian predictions.

    For a Gaussian ``x`` with mean ``mu`` and covariance ``S``,
    ``var(x_i x_j) = S_ii S_jj + S_ij^2 + mu_i^2 S_jj + mu_j^2 S_ii + 2 mu_i mu_j S_ij``.
    """
    S = second - mean[:, :, None] * mean[:, None, :]
    d = np.einsum("kii->ki", S)
    var = (d[:, :, None] * d[:, None, :] + S**2 + mean[:, :, None] ** 2 * d[:, None, :]
           + mean[:, None, :] ** 2 * d[:, :, None] + 2 * mean[:, :, None] * mean[:, None, :] * S)
    return (emp_second - second) / np.sqrt(var / runs)


# --------------------------------------------------------------------------- problems
@pytest.fixture(scope="module")
def lti():
    """A lightly damped oscillator, position measured, 10 samples of 0.2 s."""
    A = np.array([[0.0, 1.0], [-2.0, -0.4]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    model = LTI(A, B, C)
    t = np.arange(11) * 0.2
    u0 = 0.3 * np.sin(np.arange(10))[:, None]
    # non-diagonal Q0 and Xi exercise the general (non-elementwise) paths
    return Problem(model, u0, t, 10, np.array([0.2, 0.0]), np.array([[1.0, 0.2], [0.2, 0.2]]),
                   np.array([[0.1]]), np.diag([4.0, 1.0]), np.diag([0.05, 0.1]),
                   np.array([[0.02, 0.03], [0.03, 0.5]]), np.array([[0.01]]), [0.3, -0.2])


def ibm_angles_plant():
    """The IBM 7535 B 04 two-link arm with its two angles as outputs (eq. 37, erratum 6)."""
    return LinearOutput(TwoLink(), np.eye(4)[:2], ["theta1", "theta2"], ["rad", "rad"])


def ibm_problem() -> Problem:
    """The IBM 7535 with the paper's noise and weights (eqs. 40-47).

    The nominal is a bang-bang-ish input, 20 samples of 0.07 s, 10 substeps
    (a stand-in for the time-optimal one of the optimize stage). Also used
    by benchmarks/bench_simulate.py.
    """
    u0 = np.zeros((20, 2))
    u0[:10] = [20.0, 7.0]
    u0[10:] = [-20.0, -7.0]
    t = np.arange(21) * 0.07
    return Problem(ibm_angles_plant(), u0, t, 10, np.zeros(4), np.diag([10.0, 1.0, 0.1, 0.1]),
                   0.1 * np.eye(2), np.diag([100.0, 10.0, 1.0, 1.0]), np.diag([0.01, 0.01, 0.09, 0.09]),
                   np.diag([0.235, 0.563, 3.20, 34.3]), 1e-4 * np.eye(2), np.zeros(4))


@pytest.fixture(scope="module")
def ibm():
    return ibm_problem()


@pytest.fixture(scope="module")
def ibm_plant(ibm):
    return ibm.model


@pytest.fixture(scope="module")
def ibm_design(ibm):
    return ibm.design()


# --------------------------------------------------------------------------- linear plant
@pytest.mark.slow
def test_scheme_is_exact_whatever_the_noise_grid(lti):
    """Exact-covariance increments: a finer noise grid changes nothing on a linear plant."""
    d = lti.design()
    comp, unc = lti.compensator(d), lti.uncertainty()
    cost = [scheme_moments(lti.model, comp, unc, lti.Q0, lti.R0, lti.F0, q)[0] for q in (1, 4)]
    # W_h is exact for any step length; only RK4's O(h^4) propagation error differs
    # between the grids (h = 0.02 s, |A| ~ 1.5: far below 1e-7)
    assert abs(cost[1] - cost[0]) < 1e-7 * cost[0], cost
    # what remains against the design is the trapezoid rule on the nodes (O(h^2)) and the
    # design's own RK4 integrals: 2.9e-5 absolute, 5e-4 relative measured
    assert abs(cost[0] - d.expected_cost) < 1e-3 * d.expected_cost, (cost, d.expected_cost)


@pytest.mark.slow
def test_linear_plant_mean_cost_matches_prediction(lti):
    d = lti.design()
    comp, unc = lti.compensator(d), lti.uncertainty()
    q = 1  # the default: the increments are exact, no finer noise grid is needed
    ref, _, _ = scheme_moments(lti.model, comp, unc, lti.Q0, lti.R0, lti.F0, q)
    res_small = lti.run(lti.model, comp, unc, runs=1250, seed=11, noise_substeps=q)
    res = lti.run(lti.model, comp, unc, runs=20000, seed=11, noise_substeps=q)
    se = res.cost_standard_error
    # Discretisation bias of the scheme, deterministic: must be well below the standard error
    # so that a 3-SE test against the continuous-time prediction is a fair one.
    assert abs(ref - d.expected_cost) < 0.2 * se
    # 3 standard errors: a 0.3 % false-alarm rate for a correct simulator.
    assert abs(res.mean_cost - ref) < 3 * se
    assert abs(res.mean_cost - d.expected_cost) < 3 * se
    assert abs(res_small.mean_cost - d.expected_cost) < 3 * res_small.cost_standard_error
    # 16x the runs: the standard error shrinks 4x (the SE estimates themselves are
    # accurate to a few percent at these sizes, hence [3.4, 4.6]).
    assert 3.4 < res_small.cost_standard_error / se < 4.6


@pytest.mark.slow
def test_linear_plant_sample_moments_match_propagation(lti):
    d = lti.design()
    comp, unc = lti.compensator(d), lti.uncertainty()
    q = 8
    _, mean, second = scheme_moments(lti.model, comp, unc, lti.Q0, lti.R0, lti.F0, q)
    # the scheme's moments converge to the design's exact-W propagation (bias < 0.5 %)
    mom = d.moments
    np.testing.assert_allclose(mean, mom.dx_mean, atol=1e-9)
    assert np.abs(second - mom.dx_second_moment).max() < 5e-3 * np.abs(mom.dx_second_moment).max()
    worst = []
    for runs in (1250, 20000):
        res = lti.run(lti.model, comp, unc, runs=runs, seed=5, noise_substeps=q)
        z = moment_z_scores(res.dx_second_moment, mean, second, runs)
        zd = moment_z_scores(res.dx_second_moment, mom.dx_mean, mom.dx_second_moment, runs)
        var = np.einsum("kii->ki", second) - mean**2
        zm = (res.dx_mean - mean) / np.sqrt(var / runs)
        # 33 correlated second-moment entries and 22 means: |z| < 4.5 has a false-alarm
        # rate of about 2e-4 even if they were independent (Bonferroni). Against the
        # design's moments the scheme's bias (< 0.5 %) adds under 0.5 to |z| at 20000 runs.
        assert np.abs(z).max() < 4.5 and np.abs(zm).max() < 4.5
        assert np.abs(zd).max() < 4.5
        worst.append(np.abs(res.dx_second_moment - second).max())
    # the error itself shrinks with the runs (expected 4x; 1.5x is beyond doubt)
    assert worst[1] < worst[0] / 1.5


def test_linear_deterministic_cost_is_quadratic_form(lti):
    """No noise, exact initial estimate: the cost is dx0' S_0 dx0 (docs/mathematics.md 5.2)."""
    d = lti.design()
    comp = lti.compensator(d)
    zero = Uncertainty(lti.xn[0] + lti.dx0_mean, np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((1, 1)))
    res = lti.run(lti.model, comp, zero, runs=1, seed=0)
    want = lti.dx0_mean @ d.S[0] @ lti.dx0_mean
    # trapezoid rule on 10 nodes per sample: O(h^2) = 4e-4 * (relative curvature); 1e-4 observed
    assert res.cost[0] == pytest.approx(want, rel=1e-3)
    # the predictor follows the state at every sample up to the plant's RK4 error: the design's
    # Phi, Gamma are exact (Van Loan) while the simulated plant takes 10 RK4 steps a sample,
    # local error ~ (|A| h)^5 / 120 per step; 1.8e-9 observed, 1e-8 leaves a factor 5
    np.testing.assert_allclose(res.xhat[0], res.x[0, ::10], rtol=0, atol=1e-8)


# --------------------------------------------------------------------------- nonlinear plant
def test_zero_noise_follows_nominal(ibm, ibm_design, ibm_plant):
    comp = ibm.compensator(ibm_design)
    zero = Uncertainty(ibm.xn[0], np.zeros((4, 4)), np.zeros((4, 4)), np.zeros((2, 2)))
    res = ibm.run(ibm_plant, comp, zero, runs=3, seed=1)
    # the same RK4 on the same inputs: equal to round-off (in fact bit for bit)
    np.testing.assert_allclose(res.x, np.broadcast_to(ibm.xn, res.x.shape), rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.u, np.broadcast_to(ibm.u0, res.u.shape), rtol=0, atol=1e-12)
    assert np.all(res.cost <= 1e-20)
    # a finer integration grid differs from the nominal by the nominal's RK4 error only
    fine = ibm.run(ibm_plant, comp, zero, runs=1, seed=1, noise_substeps=4)
    assert np.abs(fine.x[0] - ibm.xn).max() < 1e-6


def test_ibm_closed_loop_beats_open_loop(ibm, ibm_design, ibm_plant):
    comp, unc = ibm.compensator(ibm_design), ibm.uncertainty()
    closed = ibm.run(ibm_plant, comp, unc, runs=1000, seed=2)
    opened = ibm.run(ibm_plant, comp, unc, runs=1000, seed=2, open_loop=True)
    # Under the paper's large noise the closed loop still has less than half the open
    # loop's final angle error and a third of its cost.
    fe_c = np.abs(closed.final_error).mean(axis=0)
    fe_o = np.abs(opened.final_error).mean(axis=0)
    assert fe_c[0] < 0.5 * fe_o[0] and fe_c[1] < 0.75 * fe_o[1]
    assert np.sqrt(np.mean(closed.final_error**2)) < 0.6 * np.sqrt(np.mean(opened.final_error**2))
    assert closed.mean_cost < opened.mean_cost / 3
    # at the paper's noise level the nonlinear plant costs clearly more than the linear
    # prediction (docs/mathematics.md 6: a finding, measured here): some 40 % and 9 standard errors above
    # it (5 SE: a gap no sampling error explains)
    assert (closed.mean_cost - ibm_design.expected_cost) > 5 * closed.cost_standard_error
    assert closed.mean_cost > 1.2 * ibm_design.expected_cost
    assert np.all(opened.u == ibm.u0)


@pytest.mark.slow
def test_scaling_validation(ibm, ibm_plant):
    """docs/mathematics.md 6: scale Sigma0, Xi, Theta by s; MC mean / s converges to the prediction."""
    runs, seed = 2000, 7
    results, preds = {}, {}
    for scale in (1.0, 1e-2, 1e-4, 1e-6):
        d = ibm.design(scale)
        preds[scale] = d.expected_cost / scale
        unc = ibm.uncertainty().scaled(scale)
        results[scale] = ibm.run(ibm_plant, ibm.compensator(d), unc, runs=runs, seed=seed)
    # the gains do not change and the prediction scales by exactly s
    for scale in (1e-2, 1e-4, 1e-6):
        assert preds[scale] == pytest.approx(preds[1.0], rel=1e-9)
    g = {sc: r.mean_cost / sc for sc, r in results.items()}
    se = results[1e-6].cost_standard_error / 1e-6
    # The same seed gives every scale the same noise paths (common random numbers), so the
    # differences g(s) - g(1e-6) isolate the nonlinearity: it falls like s.
    ex = {sc: g[sc] - g[1e-6] for sc in (1.0, 1e-2, 1e-4)}
    assert ex[1.0] > 0.2 * preds[1.0]  # the paper's noise: far outside the linear regime
    assert abs(ex[1e-2]) < 0.1 * ex[1.0]
    assert abs(ex[1e-4]) < 0.05 * abs(ex[1e-2])
    # and the small-noise limit is the prediction: 3 standard errors plus the scheme's bias
    # (8e-6 relative at 10 substeps, measured in test_ibm_scheme_matches_small_noise_simulation)
    gap = {sc: abs(g[sc] - preds[sc]) / preds[sc] for sc in g}
    assert abs(g[1e-6] - preds[1e-6]) < 3 * se + 0.005 * preds[1e-6]
    assert gap[1.0] > gap[1e-2] and gap[1.0] > gap[1e-4]


@pytest.mark.slow
def test_ibm_scheme_matches_small_noise_simulation(ibm, ibm_plant):
    """At s -> 0 the nonlinear simulation is its linearisation: the scheme moments fit it."""
    scale = 1e-6
    d = ibm.design(scale)
    comp, unc = ibm.compensator(d), ibm.uncertainty(scale)
    ref, mean, second = scheme_moments(ibm.model, comp, unc, ibm.Q0, ibm.R0, ibm.F0, 1)
    res = ibm.run(ibm_plant, comp, unc, runs=4000, seed=3)
    # 3 standard errors (0.3 % false alarms); no bias allowance: same scheme
    assert abs(res.mean_cost - ref) < 3 * res.cost_standard_error
    z = moment_z_scores(res.dx_second_moment, mean, second, res.runs)
    # 210 correlated entries: |z| < 5 (Bonferroni bound 1e-4)
    assert np.abs(z).max() < 5.0
    # the exact-covariance increments leave 8e-6 relative (the trapezoid rule and the
    # time-varying Jacobian's O(h^3)); N(0, Xi h) increments were -0.16 %
    assert abs(ref - d.expected_cost) < 1e-4 * d.expected_cost


# --------------------------------------------------------------------------- bookkeeping
def test_stored_runs_reproduce_per_run_quantities(ibm, ibm_design, ibm_plant):
    comp, unc = ibm.compensator(ibm_design), ibm.uncertainty()
    lim = np.array([22.0, 8.0])
    res = ibm.run(ibm_plant, comp, unc, runs=100, seed=4, store_runs=5, u_limit=lim)
    s, N = ibm.s, ibm.N
    h = np.diff(ibm.t) / s
    for r in range(5):
        dx = res.x[r] - ibm.xn
        du = res.u[r] - ibm.u0
        q = np.einsum("ji,ik,jk->j", dx, ibm.Q0, dx)
        state = sum(h[k] * (0.5 * q[k * s] + q[k * s + 1 : (k + 1) * s].sum() + 0.5 * q[(k + 1) * s])
                    for k in range(N))
        inp = sum(np.diff(ibm.t)[k] * du[k] @ ibm.R0 @ du[k] for k in range(N))
        want = state + inp + dx[-1] @ ibm.F0 @ dx[-1]
        # same sums in another order: equal to ~1e-15 relative
        assert res.cost[r] == pytest.approx(want, rel=1e-12)
        np.testing.assert_allclose(res.final_error[r], dx[-1], rtol=0, atol=0)
        np.testing.assert_allclose(res.max_deviation[r], np.abs(dx).max(axis=0), rtol=0, atol=0)
        np.testing.assert_allclose(res.peak_input[r], np.abs(res.u[r]).max(axis=0), rtol=0, atol=0)
        # the compensator (docs/mathematics.md 5.4) with the saturated du actually applied
        dxh = res.xhat[r] - ibm.xn[::s]
        np.testing.assert_allclose(dxh[0], ibm.dx0_mean, atol=0)
        for k in range(N):
            u_want = np.clip(ibm.u0[k] - ibm_design.L[k] @ dxh[k], -lim, lim)
            np.testing.assert_allclose(res.u[r, k], u_want, rtol=1e-13, atol=1e-12)
            nxt = (ibm_design.Phi[k] @ dxh[k] + ibm_design.Gamma[k] @ du[k]
                   + ibm_design.H[k] @ (res.y[r, k] - ibm.y0[k] - ibm.C[k] @ dxh[k]))
            # the simulator sums (Phi - H C) dxhat + ...: the same to round-off
            np.testing.assert_allclose(dxh[k + 1], nxt, rtol=1e-10, atol=1e-12)
        # measurements: the angles plus noise of std 0.01 rad
        assert np.abs(res.y[r] - res.x[r, ::s][:N, :2]).max() < 0.05
    # the statistics over runs agree with the per-sample deviations of the stored runs'
    # shapes; and the node mean at the samples is the sample mean
    np.testing.assert_array_equal(res.dx_node_mean[::s], res.dx_mean)
    assert res.dx_node_std.shape == (N * s + 1, 4)


def test_saturation_limits_applied_input(ibm, ibm_design, ibm_plant):
    comp, unc = ibm.compensator(ibm_design), ibm.uncertainty()
    lim = np.array([25.0, 9.0])
    res = ibm.run(ibm_plant, comp, unc, runs=300, seed=8, u_limit=lim)
    free = ibm.run(ibm_plant, comp, unc, runs=300, seed=8)
    assert np.all(res.peak_input <= lim)
    assert np.all(np.abs(res.u) <= lim)
    assert np.any(free.peak_input > lim)  # the limit is active for this noise
    assert np.any(res.peak_input == lim)


def test_reproducible_and_chunk_independent(ibm, ibm_design, ibm_plant):
    comp, unc = ibm.compensator(ibm_design), ibm.uncertainty()

    def run(**kw):
        kw = {"runs": 200, "seed": 12, "store_runs": 70} | kw
        return ibm.run(ibm_plant, comp, unc, **kw)

    def same(a, b, n=None):
        for name in ("cost", "final_error", "max_deviation", "peak_input"):
            np.testing.assert_array_equal(getattr(a, name)[:n], getattr(b, name)[:n], err_msg=name)
        k = None if n is None else min(n, 70)
        for name in ("x", "u", "y", "xhat"):
            np.testing.assert_array_equal(getattr(a, name)[:k], getattr(b, name)[:k], err_msg=name)

    ref = run()
    same(ref, run())
    for chunk in (1, 64, 100, 128, 192):
        other = run(chunk_size=chunk)
        same(ref, other)
        for name in ("dx_mean", "dx_second_moment", "dx_node_mean", "dx_node_std"):
            np.testing.assert_array_equal(getattr(ref, name), getattr(other, name), err_msg=name)
    threaded = run(chunk_size=64, workers=2)
    same(ref, threaded)
    np.testing.assert_array_equal(ref.dx_second_moment, threaded.dx_second_moment)
    # the first R runs of a bigger simulation are an R-run simulation (also across a block)
    for R in (1, 10, 70):
        same(run(runs=R), ref, n=R)
    assert not np.array_equal(run(seed=13).cost, ref.cost)


def test_progress_reports_every_chunk(ibm, ibm_design, ibm_plant):
    calls = []
    comp, unc = ibm.compensator(ibm_design), ibm.uncertainty()
    ibm.run(ibm_plant, comp, unc, runs=150, seed=0, chunk_size=64,
            progress=lambda done, total: calls.append((done, total)))
    assert calls == [(0, 150), (64, 150), (128, 150), (150, 150)]


# --------------------------------------------------------------------------- errors
@pytest.mark.parametrize("runs", [0, -3, 2.5, True])
def test_bad_runs(ibm, ibm_design, ibm_plant, runs):
    with pytest.raises(ConfigError) as err:
        ibm.run(ibm_plant, ibm.compensator(ibm_design), ibm.uncertainty(), runs=runs, seed=0)
    assert err.value.key == "simulation.runs"


def test_dimension_mismatch_is_named(ibm, ibm_design, ibm_plant, lti):
    comp, unc = ibm.compensator(ibm_design), ibm.uncertainty()
    with pytest.raises(ConfigError, match=r"plant has n=2 states but the compensator has n=4"):
        ibm.run(lti.model, comp, unc, runs=1, seed=0)
    with pytest.raises(ConfigError, match=r"p=4 outputs but the compensator has p=2"):
        ibm.run(TwoLink(), comp, unc, runs=1, seed=0)
    bad = Uncertainty(unc.x0_mean, np.eye(3), unc.Xi, unc.Theta)
    with pytest.raises(ConfigError, match="4x4") as err:
        ibm.run(ibm_plant, comp, bad, runs=1, seed=0)
    assert err.value.key == "noise.Sigma0"
    with pytest.raises(ConfigError) as err:
        ibm.run(ibm_plant, comp, unc, runs=1, seed=0, u_limit=[1.0])
    assert err.value.key == "simulation.u_limit"
    with pytest.raises(ConfigError) as err:
        ibm.run(ibm_plant, comp, unc, runs=1, seed=-1)
    assert err.value.key == "simulation.seed"
    with pytest.raises(ValueError, match=r"compensator array Phi has shape \(20, 3, 3\)"):
        Compensator(ibm.t, ibm.s, ibm.u0, ibm.xn, ibm.y0, ibm_design.Phi[:, :3, :3],
                    ibm_design.Gamma, ibm.C, ibm_design.L, ibm_design.H, ibm.dx0_mean)
    with pytest.raises(ValueError, match=r"x_nominal has shape"):
        Compensator(ibm.t, 5, ibm.u0, ibm.xn, ibm.y0, ibm_design.Phi,
                    ibm_design.Gamma, ibm.C, ibm_design.L, ibm_design.H, ibm.dx0_mean)


def test_sqrt_psd_handles_singular():
    M = np.array([[1.0, 1.0], [1.0, 1.0]])  # rank one: Cholesky fails
    F = sqrt_psd(M)
    np.testing.assert_allclose(F @ F.T, M, atol=1e-15)
    D = np.diag([4.0, 0.0, 9.0])
    np.testing.assert_array_equal(sqrt_psd(D), np.diag([2.0, 0.0, 3.0]))
    assert BLOCK_SIZE == 64 and math.isfinite(F.sum())


def test_sqrt_psd_of_a_stack_is_each_matrix_s_factor_bit_for_bit():
    # the simulation factors one covariance per RK4 step in one call: the same numbers as one by one
    rng = np.random.default_rng(7)
    G = rng.standard_normal((6, 3, 3))
    stack = G @ np.swapaxes(G, -1, -2)
    stack[1] = np.diag([4.0, 0.0, 9.0])  # diagonal: the exact square root, as alone
    stack[4] = np.outer([1.0, 2.0, 0.0], [1.0, 2.0, 0.0])  # singular
    F = sqrt_psd(stack)
    for k in range(len(stack)):
        np.testing.assert_array_equal(F[k], sqrt_psd(stack[k]))
    np.testing.assert_allclose(F @ np.swapaxes(F, -1, -2), stack, atol=1e-13 * np.abs(stack).max())
    np.testing.assert_array_equal(F[1], np.diag([2.0, 0.0, 3.0]))


def test_per_sample_theta_equals_constant(ibm, ibm_design, ibm_plant):
    comp, unc = ibm.compensator(ibm_design), ibm.uncertainty()
    stacked = Uncertainty(unc.x0_mean, unc.Sigma0, unc.Xi, np.tile(unc.Theta, (ibm.N, 1, 1)))
    a = ibm.run(ibm_plant, comp, unc, runs=64, seed=9)
    b = ibm.run(ibm_plant, comp, stacked, runs=64, seed=9)
    np.testing.assert_array_equal(a.cost, b.cost)
