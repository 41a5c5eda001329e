"""Monte-Carlo of the computation delay and the current estimator (docs/mathematics.md 5.8).

Independent truth: the design's predicted cost (moment propagation on exact Van Loan
integrals, tested against its own references in test_design_timing.py) against the mean
cost of the simulated plant, which integrates the continuous dynamics by RK4 and switches
the input at t_k + tau; a noise-free run must follow the linearized nominal exactly; the
two engines must agree run by run.
"""

from __future__ import annotations

import numpy as np
import pytest

from dlqg_cli.design import design
from dlqg_cli.integrate import integrate_zoh
from dlqg_cli.linearize import linearize
from dlqg_cli.models import TwoLink
from dlqg_cli.simulate import Compensator, Uncertainty, simulate


def _two_link_case(estimator: str, tau: float):
    """A short bang-bang move of the arm (8 samples of 50 ms), designed for the timing given."""
    model = TwoLink()
    t = np.linspace(0.0, 0.4, 9)
    u = np.array([[20.0, 5.0], [20.0, 5.0], [10.0, -5.0], [0.0, -5.0], [-10.0, 5.0], [-20.0, 5.0],
                  [-20.0, -5.0], [-10.0, 0.0]])
    s = 4
    xn = integrate_zoh(model.f, np.zeros(4), u, t, s)
    lin = linearize(model, t, u, xn, s, s, delay=tau)
    x_nodes = xn if lin.x_nodes is None else lin.x_nodes
    Q0, R0, F0 = np.diag([10.0, 1.0, 0.1, 0.1]), np.diag([0.1, 0.1]), np.diag([100.0, 10.0, 1.0, 1.0])
    Xi, Theta, Sigma0 = np.diag([0.0, 0.0, 1e-2, 1e-2]), np.diag([1e-4] * 4), np.diag([1e-4] * 4)
    d = design(t, lin.t_grid, lin.A, lin.B, lin.C, Q0, R0, F0, Xi, Sigma0, Theta, np.zeros(4), s,
               estimator=estimator, delay=tau)
    extra = {} if d.timing is None else {"estimator": estimator, "delay": tau, "Lu": d.Lu, "Gamma1": d.timing.Gamma1,
                                         "Gamma2": d.timing.Gamma2, "K": d.K}
    comp = Compensator(t_samples=t, substeps=s, u_nominal=u, x_nominal=x_nodes, y_nominal=lin.y_nominal,
                       Phi=d.Phi, Gamma=d.Gamma, C=lin.C, L=d.L, H=d.H, dxhat0=np.zeros(4), **extra)
    return model, comp, Uncertainty(np.zeros(4), Sigma0, Xi, Theta), (Q0, R0, F0)


@pytest.mark.parametrize("estimator, tau, q, held", [("current", 0.0, 1, False), ("predictor", 0.02, 1, False),
                                                     ("current", 0.0137, 1, False), ("current", 0.0137, 3, False),
                                                     ("predictor", 0.0137, 2, True)])
def test_the_engines_agree_run_by_run(estimator, tau, q, held):
    model, comp, unc, W = _two_link_case(estimator, tau)
    if held:  # a draw held over each design step, the same on both parts of the split step
        unc = Uncertainty(unc.x0_mean, unc.Sigma0, 0.1 * unc.Xi, unc.Theta, "held_step_variance")
    kw = {"runs": 130, "seed": 4, "store_runs": 70, "u_limit": [25.0, 9.0], "noise_substeps": q}
    a = simulate(model, comp, unc, *W, engine="numpy", **kw)
    b = simulate(model, comp, unc, *W, engine="compiled", **kw)
    assert (a.engine, b.engine) == ("numpy", "compiled")
    # same random numbers, same arithmetic per run, sums in another order (as for the predictor)
    np.testing.assert_allclose(b.cost, a.cost, rtol=1e-10)
    for name in ("x", "u", "y", "xhat", "dx_mean", "dx_second_moment"):
        ref = getattr(a, name)
        np.testing.assert_allclose(getattr(b, name), ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max(), err_msg=name)


