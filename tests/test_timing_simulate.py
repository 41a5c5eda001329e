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


@pytest.mark.parametrize("estimator, tau", [("current", 0.0), ("predictor", 0.02), ("current", 0.0137)])
def test_the_engines_agree_run_by_run(estimator, tau):
    model, comp, unc, W = _two_link_case(estimator, tau)
    kw = {"runs": 130, "seed": 4, "store_runs": 70, "u_limit": [25.0, 9.0]}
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
