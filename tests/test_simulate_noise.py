"""The Monte-Carlo noise scheme against exact references: the Monte-Carlo must be unbiased.

The plant is a lightly damped oscillator (omega = 10 rad/s,
zeta = 0.02, T = 0.3 s, 10 substeps), its cost weighted on the velocity, where
the noise covariance matters most. The truth is the exact expected cost of the
loop (:mod:`sim_reference`: matrix exponentials and Gauss-Legendre quadrature,
no RK4), and the exact expectation of the simulator's own scheme (no
Monte-Carlo error) separates the scheme's bias from the sampling error.
"""

from __future__ import annotations

import numpy as np
import pytest
from sim_reference import Oscillator, exact_integrals

from dlqg_cli.config import KEYS
from dlqg_cli.errors import ConfigError
from dlqg_cli.noise import XI_CONVENTIONS, design_intensity, step_covariance
from dlqg_cli.simulate import Uncertainty, simulate

VELOCITY_WEIGHTED = {"Q0": ((0.01, 0.0), (0.0, 1.0)), "F0": (0.01, 0.1), "Sigma0": (1e-4, 1e-2),
                     "Xi": ((0.0, 0.0), (0.0, 2.0))}


@pytest.fixture(scope="module")
def osc():
    return Oscillator(**VELOCITY_WEIGHTED)


def _rk4_forcing(A, h):
    """The response of one RK4 step of a linear plant to a constant forcing (an input B = I)."""
    Ah = A * h
    return h * (np.eye(A.shape[0]) + Ah / 2 + Ah @ Ah / 6 + Ah @ Ah @ Ah / 24)


def test_step_covariance_is_the_exact_integral():
    rng = np.random.default_rng(1)
    A = np.array([[0.0, 1.0], [-100.0, -0.4]])
    Xi = np.array([[0.01, 0.002], [0.002, 2.0]])
    for h in (1e-3, 0.03, 0.3):  # up to ||A h|| = 30: the scaling-and-squaring branch
        want = exact_integrals(A, np.zeros((2, 1)), np.eye(2), np.eye(1), Xi, h)["Wk"]
        # two exact methods (series with squaring; 64-point Gauss-Legendre of expm): round-off
        np.testing.assert_allclose(step_covariance(A, Xi, h), want, rtol=0, atol=1e-13 * np.abs(want).max())
    As = rng.normal(size=(3, 4, 4))
    Xi4 = np.diag([1.0, 0.0, 3.0, 4.0])
    got = step_covariance(As, Xi4, 0.1)
    for Ai, Wi in zip(As, got):
        want = exact_integrals(Ai, np.zeros((4, 1)), np.eye(4), np.eye(1), Xi4, 0.1)["Wk"]
        np.testing.assert_allclose(Wi, want, rtol=0, atol=1e-13 * np.abs(want).max())


def test_scheme_expectation_is_unbiased_where_euler_was_not(osc):
    """Deterministic (no sampling error): the scheme's exact expected cost against the truth."""
    exact = osc.expected_cost
    new = osc.scheme_cost(lambda h: step_covariance(osc.model.A, osc.Xi, h))
    old = osc.scheme_cost(lambda h: osc.Xi * h)
    # what remains is RK4's own error in propagating the state (omega h = 0.3) and the
    # trapezoid rule on the nodes: -1.2e-4 measured; 5e-4 leaves 4x margin, well inside 0.2 %
    assert abs(new / exact - 1) < 5e-4, new / exact - 1
    # the naive increments N(0, Xi h): +2.7 % (6 standard errors of
    # 20 000 runs), so the Monte-Carlo tests below would fail with them
    assert old / exact - 1 > 0.02, old / exact - 1
    # one draw split around the step, RK4(x + w/2) + w/2: second order, and -2.2 % here
    I = np.eye(2)
    P = I + sum(np.linalg.matrix_power(osc.model.A * 0.03, j) / f for j, f in ((1, 1), (2, 2), (3, 6), (4, 24)))
    split = osc.scheme_cost(lambda h: (P + I) @ osc.Xi @ (P + I).T * h / 4)
    assert split / exact - 1 < -0.015, split / exact - 1


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.slow
def test_oscillator_monte_carlo_at_default_settings(osc, seed):
    res = simulate(osc.model, osc.comp, osc.unc, osc.Q0, osc.R0, osc.F0, runs=20_000, seed=seed)
    z = (res.mean_cost - osc.expected_cost) / res.cost_standard_error
    # 3 standard errors: a 0.3 % false alarm per seed for an unbiased simulator
    assert abs(z) < 3, z


@pytest.mark.slow
def test_oscillator_bias_at_200000_runs(osc):
    res = simulate(osc.model, osc.comp, osc.unc, osc.Q0, osc.R0, osc.F0, runs=200_000, seed=7, workers=2)
    rel_se = res.cost_standard_error / osc.expected_cost
    bias = res.mean_cost / osc.expected_cost - 1
    # at 200 000 runs the standard error is 0.13 %: the measured deviation (-0.02 % for this
    # seed) is within 3 SE of zero, and the scheme's own bias is -0.012 % (test above)
    assert rel_se < 0.0015
    assert abs(bias) < 3 * rel_se, (bias, rel_se)


@pytest.mark.slow
def test_held_noise_simulates_the_held_process(osc):
    """Held draws: the simulator's mean cost is the held process's exact expectation."""
    h = (osc.t[1] - osc.t[0]) / osc.s
    unc = Uncertainty(osc.unc.x0_mean, osc.Sigma0, osc.Xi / h, osc.Theta, "held_step_variance")
    # held over one RK4 step, xi ~ N(0, Xi/h) adds G (Xi/h) G' with G the RK4 forcing response
    G = _rk4_forcing(osc.model.A, h)
    held = osc.scheme_cost(lambda hh: G @ (osc.Xi / h) @ G.T)
    res = simulate(osc.model, osc.comp, unc, osc.Q0, osc.R0, osc.F0, runs=20_000, seed=4)
    z = (res.mean_cost - held) / res.cost_standard_error
    assert abs(z) < 3, z
    # and its equivalent intensity (Xi/h) h = Xi is the white-noise problem to second order in h:
    # here (omega h = 0.3) the held process costs 0.7 % less, below 2 standard errors
    np.testing.assert_allclose(design_intensity(osc.Xi / h, "held_step_variance", osc.t, osc.s), osc.Xi,
                               rtol=1e-15)
    assert abs(held / osc.expected_cost - 1) < 0.02


def test_design_intensity_conventions():
    Xi = np.diag([1.0, 2.0])
    t = np.arange(5) * 0.07
    np.testing.assert_array_equal(design_intensity(Xi, "intensity", t, 10), Xi)
    np.testing.assert_allclose(design_intensity(Xi, "held_step_variance", t, 10), Xi * 0.007, rtol=1e-12)
    with pytest.raises(ConfigError, match="equal sampling intervals") as err:
        design_intensity(Xi, "held_step_variance", np.array([0.0, 0.1, 0.3]), 10)
    assert err.value.key == "noise.Xi_convention"
    with pytest.raises(ConfigError, match="expected one of"):
        design_intensity(Xi, "variance", t, 10)
    # the config's choices are this module's
    assert KEYS["noise"]["Xi_convention"].choices == XI_CONVENTIONS
