"""Aperiodic sampling instants: the config keys and the optimiser's interval lengths.

``trajectory.sample_instants`` (fixed final time) and ``trajectory.sample_fractions``
(time-optimal) replace the equidistant grid; the truths are the sequential RK4 map
``integrate_zoh`` on the instants (independent of the optimiser's batched engine),
finite differences of the engine's map, and the equidistant result itself.
"""

from __future__ import annotations

import numpy as np
import pytest

from dlqg_cli.config import parse_config_text
from dlqg_cli.errors import ConfigError
from dlqg_cli.integrate import integrate_zoh
from dlqg_cli.models.lti import LTI
from dlqg_cli.optimize import OptimizeProblem, optimize
from dlqg_cli.optimize.engine import _Engine

FRACTIONS = [0.0, 0.1, 0.25, 0.45, 0.7, 1.0]


@pytest.fixture
def lti_text(lti_config) -> str:
    from pathlib import Path

    return Path(lti_config).read_text()


def _time_config(lti_config: str, extra: str, drop_segments: bool = True) -> str:
    text = lti_config.replace("segments = 10 ", "") if drop_segments else lti_config
    return text.replace("[noise]", extra + "\n[noise]", 1)


def _quadratic_config(lti_config: str, extra: str) -> str:
    text = lti_config.replace('objective = "time"', 'objective = "quadratic"').replace("segments = 10 ", "")
    text = text.replace("u_max = [1.0]", "u_max = [1.0]\nQx = [1.0, 1.0]\nRu = [1.0]")
    return text.replace("[noise]", extra + "\n[noise]", 1)


def test_fractions_give_segments(lti_text):
    cfg = parse_config_text(_time_config(lti_text, f"sample_fractions = {FRACTIONS}"))
    assert cfg.trajectory.segments == 5
    np.testing.assert_array_equal(cfg.trajectory.sample_fractions, FRACTIONS)
    again = parse_config_text(cfg.to_toml())  # the resolved config round-trips
    assert again.trajectory == cfg.trajectory


def test_instants_give_segments_and_final_time(lti_text):
    cfg = parse_config_text(_quadratic_config(lti_text, "sample_instants = [0.0, 0.5, 1.5, 3.0]"))
    assert cfg.trajectory.segments == 3 and cfg.trajectory.final_time == 3.0
    assert parse_config_text(cfg.to_toml()).trajectory == cfg.trajectory


@pytest.mark.parametrize("extra, quadratic, key, words", [
    ("sample_fractions = [0.0, 0.5, 0.4, 1.0]", False, "sample_fractions", "strictly increasing"),
    ("sample_fractions = [0.0, 0.5, 0.5, 1.0]", False, "sample_fractions", "strictly increasing"),
    ("sample_fractions = [0.1, 0.5, 1.0]", False, "sample_fractions", "t_0 = 0"),
    ("sample_fractions = [0.0, 0.5, 0.9]", False, "sample_fractions", "last fraction to be 1"),
    ("sample_fractions = [0.0, 0.5, 1.0]\nsegments = 3", False, "sample_fractions", "segments = 3"),
    ("sample_fractions = [0.0, 0.5, 1.0]\nsample_time = 0.1", False, "sample_fractions", "conflicts"),
    ("sample_fractions = [0.0, 0.5, 1.0]\nsample_instants = [0.0, 1.0, 2.0]", False, "sample_fractions",
     "not both"),
    ("sample_instants = [0.0, 1.0, 2.0]", False, "sample_instants", "objective = 'quadratic'"),
    ("sample_fractions = [0.0, 0.5, 1.0]", True, "sample_fractions", "objective = 'time'"),
    ("sample_instants = [0.0, 1.0, 2.0]\nfinal_time = 3.0", True, "sample_instants", "final_time = 3.0"),
    ("sample_instants = [0.5, 1.0, 2.0]", True, "sample_instants", "t_0 = 0"),
    ("sample_instants = [0.0, 2.0, 1.0]", True, "sample_instants", "strictly increasing"),
    ("sample_instants = [0.0, 1.0, 2.0]\nsegments = 4", True, "sample_instants", "segments = 4"),
    ("sample_instants = [0.0, 1.0, 2.0]\nsample_time = 1.0", True, "sample_instants", "conflicts"),
    ("sample_instants = [0.0]", True, "sample_instants", "at least 2"),
    ("sample_instants = [0.0, 1.0, inf]", True, "sample_instants", "finite"),
])
def test_bad_instants_name_the_key(lti_text, extra, quadratic, key, words):
    text = (_quadratic_config if quadratic else _time_config)(lti_text, extra)
    with pytest.raises(ConfigError) as exc:
        parse_config_text(text)
    msg = str(exc.value)
    assert f"trajectory.{key}" in msg and words in msg and "\n" not in msg, msg


