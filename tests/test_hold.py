"""design.hold and simulate --hold-time: the stationary digital LQG that keeps the plant at x_final.

Truth: scipy's solve_discrete_are on Van Loan weights built here from
block exponentials, the time-varying recursions of the design run to
convergence, the closed LQG formula against the Lyapunov route, and a
Monte-Carlo of the held nonlinear arm against the predicted stationary
covariance.
"""

from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.linalg as sl
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.config import load_config
from dlqg_cli.artifacts import read_artifact
from dlqg_cli.design import IntervalIntegrals, digital_regulator, expected_cost_moments, one_step_predictor
from dlqg_cli.errors import NumericalError
from dlqg_cli.export.host import HostController
from dlqg_cli.export import export_controller
from dlqg_cli.export.tables import read_controller
from dlqg_cli.hold import (dare_doubling, extend_integrals, hold_design, hold_from_artifact, hold_samples,
                           stationary_covariance)
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file, simulate_file

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent
IBM = ROOT / "configs" / "ibm7535_angles.toml"
LTI = ROOT / "configs" / "lti_double_integrator.toml"
HOLD_TIME = 6.0  # s: 86 samples, the held loop's transients gone (see below)
SCALE = 1e-4  # noise scale: the arm stays where its linearisation holds (where the Monte-Carlo must match the linear prediction)
SCALED = [f"noise.Sigma0={[SCALE * v for v in (0.01, 0.01, 0.09, 0.09)]}",
          f"noise.Xi={[SCALE * v for v in (0.235, 0.563, 3.20, 34.3)]}",
          f"noise.Theta={[SCALE * v for v in (1e-4, 1e-4)]}"]


def van_loan(A, B, Q0, R0, Xi, T):
    """Phi, Gamma, [[Q, M], [M', R]] and W of a time-invariant interval, written out here independently."""
    n, m = B.shape
    Ab = np.zeros((n + m, n + m))
    Ab[:n, :n], Ab[:n, n:] = A, B
    E = sl.expm(Ab * T)
    Qb = sl.block_diag(Q0, R0)
    E1 = sl.expm(np.block([[-Ab.T, Qb], [np.zeros_like(Ab), Ab]]) * T)
    Om = E1[n + m:, n + m:].T @ E1[: n + m, n + m:]
    E2 = sl.expm(np.block([[-A, Xi], [np.zeros_like(A), A.T]]) * T)
    W = E2[n:, n:].T @ E2[:n, n:]
    return E[:n, :n], E[:n, n:], Om[:n, :n], Om[:n, n:], Om[n:, n:], W


@pytest.fixture(scope="module")
def arm():
    cfg = load_config(IBM)
    T = 0.0701979674205605
    return cfg, hold_design(cfg.design_model(), cfg.trajectory.x_final, T, cfg.cost.Q0, cfg.cost.R0, cfg.noise.Xi,
                            cfg.noise.Theta, 1.4)


def test_the_held_input_holds_the_arm(arm):
    cfg, h = arm
    model = cfg.design_model()
    assert np.array_equal(h.x_eq, [2.5, 0, 0, 0]) and np.max(np.abs(model.f(h.x_eq, h.u_eq, 0.0))) <= 1e-12
    assert np.array_equal(h.y_eq, [2.5, 0.0])


