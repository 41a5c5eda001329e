"""objective = "hold" with design.hold = true: the stationary digital LQG of a plant at rest.

For an LTI plant held at x_initial this is what MATLAB's ``lqrd`` and
``kalmd`` compute: the discrete regulator on the sampled-data (Van Loan)
weights of the continuous cost, and the stationary one-step-ahead Kalman
predictor on the discrete process noise. Truth: python-control's ``dlqr``
and ``dlqe`` on Van Loan weights built here from scipy's ``expm``. And the
combinations that cannot work are refused with the config, before any stage.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sl
from typer.testing import CliRunner

from dlqg_cli.artifacts import read_artifact
from dlqg_cli.cli import app
from dlqg_cli.config import load_config
from dlqg_cli.hold import hold_from_artifact
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file

runner = CliRunner()

A = [[0.0, 1.0, 0.0], [-2.0, -0.3, 1.0], [0.0, 0.0, -1.0]]
B = [[0.0], [0.0], [1.0]]
T = 0.1
PLANT = f"""
[model]
kind = "lti"
A = {A}
B = {B}

[output]
measured = ["x1"]

[trajectory]
objective = "hold"
x_initial = [0.0, 0.0, 0.0]
u_max = [1.0]
segments = 20
sample_time = {T}

[noise]
Sigma0 = [1e-4, 1e-4, 1e-4]
Xi = [0.0, 1e-2, 1e-3]
Theta = [1e-4]

[cost]
Q0 = [[2.0, 0.3, 0.0], [0.3, 1.0, 0.0], [0.0, 0.0, 0.5]]
R0 = [0.1]
F0 = [1.0, 1.0, 1.0]

[design]
hold = true
"""


def van_loan(A, B, Q0, R0, Xi, T):
    """Phi, Gamma, [[Q, M], [M', R]] and W of one interval, written out here independently."""
    n, m = B.shape
    Ab = np.zeros((n + m, n + m))
    Ab[:n, :n], Ab[:n, n:] = A, B
    E = sl.expm(Ab * T)
    E1 = sl.expm(np.block([[-Ab.T, sl.block_diag(Q0, R0)], [np.zeros_like(Ab), Ab]]) * T)
    Om = E1[n + m:, n + m:].T @ E1[: n + m, n + m:]
    E2 = sl.expm(np.block([[-A, Xi], [np.zeros_like(A), A.T]]) * T)
    W = E2[n:, n:].T @ E2[:n, n:]
    return E[:n, :n], E[:n, n:], Om[:n, :n], Om[:n, n:], Om[n:, n:], 0.5 * (W + W.T)


@pytest.fixture(scope="module")
def at_rest(tmp_path_factory):
    d = tmp_path_factory.mktemp("at_rest")
    (d / "plant.toml").write_text(PLANT)
    cfg = load_config(d / "plant.toml")
    traj, _ = optimize_file(cfg, d / "t.h5")
    lin = linearize_file(cfg, traj, d / "l.h5")
    ctrl, _ = design_file(cfg, lin, d / "c.h5")
    return cfg, hold_from_artifact(read_artifact(ctrl, "design"))


@pytest.mark.slow  # the pipeline end to end
def test_the_hold_of_a_plant_at_rest_is_lqrd_and_kalmd(at_rest):
    import control  # here, not at the top: importing it costs each test process seconds
    cfg, h = at_rest
    assert np.array_equal(h.x_eq, [0.0, 0.0, 0.0]) and np.array_equal(h.u_eq, [0.0])
    assert np.array_equal(h.estimate_shift, np.zeros(3))  # the nominal rests at the target
    Phi, Gamma, Q, M, R, W = van_loan(np.array(A), np.array(B), cfg.cost.Q0, cfg.cost.R0, cfg.noise.Xi, T)
    K, S, _ = control.dlqr(Phi, Gamma, Q, R, M)
    C = np.array([[1.0, 0.0, 0.0]])
    Hk, P, _ = control.dlqe(Phi, np.eye(3), C, W, cfg.noise.Theta)
    # dlqe's gain is the one-step-ahead predictor's (x_e[n+1] = A x_e[n] + B u[n] + L (y[n] - C x_e[n]))
    # two Riccati solvers (doubling against python-control's Schur route) and two sets of exponentials
    # on a well-conditioned 3-state problem: 5e-11 relative to each matrix's largest entry
    for mine, ref in ((h.L, K), (h.S, S), (h.H, Hk), (h.P, P), (h.Phi, Phi), (h.Gamma, Gamma), (h.Qk, Q),
                      (h.Mk, M), (h.Rk, R), (h.Wk, W)):
        np.testing.assert_allclose(mine, ref, rtol=0, atol=5e-11 * np.abs(ref).max())


@pytest.mark.parametrize("edit, key, what", [
    # a quadratic objective without a target has nothing to hold
    ({"objective": '"quadratic"', "final_time": "2.0", "sample_time": None, "Fx": "[1.0, 1.0, 1.0]"},
     "design.hold", "x_final"),
    # a target that is not at rest (x2 = 1 moves x1)
    ({"objective": '"time"', "sample_time": None, "x_final": "[1.0, 1.0, 0.0]"}, "design.hold", "equilibrium"),
])
def test_a_hold_that_cannot_work_is_refused_before_any_stage(tmp_path, edit, key, what):
    lines = []
    for line in PLANT.splitlines():
        name = line.split("=")[0].strip()
        if name in edit:
            if edit[name] is not None:
                lines.append(f"{name} = {edit[name]}")
            continue
        lines.append(line)
        if line == "[trajectory]":
            lines += [f"{k} = {v}" for k, v in edit.items() if v is not None and k not in PLANT]
    (tmp_path / "c.toml").write_text("\n".join(lines) + "\n")
    r = runner.invoke(app, ["optimize", str(tmp_path / "c.toml"), "-o", str(tmp_path / "t.h5")])
    assert r.exit_code == 2, r.output
    line = r.stderr.strip()
    assert "\n" not in line and key in line and what in line, line
    assert not (tmp_path / "t.h5").exists()
