"""The computation delay and the current estimator through config, linearize and design.

Independent truth: the exponential of the LTI plant for the nominal under the delayed
input, the model's own Jacobians for the switching grid's rows, and the design core's
``design()`` called directly (the product must only thread the keys through).
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import scipy.linalg as sla

from dlqg_cli.config import parse_config_text
from dlqg_cli.errors import ArtifactError, ConfigError
from dlqg_cli.integrate import integrate_delayed, integrate_zoh, switch_step
from dlqg_cli.linearize import linearize
from dlqg_cli.models import TwoLink

OSC = """
[model]
kind = "lti"
A = [[0.0, 1.0], [-4.0, -0.4]]
B = [[0.0], [1.0]]
[output]
measured = ["x1"]
[trajectory]
objective = "hold"
x_initial = [0.0, 0.0]
u_max = [1.0]
segments = 8
sample_time = 0.25
substeps = 4
[noise]
Sigma0 = [1e-2, 1e-2]
Xi = [0.0, 1e-2]
Theta = [1e-4]
[cost]
Q0 = [1.0, 0.1]
R0 = [0.1]
F0 = [1.0, 0.1]
[linearize]
substeps = 4
"""


def _cfg(text: str = OSC, **design):
    import json

    extra = "".join(f"{k} = {json.dumps(v)}\n" for k, v in design.items())
    return parse_config_text(text + ("[design]\n" + extra if design else ""))


# --------------------------------------------------------------------------- config
@pytest.mark.parametrize("design, key, words", [
    ({"delay": -0.01}, "design.delay", "0 <= delay"),
    ({"delay": 0.25}, "design.delay", "not below the sample time 0.25 s"),
    ({"delay": 0.3}, "design.delay", "not below the sample time"),
    ({"delay": 0.05, "method": "emulated"}, "design.method", "'emulated' has no form"),
    ({"estimator": "filter"}, "design.estimator", "'predictor', 'current'"),
    ({"delay": 0.05, "hold": True}, "design.hold", "predictor without delay"),
])
def test_bad_timing_is_one_line_naming_the_key(design, key, words):
    with pytest.raises(ConfigError) as exc:
        _cfg(**design)
    text = str(exc.value)
    assert key in text and words in text and "\n" not in text


def test_timing_keys_default_to_the_paper():
    d = _cfg().design
    assert (d.estimator, d.delay) == ("predictor", 0.0)
    d = _cfg(estimator="current", delay=0.1).design
    assert (d.estimator, d.delay) == ("current", 0.1)
    assert _cfg(estimator="current", method="emulated").design.method == "emulated"  # no delay: it has a form


# --------------------------------------------------------------------------- the delayed nominal
def test_switch_step_puts_the_switch_on_a_node_or_inside_one_step():
    assert switch_step(0.25, 4, 0.0) == (0, 0.0)
    assert switch_step(0.25, 4, 0.125) == (2, 0.0)
    j, a = switch_step(0.25, 4, 0.1)
    assert j == 1 and a == pytest.approx(0.0375, abs=1e-15)
    assert switch_step(0.25, 4, 0.0625 * (1 - 1e-12)) == (1, 0.0)  # within round-off of a node: the node


def test_integrate_delayed_at_zero_delay_is_integrate_zoh_bit_for_bit():
    model = TwoLink()
    t = np.linspace(0.0, 0.4, 5)
    u = np.array([[20.0, 5.0], [10.0, -5.0], [-10.0, 5.0], [-20.0, -5.0]])
    np.testing.assert_array_equal(integrate_delayed(model.f, np.zeros(4), u, t, 6, 0.0),
                                  integrate_zoh(model.f, np.zeros(4), u, t, 6))


@pytest.mark.parametrize("tau", [0.03, 0.05])  # inside a step, and on a node (h = 0.025 s)
def test_delayed_nominal_of_an_lti_plant_against_its_exponential(tau):
    A, B = np.array([[0.0, 1.0], [-4.0, -0.4]]), np.array([[0.0], [1.0]])
    f = lambda x, u, t: x @ A.T + u @ B.T  # noqa: E731
    t = np.linspace(0.0, 0.8, 9)
    u = np.array([[1.0], [-0.5], [0.2], [0.7], [-1.0], [0.0], [0.3], [-0.2]])
    xs = integrate_delayed(f, np.array([0.1, 0.0]), u, t, 40, tau)

    def flow(x, v, h):  # the exact response to v held for h
        E = sla.expm(np.block([[A, B], [np.zeros((1, 3))]]) * h)
        return E[:2, :2] @ x + E[:2, 2:] @ v

    x = np.array([0.1, 0.0])
    for k in range(8):
        x = flow(x, u[max(k - 1, 0)], tau)
        x = flow(x, u[k], t[k + 1] - t[k] - tau)
        # RK4 at h = 0.02 s on |lambda| = 2: local error ~ (h lambda)^5 / 120 = 1e-10 per step
        np.testing.assert_allclose(xs[(k + 1) * 40], x, atol=1e-8)


def test_linearize_with_delay_gives_the_switching_grid_with_each_parts_input():
    from dlqg_cli.design import switching_grid

    model = TwoLink()
    t = np.linspace(0.0, 0.4, 5)
    u = np.array([[20.0, 5.0], [10.0, -5.0], [-10.0, 5.0], [-20.0, -5.0]])
    xn = integrate_zoh(model.f, np.zeros(4), u, t, 6)
    tau = 0.037
    lin = linearize(model, t, u, xn, 6, 6, delay=tau)
    np.testing.assert_allclose(lin.t_grid, switching_grid(t, tau, 6), rtol=0, atol=1e-15)
    u_old = np.concatenate([u[:1], u[:-1]])
    for row in (0, 3, 6, 7):
        uk = (u_old if row % 2 == 0 else u)[row // 2]
        ug = np.broadcast_to(uk, (13, 2))
        np.testing.assert_array_equal(lin.A[row], model.dfdx(lin.x_grid[row], ug, lin.t_grid[row]))
        np.testing.assert_array_equal(lin.B[row], model.dfdu(lin.x_grid[row], ug, lin.t_grid[row]))
    # the nominal is the response to the delayed input, at the trajectory's nodes ...
    np.testing.assert_array_equal(lin.x_nodes, integrate_delayed(model.f, np.zeros(4), u, t, 6, tau))
    assert np.abs(lin.x_nodes - xn).max() > 1e-3  # (which the delay moves)
    # ... and the Jacobian grid's parts join up: each part starts where the one before ended
    np.testing.assert_allclose(lin.x_grid[1::2, 0], lin.x_grid[0::2, -1], rtol=0, atol=0)
    # both integrations are RK4 of the same schedule (steps 1/60 and tau/6 s): they agree to ~1e-5
    assert lin.nominal_change < 1e-3


# --------------------------------------------------------------------------- the stages
def _stages(tmp_path, cfg, tag=""):
    from dlqg_cli.pipeline import design_file, linearize_file, optimize_file

    traj = optimize_file(cfg, tmp_path / f"t{tag}.h5")[0]
    lin = linearize_file(cfg, traj, tmp_path / f"l{tag}.h5")
    return lin, design_file(cfg, lin, tmp_path / f"d{tag}.h5")


def test_default_timing_writes_what_the_design_core_gives_without_the_keys(tmp_path):
    from dlqg_cli.artifacts import read_artifact
    from dlqg_cli.design import design

    cfg = _cfg()
    lin_path, (path, d) = _stages(tmp_path, cfg)
    lin = read_artifact(lin_path, "linearize", ())
    ref = design(lin["t_samples"], lin["t_grid"], lin["A"], lin["B"], lin["C"], cfg.cost.Q0, cfg.cost.R0,
                 cfg.cost.F0, cfg.noise.Xi, cfg.noise.Sigma0, cfg.noise.Theta,
                 cfg.noise.x0_mean - lin["x_nominal"][0], 4)
    with h5py.File(path) as f:
        assert "delay" not in f.attrs and "estimator" not in f.attrs and "Lu" not in f and "K" not in f
        for name in ("Phi", "Gamma", "L", "H", "P", "S"):
            np.testing.assert_array_equal(f[name][()], getattr(ref, name))
        assert f.attrs["expected_cost"] == ref.expected_cost
    with h5py.File(lin_path) as f:
        assert "delay" not in f.attrs and f["t_grid"].shape == (8, 9)


@pytest.mark.parametrize("estimator", ["predictor", "current"])
def test_delay_and_estimator_reach_the_design_and_its_artifact(tmp_path, estimator):
    from dlqg_cli.artifacts import read_artifact
    from dlqg_cli.design import design

    cfg = _cfg(estimator=estimator, delay=0.1)
    lin_path, (path, d) = _stages(tmp_path, cfg)
    lin = read_artifact(lin_path, "linearize", ())
    assert lin["t_grid"].shape == (16, 9) and lin.attrs["delay"] == 0.1
    # an LTI plant: the sampling intervals' grid is as good (every part time-invariant)
    N = 8
    tg = lin["t_samples"][:-1, None] + 0.25 * np.arange(9) / 8
    A = np.broadcast_to(lin["A"][0, 0], (N, 9, 2, 2))
    B = np.broadcast_to(lin["B"][0, 0], (N, 9, 2, 1))
    ref = design(lin["t_samples"], tg, A, B, lin["C"], cfg.cost.Q0, cfg.cost.R0, cfg.cost.F0, cfg.noise.Xi,
                 cfg.noise.Sigma0, cfg.noise.Theta, cfg.noise.x0_mean - lin["x_nominal"][0], 4,
                 estimator=estimator, delay=0.1)
    with h5py.File(path) as f:
        assert f.attrs["estimator"] == estimator and f.attrs["delay"] == 0.1
        # Van Loan on both sides, on grids differing by round-off: equal to round-off
        np.testing.assert_allclose(f["L"][()], ref.L, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(f["Lu"][()], ref.Lu, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(f["Gamma1"][()] + f["Gamma2"][()], f["Gamma"][()], rtol=0, atol=1e-15)
        assert ("K" in f) == (estimator == "current")
        assert f.attrs["expected_cost"] == pytest.approx(ref.expected_cost, rel=1e-12)


def test_design_refuses_a_linearization_for_another_delay(tmp_path):
    from dlqg_cli.pipeline import design_file

    lin, _ = _stages(tmp_path, _cfg(delay=0.1))
    with pytest.raises(ArtifactError, match=r"linearized for design.delay = 0.1 s, but .* has 0.05 s"):
        design_file(_cfg(delay=0.05), lin, tmp_path / "other.h5")
    assert not (tmp_path / "other.h5").exists()


def test_a_delay_beyond_the_optimised_sample_time_is_refused_at_linearize(tmp_path, config_path):
    from dlqg_cli.config import load_config
    from dlqg_cli.pipeline import linearize_file, optimize_file

    cfg = load_config(config_path("lti_double_integrator"), ["design.delay=0.5"])  # T = t_f / 10 ~ 0.2 s
    traj = optimize_file(cfg, tmp_path / "t.h5")[0]
    with pytest.raises(ConfigError, match=r"design.delay.*not below the shortest sampling interval"):
        linearize_file(cfg, traj, tmp_path / "l.h5")


# --------------------------------------------------------------------------- report and sweep
def test_input_figure_switches_at_t_k_plus_the_delay():
    from dlqg_cli.report.figures import staircase

    t = np.array([0.0, 1.0, 2.0, 3.0])
    u = np.array([[1.0], [2.0], [3.0]])
    ts, us = staircase(t, u, 0.25)
    np.testing.assert_array_equal(ts, [0.0, 0.25, 0.25, 1.25, 1.25, 2.25, 2.25, 3.0])
    np.testing.assert_array_equal(us[:, 0], [1.0, 1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0])  # u_0 from t_0 on
    for ts, us in (staircase(t, u), staircase(t, u, 0.0)):  # without a delay, u_k on [t_k, t_k+1)
        np.testing.assert_array_equal(ts, [0.0, 1.0, 1.0, 2.0, 2.0, 3.0])
        np.testing.assert_array_equal(us[:, 0], [1.0, 1.0, 2.0, 2.0, 3.0, 3.0])


@pytest.mark.slow
def test_sweep_over_delay_and_estimator(tmp_path, config_path):
    import subprocess
    import sys

    out = tmp_path / "sweep.h5"
    cmd = [sys.executable, "-m", "dlqg_cli", "sweep", str(config_path("lti_oscillator")),
           "--grid", "design.delay=0,0.005,0.01", "--grid", "design.estimator=predictor,current",
           "--runs", "200", "-o", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    table = (tmp_path / "sweep.md").read_text()
    rows = [r for r in table.splitlines() if r.startswith("| 0")]
    # without --methods: the two methods with a delayed form, at each of the 6 points, all finished
    assert len(rows) == 12 and all(r.endswith("| ok |") for r in rows), table
    assert not any("emulated" in r for r in rows)
    # each point's own design: the prediction changes with the delay and the estimator
    predicted = {float(r.split("|")[6]) for r in rows if "digital" in r}
    assert len(predicted) == 6


def test_a_sweep_without_methods_designs_with_those_that_have_a_form_at_every_point(config_path):
    from dlqg_cli.config import read_config_document
    from dlqg_cli.methods import DELAYED_FORM, METHODS
    from dlqg_cli.sweep import SweepSpec, default_methods, make_grid, parse_grid_option

    path = config_path("lti_oscillator")

    def spec(*grid):
        return SweepSpec(data=read_config_document(path), source=str(path), base_dir=str(path.parent),
                         grid=make_grid([parse_grid_option(g) for g in grid]), methods=METHODS, runs=1, seed=0)

    assert default_methods(spec("design.estimator=predictor,current"), [0, 1]) == METHODS
    delayed = spec("design.delay=0,0.01")
    assert default_methods(delayed, [0]) == METHODS  # the shard holding only tau = 0
    assert default_methods(delayed, [0, 1]) == DELAYED_FORM


@pytest.mark.slow
def test_continuous_gramians_from_the_switching_grid_equal_the_intervals(tmp_path):
    """An LTI plant's continuous Gramians over [t_k, t_k+1] do not depend on where the grid splits it.

    Two routes: Van Loan on each interval, and on its two parts with their increments composed.
    """
    from dlqg_cli.pipeline import analyze_file

    lin0, _ = _stages(tmp_path, _cfg(), "0")
    lin1, _ = _stages(tmp_path, _cfg(delay=0.1), "1")
    a0, a1 = analyze_file(_cfg(), lin0), analyze_file(_cfg(delay=0.1), lin1)
    for kind in ("reachability", "reconstructibility"):
        w0, w1 = getattr(a0, kind), getattr(a1, kind)
        # exact exponentials on both sides, composed exactly: round-off only
        np.testing.assert_allclose(w1.continuous, w0.continuous, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(w1.sigma_continuous, w0.sigma_continuous, rtol=1e-9)


@pytest.mark.parametrize("sets, words", [
    (["design.delay=0.4"], "design.delay (from --set): 0.4 s is not below the sample time 0.4 s"),
    (["design.delay=0.1", "design.method=emulated"], "'emulated' has no form for design.delay = 0.1 s"),
])
def test_cli_bad_timing_is_exit_2_on_one_line(config_path, sets, words):
    from typer.testing import CliRunner

    from dlqg_cli.cli import app

    args = ["config", str(config_path("lti_oscillator"))] + [a for s in sets for a in ("--set", s)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in result.output