def _double_integrator() -> LTI:
    return LTI(A=[[0.0, 1.0], [0.0, 0.0]], B=[[0.0], [1.0]])


class _NumpyLTI(LTI):
    """The same plant without compiled kernels (a subclass may redefine ``f``): the numpy RK4 path."""


@pytest.mark.parametrize("cls, compiled", [(LTI, True), (_NumpyLTI, False)])
def test_engine_sensitivities_with_weights_match_finite_differences(cls, compiled):
    """d x(t_f) / d(U, h) of the weighted RK4 map against central differences of the map itself,
    in the compiled loop and in numpy."""
    model = cls(A=[[0.0, 1.0], [-2.0, -0.3]], B=[[0.0], [1.0]])
    # a nonlinear plant would do too; the linear one keeps the differences exact to ~1e-9
    eng = _Engine(model, np.array([0.3, -0.2]), 3)
    assert eng.stats["compiled"] is compiled
    w = 5 * np.diff(FRACTIONS)
    eng.weights[5] = w
    from dlqg_cli.optimize.engine import _Request

    U = np.array([[0.3], [-0.7], [1.1], [0.2], [-0.4]])
    h = 0.11
    ev = eng.evaluate([_Request(U, h, jac=True, nodes=True)])[0]
    x_end = lambda U_, h_: eng.evaluate([_Request(U_, h_)])[0].x_end  # noqa: E731
    fd = np.empty_like(ev.S_end)
    eps = 1e-6
    for k in range(5):
        dU = np.zeros_like(U)
        dU[k, 0] = eps
        fd[:, k] = (x_end(U + dU, h) - x_end(U - dU, h)) / (2 * eps)
    fd[:, -1] = (x_end(U, h + eps) - x_end(U, h - eps)) / (2 * eps)
    # central differences of a smooth map: truncation ~eps^2, round-off ~1e-16/eps = 1e-10
    np.testing.assert_allclose(ev.S_end, fd, rtol=0, atol=1e-8)
    np.testing.assert_allclose(ev.S_nodes[-1], ev.S_end, rtol=0, atol=1e-13)  # forward = adjoint sweep
    # the weighted map is RK4 on intervals w_k h: the sequential integration on those instants
    t = np.concatenate([[0.0], np.cumsum(w * 3 * h)])
    np.testing.assert_allclose(ev.x_end, integrate_zoh(model.f, eng.x0, U, t, 3)[-1], rtol=0, atol=1e-14)


class _TimeVarying:
    """dx/dt = A x + b (1 + 0.5 sin 3t) u: a plant whose stage times matter."""

    n, m = 2, 1
    time_invariant = False
    A = np.array([[0.0, 1.0], [-2.0, -0.3]])
    b = np.array([0.0, 1.0])

    def f(self, x, u, t):
        return x @ self.A.T + (1.0 + 0.5 * np.sin(3.0 * t)) * np.asarray(u)[..., :1] * self.b

    def dfdx(self, x, u, t):
        return np.broadcast_to(self.A, np.shape(x)[:-1] + (2, 2))

    def dfdu(self, x, u, t):
        return np.broadcast_to((1.0 + 0.5 * np.sin(3.0 * t)) * self.b[:, None], np.shape(x)[:-1] + (2, 1))


