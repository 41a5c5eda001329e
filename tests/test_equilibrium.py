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


# ----------------------------------------------------------------------------- objective = "hold"
import textwrap  # noqa: E402

import h5py  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from dlqg_cli.cli import app  # noqa: E402

GRAVITY_ARM = """
[model]
kind = "two_link"
gravity = 9.81
m1_lc1 = 3.0

[output]
measured = ["theta1", "theta2"]

[trajectory]
objective = "hold"
x_initial = {x0}
u_max = {umax}
segments = 2000
sample_time = 0.01

[noise]
Sigma0 = [1e-4, 1e-4, 1e-3, 1e-3]
Xi = [0.0, 0.0, 0.1, 0.1]
Theta = [1e-6, 1e-6]

[cost]
Q0 = [10.0, 10.0, 0.1, 0.1]
R0 = [0.01, 0.01]
F0 = [100.0, 100.0, 1.0, 1.0]
"""


def _config(tmp_path, x0="[0.7, -1.1, 0.0, 0.0]", umax="[200.0, 100.0]", extra=""):
    path = tmp_path / "hold.toml"
    path.write_text(textwrap.dedent(GRAVITY_ARM.format(x0=x0, umax=umax)) + extra)
    return str(path)


@pytest.mark.slow
def test_hold_objective_n2000_arm_at_rest_matches_dlqr_and_dare(tmp_path):
    """objective = "hold": no NLP, the analytic holding torque, every interval exact, N = 2000."""
    import control
    import scipy.linalg as sla

    cfg = _config(tmp_path)
    runner = CliRunner()
    for args in (["optimize", cfg, "-o", f"{tmp_path}/t.h5"], ["linearize", cfg, f"{tmp_path}/t.h5", "-o", f"{tmp_path}/l.h5"],
                 ["design", cfg, f"{tmp_path}/l.h5", "-o", f"{tmp_path}/c.h5"]):
        res = runner.invoke(app, args)
        assert res.exit_code == 0, res.output
        assert "warning" not in res.stderr
    P = TwoLinkParams(gravity=9.81, m1_lc1=3.0)
    G2 = P.m2 * P.lc2 * P.gravity * np.cos(0.7 - 1.1)
    G1 = (P.m1_lc1 + P.m2 * P.l1) * P.gravity * np.cos(0.7) + G2
    with h5py.File(f"{tmp_path}/t.h5") as f:
        np.testing.assert_allclose(f["u_nominal"][()], np.broadcast_to([G1, G2], (2000, 2)), rtol=1e-12)
        assert f.attrs["iterations"] <= 3 and f.attrs["objective"] == "hold"
    with h5py.File(f"{tmp_path}/c.h5") as f:
        assert f.attrs["exact_intervals"] == 2000 and f.attrs["integral_error_max"] == 0.0
        S0, L0, Phi, Gamma = f["S"][0], f["L"][0], f["Phi"][0], f["Gamma"][0]
        Qk, Mk, Rk = f["Qk"][0], f["Mk"][0], f["Rk"][0]
    # the linearised arm at rest is LTI: dlqr on its exact interval matrices, written here
    arm = TwoLink(P)
    x, u = np.array([0.7, -1.1, 0.0, 0.0]), np.array([G1, G2])
    A, B = arm.dfdx(x, u, 0.0), arm.dfdu(x, u, 0.0)
    n, m = 4, 2
    F = np.zeros((n + m, n + m))
    F[:n, :n], F[:n, n:] = A, B
    E = sla.expm(F * 0.01)
    assert np.abs(Phi - E[:n, :n]).max() < 1e-12 and np.abs(Gamma - E[:n, n:]).max() < 1e-12
    K, S, _ = control.dlqr(Phi, Gamma, 0.5 * (Qk + Qk.T), 0.5 * (Rk + Rk.T), Mk)
    # 20 s against closed-loop time constants under 1 s: stationary to round-off at k = 0
    assert np.abs(S0 - S).max() < 1e-10 * np.abs(S).max()
    assert np.abs(L0 - K).max() < 1e-10 * np.abs(K).max()


def test_hold_objective_fails_clearly_when_nothing_holds_the_state(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["optimize", _config(tmp_path, x0="[0.7, -1.1, 0.5, 0.0]"), "-o", f"{tmp_path}/t.h5"])
    assert res.exit_code == 1
    assert "trajectory.x_initial: no constant input holds" in res.stderr and "dtheta1/dt" in res.stderr
    res = runner.invoke(app, ["optimize", _config(tmp_path, umax="[10.0, 10.0]"), "-o", f"{tmp_path}/t.h5"])
    assert res.exit_code == 1 and "trajectory.u_max: holding x_initial needs u1" in res.stderr
    assert not (tmp_path / "t.h5").exists()
    res = runner.invoke(app, ["optimize", _config(tmp_path), "--set", "trajectory.sample_time=none",
                              "-o", f"{tmp_path}/t.h5"])
    assert res.exit_code == 2 and "trajectory.sample_time" in res.stderr


def test_quadratic_objective_accepts_segments_and_sample_time(tmp_path):
    path = tmp_path / "q.toml"
    path.write_text(textwrap.dedent("""
        [model]
        kind = "lti"
        A = [[0.0, 1.0], [0.0, 0.0]]
        B = [[0.0], [1.0]]

        [trajectory]
        objective = "quadratic"
        x_initial = [0.0, 0.0]
        x_final = [1.0, 0.0]
        u_max = [2.0]
        segments = 8
        sample_time = 0.25
        Qx = [1.0, 0.1]
        Ru = [0.1]
        Fx = [10.0, 1.0]
        """))
    res = CliRunner().invoke(app, ["optimize", str(path), "-o", f"{tmp_path}/t.h5"])
    assert res.exit_code == 0, res.output
    with h5py.File(f"{tmp_path}/t.h5") as f:
        assert f.attrs["segments"] == 8 and f.attrs["final_time"] == pytest.approx(2.0, rel=1e-15)
        np.testing.assert_allclose(np.diff(f["t_samples"][()]), 0.25, rtol=1e-12)
