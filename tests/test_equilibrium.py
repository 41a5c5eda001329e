"""dlqg_cli.equilibrium: the input holding a plant at rest, against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from dlqg_cli.equilibrium import equilibrium_input
from dlqg_cli.errors import NumericalError
from dlqg_cli.models import LTI, PlantModel, TwoLink
from dlqg_cli.models.two_link import TwoLinkParams


def test_two_link_with_gravity_gets_the_analytic_holding_torque():
    P = TwoLinkParams(gravity=9.81, m1_lc1=3.0)
    arm = TwoLink(P)
    th1, th2 = 0.7, -1.1
    eq = equilibrium_input(arm, [th1, th2, 0.0, 0.0])
    # holding torque = gravity torque G(q) (eq. 33 with zero velocities)
    G2 = P.m2 * P.lc2 * P.gravity * np.cos(th1 + th2)
    G1 = (P.m1_lc1 + P.m2 * P.l1) * P.gravity * np.cos(th1) + G2
    # 1e-12 relative: the model is affine in u, one exact solve plus round-off
    np.testing.assert_allclose(eq.u, [G1, G2], rtol=1e-12)
    assert np.abs(arm.f(eq.x, eq.u, 0.0)).max() <= 1e-12 * abs(G1)


class Pendulum(PlantModel):
    """``m l^2 dw/dt = -m g l sin(theta) - d w + u^3 / 3 + u``: nonlinear in u too."""

    n, m, p = 2, 1, 1
    state_names, input_names, output_names = ("theta", "omega"), ("tau",), ("theta",)
    state_units, input_units, output_units = ("rad", "rad/s"), ("N m",), ("rad",)

    def f(self, x, u, t):
        th, w = x[..., 0], x[..., 1]
        v = u[..., 0]
        return np.stack([w, (-9.81 * np.sin(th) - 0.1 * w + v**3 / 3 + v) / 0.25], axis=-1)

    def g(self, x, t):
        return x[..., :1]


def test_pendulum_nonlinear_in_the_input_converges_to_the_root():
    th = 2.0
    eq = equilibrium_input(Pendulum(), [th, 0.0])
    v = eq.u[0]
    # the cubic v^3/3 + v = g sin(theta) has one real root: check it, not a formula
    assert abs(v**3 / 3 + v - 9.81 * np.sin(th)) <= 1e-12 * 9.81
    assert eq.iterations > 1  # Newton needed more than the first (affine) step


def test_lti_with_b_not_spanning_a_x_fails_naming_the_key_and_state():
    # double integrator moving at x2 = 1: dx1/dt = 1 whatever the input
    plant = LTI([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])
    with pytest.raises(NumericalError, match=r"trajectory\.x_initial: no constant input holds.*dx1/dt = 1"):
        equilibrium_input(plant, [0.0, 1.0])
    # at rest it is held by zero input
    np.testing.assert_array_equal(equilibrium_input(plant, [3.0, 0.0]).u, [0.0])


def test_lti_least_squares_input_when_b_is_tall():
    A = np.array([[-1.0, 0.5, 0.0], [0.0, -2.0, 1.0], [1.0, 0.0, -3.0]])
    B = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    u_true = np.array([0.3, -0.8])
    # choose x so that A x = -B u_true exactly: x = -A^-1 B u_true
    x = -np.linalg.solve(A, B @ u_true)
    np.testing.assert_allclose(equilibrium_input(LTI(A, B), x, key="k").u, u_true, rtol=1e-12, atol=1e-14)
    # a generic x is not an equilibrium of a 3-state, 2-input plant
    with pytest.raises(NumericalError, match=r"^k: "):
        equilibrium_input(LTI(A, B), [1.0, 0.0, 0.0], key="k")