def test_time_varying_sensitivities_with_weights_match_finite_differences():
    """d x(t_f) / d h through the step lengths and the stage times t0 + (C_l + c_i w_l) h."""
    model = _TimeVarying()
    eng = _Engine(model, np.array([0.3, -0.2]), 3, 0.2)
    w = 5 * np.diff(FRACTIONS)
    eng.weights[5] = w
    from dlqg_cli.optimize.engine import _Request

    U = np.array([[0.3], [-0.7], [1.1], [0.2], [-0.4]])
    h = 0.11
    ev = eng.evaluate([_Request(U, h, jac=True)])[0]
    x_end = lambda h_: eng.evaluate([_Request(U, h_)])[0].x_end  # noqa: E731
    eps = 1e-6
    # the plant's df/dt is a central difference (1e-6 relative) inside the engine: 1e-8 is its share
    np.testing.assert_allclose(ev.S_end[:, -1], (x_end(h + eps) - x_end(h - eps)) / (2 * eps), rtol=0, atol=1e-8)
    t = 0.2 + np.concatenate([[0.0], np.cumsum(w * 3 * h)])
    np.testing.assert_allclose(ev.x_end, integrate_zoh(model.f, eng.x0, U, t, 3)[-1], rtol=0, atol=1e-14)


def test_time_optimal_on_fractions_reaches_the_target_on_those_instants():
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[1.0], segments=5,
                        sample_fractions=FRACTIONS)
    res = optimize(_double_integrator(), P)
    assert res.converged
    np.testing.assert_allclose(res.t_samples, res.final_time * np.array(FRACTIONS), rtol=1e-15, atol=0)
    x = integrate_zoh(_double_integrator().f, P.x_initial, res.u, res.t_samples, P.substeps)
    # the independent sequential map on the returned instants ends at the target (the solver's 1e-9)
    np.testing.assert_allclose(x[-1], [1.0, 0.0], rtol=0, atol=1e-9)
    assert np.allclose(np.diff(res.t_nodes), np.repeat(np.diff(res.t_samples), P.substeps) / P.substeps)


def test_equidistant_fractions_reproduce_segments_bit_for_bit():
    base = dict(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[1.0], segments=7)
    a = optimize(_double_integrator(), OptimizeProblem(**base))
    grid = [k * (1.0 / 7) for k in range(7)] + [1.0]  # k/7 by hand: round-off off linspace
    b = optimize(_double_integrator(), OptimizeProblem(**base, sample_fractions=grid))
    assert a.final_time == b.final_time
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.t_samples, b.t_samples)
    np.testing.assert_array_equal(a.x_nodes, b.x_nodes)


def test_nearly_equidistant_fractions_are_continuous_with_the_equidistant_result():
    """The weighted path itself (not snapped to the grid) at 1e-7 off equidistant."""
    base = dict(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[1.0], segments=7)
    a = optimize(_double_integrator(), OptimizeProblem(**base))
    grid = np.arange(8) / 7
    grid[3] += 1e-7
    b = optimize(_double_integrator(), OptimizeProblem(**base, sample_fractions=grid))
    assert b.converged
    # t_f moves by O(1e-7) of the fraction shift
    assert abs(a.final_time - b.final_time) < 1e-6


