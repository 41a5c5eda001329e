"""Targets the optimiser must reach or refuse clearly: far targets, trivial objectives,
the least N at a fixed sample time, terminal-constrained quadratic problems.

Every tolerance carries a one-line reason.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dlqg_cli.errors import ConfigError
from dlqg_cli.integrate import integrate_zoh
from dlqg_cli.models import LTI, PlantModel
from dlqg_cli.optimize import OptimizeProblem, optimize


def double_integrator() -> LTI:
    return LTI([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])


@pytest.mark.parametrize("distance", [1e6, 1e9, 1e12])
def test_far_target_of_the_double_integrator_is_reached(distance):
    # every rest-to-rest move of the double integrator under |u| <= 1 is reachable, in
    # t_f = 2 sqrt(d / u_max); on an even N the switch falls on a node, so the grid's
    # optimum is the continuous one (RK4 is exact on this polynomial motion)
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[distance, 0.0], u_max=[1.0],
                        segments=10)
    r = optimize(double_integrator(), P)
    assert r.converged, r.message
    # relative 1e-9: the solve stops at round-off of the scaled problem, far below this
    assert r.final_time == pytest.approx(2.0 * math.sqrt(distance), rel=1e-9)
    x = integrate_zoh(double_integrator().f, P.x_initial, r.u, r.t_samples, r.substeps)
    # round-off of states of size d (position) and sqrt(d) (velocity): 1e-13 relative
    assert abs(x[-1, 0] - distance) <= 1e-13 * distance
    assert abs(x[-1, 1]) <= 1e-13 * distance


@pytest.mark.parametrize("terminal", [False, True])
def test_quadratic_objective_without_weights_is_refused(terminal):
    # with Qx, Ru and Fx all unset the cost is zero: every input is optimal, nothing is minimised
    P = OptimizeProblem(objective="quadratic", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[1.0],
                        segments=10, final_time=3.0, terminal_constraint=terminal)
    with pytest.raises(ConfigError) as info:
        optimize(double_integrator(), P)
    assert info.value.key == "trajectory.Qx"
    assert all(k in str(info.value) for k in ("Qx", "Ru", "Fx")) and "\n" not in str(info.value)


def test_quadratic_objective_with_zero_weights_is_refused():
    P = OptimizeProblem(objective="quadratic", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[1.0],
                        segments=10, final_time=3.0, Qx=[0.0, 0.0], Ru=[0.0])
    with pytest.raises(ConfigError, match="nonzero Qx, Ru or Fx"):
        optimize(double_integrator(), P)


@pytest.mark.parametrize("T", [0.05, 0.04, 0.025, 0.03])
def test_least_segments_at_a_fixed_sample_time(T):
    # no input of |u| <= 1 moves the double integrator 1 rest-to-rest in less than 2 s (the
    # continuous optimum), and the bang-bang input switching at 1 s is held on any grid with
    # a node there: the least N is ceil(2 / T), reached exactly at N T = 2 s when 2 / T is whole
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[1.0],
                        sample_time=T, max_segments=400)
    r = optimize(double_integrator(), P)
    assert r.converged, r.message
    assert r.segments == math.ceil(2.0 / T - 1e-9)
    assert r.info["fixed_sample_time"]["infeasible_below"] == r.segments - 1
    x = integrate_zoh(double_integrator().f, P.x_initial, r.u, r.t_samples, r.substeps)
    assert np.max(np.abs(x[-1] - P.x_final)) <= 1e-9  # terminal_tol
    assert np.all(np.abs(r.u) <= 1.0 + 1e-12)  # bounds are hard, up to round-off


class Unicycle(PlantModel):
    """``(dx, dy, dheading) = (v cos heading, v sin heading, w)``: a sideways move needs both
    inputs, so at zero input the terminal position is insensitive to them to first order."""

    n, m, p = 3, 2, 3
    state_names = ("x", "y", "heading")
    state_units = ("m", "m", "rad")

    def f(self, x, u, t):
        x, u = np.asarray(x), np.asarray(u)
        th, v, w = x[..., 2], u[..., 0], u[..., 1]
        return np.stack(np.broadcast_arrays(v * np.cos(th), v * np.sin(th), w), axis=-1)

    def g(self, x, t):
        return np.asarray(x)


def test_terminal_constrained_quadratic_target_reached_from_zero_reference():
    # u_ref = 0 is a start where the sideways position does not move with the inputs (both
    # a turn and a speed are needed), so a feasibility phase that stays there calls it unreachable
    model = Unicycle()
    P = OptimizeProblem(objective="quadratic", x_initial=[0.0, 0.0, 0.0], x_final=[0.0, 1.0, 0.0],
                        u_max=[6.0, 4.0], segments=20, final_time=4.0, Ru=[1.0, 1.0],
                        terminal_constraint=True)
    r = optimize(model, P)
    assert r.converged, r.message
    x = integrate_zoh(model.f, P.x_initial, r.u, r.t_samples, r.substeps)
    assert np.max(np.abs(x[-1] - P.x_final)) <= 1e-9  # terminal_tol
    assert np.all(np.abs(r.u) <= np.array([6.0, 4.0]) * (1 + 1e-12))  # bounds are hard
    # independent: turn 90 degrees, drive 1 m, turn back (each on whole intervals, where RK4
    # is exact) reaches x_final, so the least-energy input costs at most what that one does
    U = np.zeros((20, 2))
    U[0:5, 1], U[5:10, 0], U[10:15, 1] = (math.pi / 2) / 1.0, 1.0, -(math.pi / 2) / 1.0
    xb = integrate_zoh(model.f, P.x_initial, U, r.t_samples, r.substeps)
    assert np.max(np.abs(xb[-1] - P.x_final)) <= 1e-12  # exact arithmetic but for round-off
    assert r.objective <= float(np.sum(U**2) * 0.2)


HOLD_CONFIG = """
[model]
kind = "lti"
A = [[0.0, 1.0], [0.0, 0.0]]
B = [[0.0], [1.0]]

[output]
measured = ["x1"]

[trajectory]
objective = "hold"
x_initial = [0.5, 0.0]
u_max = [1.0]
segments = 5
sample_time = 0.1

[noise]
Sigma0 = [1e-4, 1e-4]
Xi = [0.0, 1e-2]
Theta = [1e-4]

[cost]
Q0 = [1.0, 0.1]
R0 = [0.1]
F0 = [10.0, 1.0]
"""


def test_optimize_summary_of_a_hold_has_no_empty_table(tmp_path):
    from typer.testing import CliRunner

    from dlqg_cli.cli import app

    cfg = tmp_path / "hold.toml"
    cfg.write_text(HOLD_CONFIG)
    res = CliRunner().invoke(app, ["optimize", str(cfg), "-o", str(tmp_path / "t.h5")], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "held at rest" in res.stderr and "N = 5" in res.stderr
    # a search's summary is a table of its starts; a hold has none, so no table (no header row)
    assert "terminal error" not in res.stderr and "┃" not in res.stderr and "│" not in res.stderr