@pytest.mark.parametrize("engine", ["numpy", "compiled"])
def test_without_noise_the_plant_follows_the_delayed_nominal_exactly(engine):
    model, comp, unc, W = _two_link_case("current", 0.0137)
    quiet = Uncertainty(np.zeros(4), np.zeros((4, 4)), np.zeros((4, 4)), np.zeros((4, 4)))
    res = simulate(model, comp, quiet, *W, runs=1, seed=0, store_runs=1, engine=engine)
    # the same RK4 steps, split at the same t_k + tau, as the nominal's integration: no deviation at all
    np.testing.assert_array_equal(res.x[0], comp.x_nominal)
    np.testing.assert_array_equal(res.u[0], comp.u_nominal)
    assert res.cost[0] == 0.0


def _pipeline(tmp_path, path, sets):
    from dlqg_cli.config import load_config
    from dlqg_cli.pipeline import design_file, linearize_file, optimize_file

    cfg = load_config(path, sets)
    traj = optimize_file(cfg, tmp_path / "t.h5")[0]
    lin = linearize_file(cfg, traj, tmp_path / "l.h5")
    return cfg, design_file(cfg, lin, tmp_path / "d.h5")[0]


@pytest.mark.slow
@pytest.mark.parametrize("stem, tau", [("lti_oscillator", 0.1), ("lti_double_integrator", 0.05)])
@pytest.mark.parametrize("estimator", ["predictor", "current"])
def test_monte_carlo_mean_is_the_predicted_cost(tmp_path, config_path, stem, tau, estimator):
    """LTI plants (exact integrals): 20 000 runs, two seeds, |z| <= 3.

    The oscillator is at rest (the deviation is all noise); the double integrator moves
    bang-bang, so the delayed nominal differs from the planned one.
    """
    from dlqg_cli.pipeline import simulate_file

    sets = [f"design.delay={tau}", f"design.estimator={estimator}", "simulation.runs=20000"]
    cfg, ctrl = _pipeline(tmp_path, config_path(stem), sets)
    for seed in (1, 2):
        _, res = simulate_file(cfg, ctrl, tmp_path / f"s{seed}.h5", seed=seed)
        import h5py

        with h5py.File(tmp_path / f"s{seed}.h5") as f:
            z = f.attrs["z_score"]
            assert f.attrs["estimator"] == estimator and f.attrs["delay"] == tau
        # unbiased up to the RK4/trapezoid error of the simulated cost (well below a standard error here)
        assert abs(z) <= 3.0, (stem, tau, estimator, seed, z)


# --------------------------------------------------------------------------- the export
@pytest.mark.slow
@pytest.mark.parametrize("estimator, extra", [("current", []), ("predictor", ["simulation.u_limit=[30, 10]"])])
def test_exported_c_replays_dlqg_simulate(tmp_path, config_path, estimator, extra):
    """The timed C, compiled with cc, in the loop of the arm: dlqg simulate's inputs to 1e-12.

    The IBM arm at 70 ms with tau = 20 ms (inside an RK4 step); the second case clips the inputs,
    so the applied du must reach the update and the next interval's first part.
    """
    from test_export_closed_loop import timed_c_in_the_loop

    from dlqg_cli.export import export_controller
    from dlqg_cli.export.host import HostController
    from dlqg_cli.export.reference import run_controller

    sets = ["design.delay=0.02", f"design.estimator={estimator}", *extra]
    cfg, ctrl = _pipeline(tmp_path, config_path("ibm7535_angles"), sets)
    ref, t, _, u_c = timed_c_in_the_loop(cfg, ctrl, tmp_path, "late")
    assert t.estimator == estimator and t.delay == 0.02
    header = (tmp_path / "c" / "late.h").read_text()
    assert "write u_k at t_k + LATE_DELAY" in header and "#define LATE_DELAY 0.02" in header
    # the numpy reference of the C's arithmetic
    u_py, _ = run_controller(t, ref.y)
    np.testing.assert_array_equal(u_py, u_c)  # IEEE double, no contraction: the same bits
    res_f = export_controller(ctrl, "c", tmp_path / "f", name="late", precision="float")
    host_f = HostController(tmp_path / "f", "late", "float", t.n, t.m, t.p, timed=True)
    u_f, _ = host_f.replay(ref.y)
    np.testing.assert_array_equal(u_f, run_controller(t, ref.y, np.float32)[0].astype(float))  # IEEE single
    assert 0 < res_f.float_deviation["max_rel"] < 1e-5  # float's 6e-8 unit round-off, grown over 20 samples


