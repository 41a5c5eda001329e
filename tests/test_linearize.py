"""linearize.substeps and the design's error estimate on the IBM 7535 time-optimal case.

The reference is the same computation on a 4x finer Jacobian grid (its own
error is ~4^4 = 256x smaller): the estimate the design reports (step doubling)
must be within a factor 10 of the true error of every interval, and below 1e-8
at the default settings.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.config import KEYS, load_config
from dlqg_cli.design import INTEGRAL_NAMES, interval_integrals
from dlqg_cli.linearize import linearize
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file

CONFIG = "configs/ibm7535_angles.toml"
DEFAULT_SUBSTEPS = KEYS["linearize"]["substeps"].default


@pytest.fixture(scope="module")
def ibm(tmp_path_factory):
    """The time-optimal IBM trajectory, linearised and designed at the defaults."""
    d = tmp_path_factory.mktemp("ibm")
    cfg = load_config(CONFIG)
    traj, _ = optimize_file(cfg, d / "trajectory.h5")
    lin = linearize_file(cfg, traj, d / "linear.h5")
    ctrl, des = design_file(cfg, lin, d / "controller.h5")
    return {"cfg": cfg, "dir": d, "trajectory": traj, "linear": lin, "controller": ctrl, "design": des}


def _relative_errors(ii, ref):
    """Per interval, max over the integrals of max|error| / max|reference| (as the design defines it)."""
    err = np.zeros(ii.N)
    for name in INTEGRAL_NAMES:
        a, b = getattr(ii, name), getattr(ref, name)
        ax = tuple(range(1, a.ndim))
        d = np.abs(a - b).max(axis=ax) if ax else np.abs(a - b)
        size = np.abs(b).max(axis=ax) if ax else np.abs(b)
        err = np.maximum(err, d / np.where(size > 0, size, 1.0))
    return err


def _integrals(cfg, traj, js):
    with h5py.File(traj) as f:
        t, u, xn, s = f["t_samples"][()], f["u_nominal"][()], f["x_nodes"][()], int(f.attrs["substeps"])
    lin = linearize(cfg.design_model(), t, u, xn, s, js)
    return interval_integrals(t, lin.t_grid, lin.A, lin.B, cfg.cost.Q0, cfg.cost.R0, cfg.noise.Xi, js), lin


def test_error_estimate_within_10x_of_the_true_error_and_below_1e8_at_the_defaults(ibm):
    cfg = ibm["cfg"]
    ii, lin = _integrals(cfg, ibm["trajectory"], DEFAULT_SUBSTEPS)
    ref, _ = _integrals(cfg, ibm["trajectory"], 4 * DEFAULT_SUBSTEPS)
    true = _relative_errors(ii, ref)
    assert not ii.exact.any()  # the arm moves: every interval is time-varying
    # measured est/true in [0.31, 1.54] at 80 substeps (and the same at 10, 20, 40)
    ratio = ii.error / true
    assert np.all((ratio > 0.1) & (ratio < 10.0)), ratio
    assert ii.error.max() < 1e-8  # measured 1.9e-9
    # the artifact says the same, and the predictions it is uncertain about stay within rtol
    with h5py.File(ibm["controller"]) as f:
        assert f.attrs["integral_error_max"] == pytest.approx(ii.error.max(), rel=1e-6)
        np.testing.assert_allclose(f["integral_error"][()], ii.error, rtol=1e-6)
        assert f.attrs["jacobian_substeps"] == DEFAULT_SUBSTEPS and f.attrs["substeps"] == 10
        assert f.attrs["accuracy_warning"] == ""
        assert f.attrs["expected_cost_uncertainty"] < 1e-9  # measured 5e-11 against the 4x grid
    # the finer grid re-integrated each interval: its end state moves by RK4's local error
    with h5py.File(ibm["linear"]) as f:
        assert 0.0 < f.attrs["nominal_change"] < 1e-5
        assert f["A"].shape[1] == 2 * DEFAULT_SUBSTEPS + 1


def test_cost_and_gain_uncertainty_predict_the_true_change(ibm):
    """The design's step-doubling uncertainty of cost and gains, against the 4x finer design."""
    cfg = ibm["cfg"]
    d10 = design_file(load_config(CONFIG, ["linearize.substeps=10"]), linearize_file(
        load_config(CONFIG, ["linearize.substeps=10"]), ibm["trajectory"], ibm["dir"] / "lin10.h5"),
        ibm["dir"] / "ctrl10.h5")[1]
    d40 = design_file(load_config(CONFIG, ["linearize.substeps=40"]), linearize_file(
        load_config(CONFIG, ["linearize.substeps=40"]), ibm["trajectory"], ibm["dir"] / "lin40.h5"),
        ibm["dir"] / "ctrl40.h5")[1]
    true_cost = abs(d10.expected_cost - d40.expected_cost) / d40.expected_cost
    true_L = np.abs(d10.L - d40.L).max() / np.abs(d40.L).max()
    assert 0.1 < d10.uncertainty["expected_cost"] / true_cost < 10.0
    assert 0.1 < d10.uncertainty["L"] / true_L < 10.0
    assert cfg.design.rtol == 1e-6