def test_quadratic_on_instants():
    P = OptimizeProblem(objective="quadratic", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[np.inf],
                        segments=4, final_time=3.0, sample_fractions=[0.0, 0.1, 0.3, 0.6, 1.0],
                        Qx=[1.0, 1.0], Ru=[1.0])
    res = optimize(_double_integrator(), P)
    assert res.converged
    np.testing.assert_allclose(res.t_samples, [0.0, 0.3, 0.9, 1.8, 3.0], rtol=1e-15, atol=1e-15)
    # second route: the cost (x - x_final)' (x - x_final) + u^2 integrated by Simpson on a fine
    # sequential grid is quadratic in U; its minimiser from a 4x4 solve
    t, f = res.t_samples, _double_integrator().f
    s = 64

    def cost(U):
        x = integrate_zoh(f, P.x_initial, U.reshape(4, 1), t, s)
        e = np.sum((x - [1.0, 0.0]) ** 2, axis=1)
        w = np.repeat(np.diff(t) / s, s)
        simpson = 0.0  # Simpson on node pairs of each step: RK4 nodes with midpoints would do as well
        simpson = np.sum(w * 0.5 * (e[:-1] + e[1:]))
        return simpson + float(np.sum(np.diff(t) * U**2))

    E = np.eye(4)
    c0 = cost(np.zeros(4))
    g = np.array([(cost(E[i]) - cost(-E[i])) / 2 for i in range(4)])
    H = np.array([[(cost(E[i] + E[j]) - cost(E[i]) - cost(E[j]) + c0) for j in range(4)] for i in range(4)])
    U_star = np.linalg.solve(H, -g)
    # the trapezoid on 64 steps per interval is O(h^2) = 1e-4 off the exact integral; the RK4
    # quadrature of the optimiser is far closer, so the two minimisers agree to ~1e-4
    np.testing.assert_allclose(res.u.ravel(), U_star, rtol=0, atol=2e-4)


@pytest.mark.slow
@pytest.mark.parametrize("grid", [
    [0, 0.032, 0.064, 0.097, 0.131, 0.167, 0.203, 0.24, 0.279, 0.32, 0.362, 0.405, 0.451, 0.5, 0.552, 0.607,
     0.667, 0.732, 0.806, 0.892, 1],  # dense near t_0: the coarse solve's switches must keep their times
    [0, 0.108, 0.194, 0.268, 0.333, 0.393, 0.448, 0.5, 0.549, 0.595, 0.638, 0.68, 0.721, 0.76, 0.797, 0.833,
     0.869, 0.903, 0.936, 0.968, 1],  # dense near t_f
])
def test_the_arm_reaches_its_target_on_aperiodic_grids(config_path, grid):
    from dlqg_cli.config import load_config
    from dlqg_cli.pipeline import optimize_problem

    cfg = load_config(config_path("ibm7535_angles"), [f"trajectory.sample_fractions={grid}"])
    model = cfg.design_model()
    res = optimize(model, optimize_problem(cfg))
    assert res.converged
    x = integrate_zoh(model.f, cfg.trajectory.x_initial, res.u, res.t_samples, cfg.trajectory.substeps)
    np.testing.assert_allclose(x[-1], cfg.trajectory.x_final, rtol=0, atol=1e-8)
    # 20 intervals of any reasonable spacing reach the continuous-time minimum to within a few per cent
    # (equidistant: 1.40396 s); a grid cannot beat the continuous bang-bang time by much
    assert 1.38 < res.final_time < 1.45


def test_the_api_passes_instants_through_and_overrides_them():
    """make_config takes the instants; override replaces them without a stale N or t_f in the way."""
    import dlqg_cli

    plant = {"kind": "lti", "A": [[0.0, 1.0], [0.0, 0.0]], "B": [[0.0], [1.0]]}
    cfg = dlqg_cli.make_config(plant, trajectory=dict(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 0.0],
                                                      u_max=[1.0], sample_fractions=np.array(FRACTIONS)))
    assert cfg.trajectory.segments == len(FRACTIONS) - 1
    traj = dlqg_cli.optimize(cfg)
    # t_k = f_k t_f is one product each: the fractions come back to round-off
    np.testing.assert_allclose(np.asarray(traj["t_samples"]) / traj.final_time, FRACTIONS, rtol=1e-15, atol=0)
    assert dlqg_cli.override(cfg, {"trajectory.sample_fractions": [0.0, 0.4, 1.0]}).trajectory.segments == 2
    quad = dlqg_cli.make_config(plant, trajectory=dict(objective="quadratic", x_initial=[0.0, 0.0], u_max=[1.0],
                                                       sample_instants=[0.0, 0.5, 1.5, 2.0], Qx=np.eye(2),
                                                       Ru=[[1.0]]))
    moved = dlqg_cli.override(quad, {"trajectory.sample_instants": [0.0, 1.0, 3.0]}).trajectory
    assert (moved.segments, moved.final_time) == (2, 3.0)