@pytest.mark.slow  # compiles C
def test_timed_export_formats_state_the_law_and_refuse_calls_out_of_turn(tmp_path):
    """On the oscillator (LTI, fast): .mat and JSON carry the timed tables; the C keeps the call order."""
    import json

    from scipy.io import loadmat

    from dlqg_cli.export import export_controller
    from dlqg_cli.export.host import HostController
    from dlqg_cli.export.tables import read_controller

    from test_timing_pipeline import OSC

    from dlqg_cli.config import parse_config_text
    from dlqg_cli.pipeline import design_file, linearize_file, optimize_file

    cfg = parse_config_text(OSC + '[design]\nestimator = "current"\ndelay = 0.1\n')
    traj = optimize_file(cfg, tmp_path / "t.h5")[0]
    ctrl = design_file(cfg, linearize_file(cfg, traj, tmp_path / "l.h5"), tmp_path / "d.h5")[0]
    t = read_controller(ctrl)
    doc = json.loads(export_controller(ctrl, "json", tmp_path / "j").paths[0].read_text())
    assert doc["estimator"] == "current" and doc["delay"] == 0.1
    np.testing.assert_array_equal(doc["Lu"], t.Lu)
    np.testing.assert_array_equal(doc["K"], t.K)
    assert "t_k + delay" in doc["readme"] and "K[k]" in doc["readme"]
    mat = loadmat(export_controller(ctrl, "mat", tmp_path / "m").paths[0])
    np.testing.assert_array_equal(mat["Gamma1"], np.moveaxis(t.Gamma1, 0, -1))  # time last
    assert "K(:,:,k)" in str(mat["readme"][0])
    export_controller(ctrl, "c", tmp_path / "c", name="osc")
    host = HostController(tmp_path / "c", "osc", "double", t.n, t.m, t.p, timed=True)
    s = host.state()
    assert host.update(s) == -5  # ERR_ORDER: update before input changes nothing
    rc, u = host.input(s, [0.01])
    assert rc == 0 and host.input(s, [0.01])[0] == -5 and s.k == 0
    assert host.input(host.state(), [float("nan")])[0] == -4  # ERR_MEASUREMENT
    assert host.update(s) == 0 and s.k == 1


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ["predictor", "current"])
def test_the_arm_at_a_ten_thousandth_of_the_noise_meets_the_prediction(tmp_path, config_path, estimator):
    """`dlqg run` of the IBM arm with tau = 20 ms, the noise scaled by 1e-4 (where its linearization holds).

    At the paper's noise the arm costs more than the linear prediction (its nonlinearity, with or
    without delay); scaled down, the Monte-Carlo mean must meet it: |z| <= 3 at 2000 runs (the RK4
    scheme's bias, 8e-6 relative, is far below a standard error). The report of the delayed nominal
    (which is not the planned trajectory) must accept the trajectory it was planned from.
    """
    import h5py
    from typer.testing import CliRunner

    from dlqg_cli.cli import app

    sets = ["design.delay=0.02", f"design.estimator={estimator}", "noise.Sigma0=[1e-6,1e-6,9e-6,9e-6]",
            "noise.Xi=[2.35e-5,5.63e-5,3.2e-4,3.43e-3]", "noise.Theta=[1e-8,1e-8]"]
    args = ["run", str(config_path("ibm7535_angles")), "-o", str(tmp_path / "out"), "--runs", "2000"]
    result = CliRunner().invoke(app, args + [a for s in sets for a in ("--set", s)])
    assert result.exit_code == 0, result.output
    with h5py.File(tmp_path / "out" / "simulation.h5") as f:
        assert abs(f.attrs["z_score"]) <= 3.0, f.attrs["z_score"]
    assert "input written 20 ms after each sample" in (tmp_path / "out" / "summary.md").read_text()