def test_stationary_gains_match_scipy_on_the_van_loan_weights(arm):
    cfg, h = arm
    model = cfg.design_model()
    A, B = model.dfdx(h.x_eq, h.u_eq, 0.0), model.dfdu(h.x_eq, h.u_eq, 0.0)
    Phi, Gamma, Q, M, R, W = van_loan(A, B, cfg.cost.Q0, cfg.cost.R0, cfg.noise.Xi, h.sample_time)
    # the exponentials of two implementations agree to a few ulp of their largest entries
    for mine, ref in ((h.Phi, Phi), (h.Gamma, Gamma), (h.Qk, Q), (h.Mk, M), (h.Rk, R), (h.Wk, W)):
        np.testing.assert_allclose(mine, ref, rtol=1e-12, atol=1e-14 * np.abs(ref).max())
    S = sl.solve_discrete_are(Phi, Gamma, Q, R, s=M)
    L = np.linalg.solve(R + Gamma.T @ S @ Gamma, Gamma.T @ S @ Phi + M.T)
    C = model.dgdx(h.x_eq, 0.0)
    P = sl.solve_discrete_are(Phi.T, C.T, W, cfg.noise.Theta)
    H = Phi @ P @ C.T @ np.linalg.inv(C @ P @ C.T + cfg.noise.Theta)
    # two DARE solvers (Schur vectors vs doubling) on well-conditioned 4x4 problems: 1e-10 relative
    for mine, ref in ((h.S, S), (h.L, L), (h.P, P), (h.H, H)):
        np.testing.assert_allclose(mine, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


def test_stationary_gains_are_the_limit_of_the_designs_recursions(arm):
    _, h = arm
    K = 600  # the slowest closed-loop mode decays by far more than 1e-16 in 600 samples here
    rep = lambda a: np.broadcast_to(a, (K,) + a.shape)  # noqa: E731
    L, S, _ = digital_regulator(rep(h.Phi), rep(h.Gamma), rep(h.Qk), rep(h.Mk), rep(h.Rk), np.zeros((4, 4)))
    np.testing.assert_allclose(L[0], h.L, rtol=1e-9, atol=1e-9 * np.abs(h.L).max())
    np.testing.assert_allclose(S[0], h.S, rtol=1e-9, atol=1e-9 * np.abs(h.S).max())
    H, P = one_step_predictor(rep(h.Phi), rep(h.C), rep(h.Wk), h.Theta, np.eye(4))
    np.testing.assert_allclose(H[-1], h.H, rtol=1e-9, atol=1e-9 * np.abs(h.H).max())
    np.testing.assert_allclose(P[-1], h.P, rtol=1e-9, atol=1e-9 * np.abs(h.P).max())


def test_cost_rate_by_the_lqg_formula_equals_the_lyapunov_route(arm):
    _, h = arm
    Z = stationary_covariance(h.Phi, h.Gamma, h.C, h.L, h.H, h.Wk, h.Theta)
    n = 4
    np.testing.assert_allclose(Z[n:, n:], h.P, rtol=1e-9, atol=1e-12)  # e's covariance is the predictor's P
    Tm = np.block([[np.eye(n), np.zeros((n, n))], [-h.L, h.L]])  # (dx, du) from (dx, e)
    cov = Tm @ Z @ Tm.T
    stage = np.trace(np.block([[h.Qk, h.Mk], [h.Mk.T, h.Rk]]) @ cov) + h.Vk
    assert stage / h.sample_time == pytest.approx(h.cost_rate, rel=1e-9)


def test_doubling_refuses_an_unstabilisable_pair():
    with pytest.raises(NumericalError, match="no stationary solution"):
        dare_doubling(np.diag([2.0, 0.5]), np.diag([0.0, 1.0]), np.eye(2))


def test_hold_samples_round_up():
    assert hold_samples(1.0, 0.1) == 10 and hold_samples(1.05, 0.1) == 11 and hold_samples(0.01, 0.1) == 1


@pytest.fixture(scope="module")
def held(tmp_path_factory):
    d = tmp_path_factory.mktemp("held")
    cfg = load_config(IBM, ["design.hold=true", "simulation.store_runs=4", *SCALED])
    traj, _ = optimize_file(cfg, d / "t.h5")
    lin = linearize_file(cfg, traj, d / "l.h5")
    ctrl, _ = design_file(cfg, lin, d / "c.h5")
    sim, res = simulate_file(cfg, ctrl, d / "s.h5", runs=2048, hold_time=HOLD_TIME)
    return {"dir": d, "controller": ctrl, "simulation": sim, "result": res, "cfg": cfg}


@pytest.mark.slow
def test_a_held_arm_stays_at_the_target_with_the_predicted_covariance(held):
    res = held["result"]
    art = read_artifact(held["controller"], "design")
    h = hold_from_artifact(art)
    N = art["L"].shape[0]
    K = res.t_samples.size - 1
    J = K - N
    assert J == math.ceil(HOLD_TIME / h.sample_time)
    # the linear prediction of the whole held loop (moment propagation, docs/mathematics.md 5.5) settles to the
    # stationary covariance: the slowest mode of the held loop is 0.954 per sample, 0.954^(2*85) = 3e-4
    ii = extend_integrals(IntervalIntegrals(**{k: art[k] for k in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk")}),
                          h, J)
    cat = lambda a, b: np.concatenate([a, np.broadcast_to(b, (J,) + b.shape)])  # noqa: E731
    cfg = held["cfg"]
    mo = expected_cost_moments(ii, cat(art["L"], h.L), cat(art["H"], h.H), cat(art["C"], h.C), cfg.noise.Theta,
                               cfg.noise.Sigma0, art["dxhat0"], cfg.cost.F0)
    var_pred = np.diag(h.dx_covariance)
    np.testing.assert_allclose(np.diag(mo.dx_cov[K]) / var_pred, 1.0, atol=1e-3)
    late = slice(K - 20, K + 1)  # the last 1.4 s of 6 s of hold
    # a variance from R Gaussian runs has relative standard error sqrt(2/R) (3.1 % at R = 2048);
    # averaging 21 correlated samples only lowers it; 4 of those leave room for the arm's small
    # nonlinearity at this noise (the noise increments are exact in covariance on the held, time-invariant loop)
    se = math.sqrt(2 / res.runs)
    cov = res.dx_covariance[late].mean(axis=0)
    pred = mo.dx_cov[late].mean(axis=0)
    np.testing.assert_allclose(np.diag(cov) / np.diag(pred), 1.0, atol=4 * se)
    # bounded: no growth over the hold, the covariance stays at the stationary one
    np.testing.assert_allclose(np.diag(res.dx_covariance[K - 40 : K - 20].mean(axis=0)) / var_pred, 1.0,
                               atol=4 * se)
    # at the target: the mean deviation within 4 standard errors of zero
    mean = res.dx_mean[late].mean(axis=0)
    assert np.all(np.abs(mean) <= 4 * np.sqrt(var_pred / res.runs))


@pytest.mark.slow
def test_held_simulation_cost_matches_its_prediction(held):
    with h5py.File(held["simulation"]) as f:
        mean, se, pred = (float(f.attrs[k]) for k in ("mean_cost", "cost_standard_error", "predicted_cost"))
    # the prediction covers the held phase: 3 standard errors (the linear regime at this noise)
    assert abs(mean - pred) <= 3 * se + 2e-3 * pred, (mean, se, pred)


@pytest.mark.slow
def test_the_exported_c_continues_with_the_hold_law(held, tmp_path):
    t = read_controller(held["controller"])
    assert t.hold is not None
    export_controller(held["controller"], "c", tmp_path, name="held")
    c = HostController(tmp_path, "held", "double", 4, 2, 2)
    assert "#define HELD_HAS_HOLD 1" in (tmp_path / "held.h").read_text()
    with h5py.File(held["simulation"]) as f:
        y, u = f["stored/y"][()], f["stored/u"][()]
    assert y.shape[1] > t.N
    u_c, _ = c.replay(y)
    # 1e-12 relative, as for the time-varying part (test_export.py)
    assert np.max(np.abs(u_c - u)) <= 1e-12 * np.max(np.abs(u))
    mat = export_controller(held["controller"], "mat", tmp_path).paths[0]
    m = sl_loadmat(mat)
    assert np.array_equal(m["hold_L"], t.hold.L) and np.array_equal(m["hold_u_eq"][:, 0], t.hold.u_eq)


def sl_loadmat(path):
    import scipy.io

    return scipy.io.loadmat(path)


def test_hold_without_an_equilibrium_names_the_key(tmp_path):
    cfg_path = tmp_path / "moving.toml"
    cfg_path.write_text(LTI.read_text().replace("x_final = [1.0, 0.0]", "x_final = [1.0, 0.5]"))
    for args in (["optimize", str(cfg_path), "-o", str(tmp_path / "t.h5")],
                 ["linearize", str(cfg_path), str(tmp_path / "t.h5"), "-o", str(tmp_path / "l.h5")]):
        assert runner.invoke(app, args).exit_code == 0
    r = runner.invoke(app, ["design", str(cfg_path), str(tmp_path / "l.h5"), "-o", str(tmp_path / "c.h5"),
                            "--set", "design.hold=true"])
    assert r.exit_code == 2, r.output
    line = r.stderr.strip()
    assert "\n" not in line and "design.hold" in line and "equilibrium" in line, line
    assert not (tmp_path / "c.h5").exists()
    # without the key the same design works, and --hold-time then says what is missing
    r = runner.invoke(app, ["design", str(cfg_path), str(tmp_path / "l.h5"), "-o", str(tmp_path / "c.h5")])
    assert r.exit_code == 0
    r = runner.invoke(app, ["simulate", str(cfg_path), str(tmp_path / "c.h5"), "-o", str(tmp_path / "s.h5"),
                            "--hold-time", "1", "--runs", "8"])
    assert r.exit_code == 2 and "--hold-time" in r.stderr and "design.hold = true" in r.stderr
    assert not (tmp_path / "s.h5").exists()


@pytest.mark.slow
def test_bad_hold_time(held, tmp_path):
    for bad in ("-1", "0", "nan"):
        r = runner.invoke(app, ["simulate", str(IBM), str(held["controller"]), "-o", str(tmp_path / "s.h5"),
                                "--hold-time", bad, "--runs", "8", *sum((["--set", o] for o in
                                                                         ["design.hold=true", *SCALED]), [])])
        assert r.exit_code == 2 and "--hold-time" in r.stderr, r.output
        assert not (tmp_path / "s.h5").exists()


@pytest.mark.slow
def test_the_float_export_of_a_held_controller_is_its_emulation(held, tmp_path):
    from dlqg_cli.export.reference import run_controller

    res = export_controller(held["controller"], "c", tmp_path, name="heldf", precision="float")
    # the nominal case runs N samples of the hold law after t_N too
    t = read_controller(held["controller"])
    assert res.float_deviation["samples"] == 64 * 2 * t.N and 0 < res.float_deviation["max_rel"] < 1e-5
    c = HostController(tmp_path, "heldf", "float", 4, 2, 2)
    with h5py.File(held["simulation"]) as f:
        y = f["stored/y"][()]
    u_c, x_c = c.replay(y)
    u32, x32 = run_controller(t, y, np.float32)
    assert np.array_equal(u_c, u32.astype(float)) and np.array_equal(x_c, x32.astype(float))


@pytest.mark.slow
def test_hold_with_saturation_in_the_c(tmp_path):
    # the double integrator: x_final = (1, 0) is held by u_eq = 0; the limit clips the corrections
    cfg = load_config(LTI, ["design.hold=true", "simulation.u_limit=[1.02]", "simulation.store_runs=16"])
    traj, _ = optimize_file(cfg, tmp_path / "t.h5")
    lin = linearize_file(cfg, traj, tmp_path / "l.h5")
    ctrl, _ = design_file(cfg, lin, tmp_path / "c.h5")
    sim, res = simulate_file(cfg, ctrl, tmp_path / "s.h5", runs=64, hold_time=1.0)
    t = read_controller(ctrl)
    assert t.saturated and t.hold is not None and np.array_equal(t.hold.u_eq, [0.0])
    export_controller(ctrl, "c", tmp_path / "c", name="dbl")
    assert "dbl_hold_Gamma" in (tmp_path / "c" / "dbl.c").read_text()
    c = HostController(tmp_path / "c", "dbl", "double", 2, 1, 1)
    u, xhat = c.replay(res.y)
    assert res.y.shape[1] == t.N + 5  # 1 s of hold at T = 0.2 s
    assert np.max(np.abs(u - res.u)) <= 1e-12 * np.max(np.abs(res.u))  # as in test_export.py
    np.testing.assert_allclose(xhat + np.concatenate([t.x_nominal, np.tile(t.hold.x_eq, (5, 1))])[None], res.xhat,
                               rtol=0, atol=1e-12 * np.abs(res.xhat).max())


@pytest.mark.slow
def test_every_hold_dataset_says_what_it_is(held):
    with h5py.File(held["controller"]) as f:
        names = [f"hold/{k}" for k in f["hold"]]
        assert len(names) == 21
        for name in names:
            assert f[name].attrs["description"], name