def test_one_warning_line_when_uncertain_beyond_rtol(ibm, tmp_path):
    runner = CliRunner()
    args = ["design", CONFIG, str(ibm["linear"]), "-o", str(tmp_path / "c.h5"), "--set", "design.rtol=1e-12",
            "--set", "linearize.substeps=80"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    warnings = [line for line in res.stderr.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "design.rtol = 1e-12" in warnings[0] and "linearize.substeps" in warnings[0]
    assert res.stdout.strip() == str(tmp_path / "c.h5")  # stdout carries only the path
    with h5py.File(tmp_path / "c.h5") as f:
        assert "design.rtol = 1e-12" in f.attrs["accuracy_warning"]


def test_same_grid_keeps_the_trajectorys_nodes():
    from dlqg_cli.integrate import integrate_zoh
    from dlqg_cli.models import TwoLink

    model = TwoLink()
    t = np.linspace(0.0, 0.4, 5)
    u = np.array([[20.0, 5.0], [10.0, -5.0], [-10.0, 5.0], [-20.0, -5.0]])
    xn = integrate_zoh(model.f, np.zeros(4), u, t, 6)
    same = linearize(model, t, u, xn, 6)
    explicit = linearize(model, t, u, xn, 6, 6)
    np.testing.assert_array_equal(same.A, explicit.A)
    idx = np.arange(4)[:, None] * 6 + np.arange(7)[None, :]
    np.testing.assert_array_equal(same.x_grid[:, ::2], xn[idx])  # the nodes are the trajectory's
    fine = linearize(model, t, u, xn, 6, 12)
    # every interval starts at the trajectory's sample state; its finer nodes at the shared times agree
    # with the trajectory's to RK4's error (h = 1/60 s, accelerations ~ 50 rad/s^2: measured 3e-6)
    np.testing.assert_array_equal(fine.x_grid[:, 0], xn[:-1:6])
    idx = np.arange(4)[:, None] * 6 + np.arange(7)[None, :]
    gap = np.abs(fine.x_grid[:, ::4] - xn[idx]).max()
    assert 0.0 < gap < 1e-4
    assert 0.0 < fine.nominal_change <= gap
    assert fine.trajectory_substeps == 6 and fine.substeps == 12


def test_one_substep_gives_no_estimate_and_says_so():
    from dlqg_cli.design import design
    from dlqg_cli.integrate import integrate_zoh
    from dlqg_cli.models import TwoLink

    model = TwoLink()
    t = np.linspace(0.0, 0.4, 5)
    u = np.array([[20.0, 5.0], [10.0, -5.0], [-10.0, 5.0], [-20.0, -5.0]])
    xn = integrate_zoh(model.f, np.zeros(4), u, t, 10)
    args = (np.diag([10.0, 1.0, 0.1, 0.1]), 0.1 * np.eye(2), np.eye(4), np.diag([0.0, 0.0, 1.0, 1.0]),
            0.01 * np.eye(4), 1e-4 * np.eye(4), np.zeros(4))
    for js, expect in ((1, "could not be estimated"), (2, "the predicted cost to")):
        lin = linearize(model, t, u, xn, 10, js)
        d = design(t, lin.t_grid, lin.A, lin.B, lin.C, *args[:3], *args[3:], js)
        assert np.isnan(d.integrals.error).all() == (js == 1)
        assert expect in d.accuracy_warning(1e-12)
    assert d.accuracy_warning(1.0) is None


def test_linearize_reports_the_change_in_the_nominal_on_one_stderr_line(ibm, tmp_path):
    res = CliRunner().invoke(app, ["linearize", CONFIG, str(ibm["trajectory"]), "-o", str(tmp_path / "l.h5")])
    assert res.exit_code == 0, res.output
    lines = [line for line in res.stderr.splitlines() if line.startswith("linearize:")]
    assert len(lines) == 1 and f"{DEFAULT_SUBSTEPS} RK4 steps per sample" in lines[0] and "moved" in lines[0]
    assert res.stdout.strip() == str(tmp_path / "l.h5")
