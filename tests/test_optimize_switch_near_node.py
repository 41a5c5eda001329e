"""A switch time near a grid node: Newton's KKT step from the switch times must still finish.

The time-optimal search carries a coarse bang-bang optimum to N intervals by its
switch times, which are optimised with each switch smoothed into a ramp of
``_Switching.width`` intervals. A switch within ``width / 2`` of a node makes that
ramp straddle the node: the smoothed input has two intervals inside the bounds for
one switch, where the bang-bang optimum on the grid has at most one, and Newton's
step on all inputs met an indefinite projected Hessian there and stopped. On the IBM
robot this returned ``converged = False`` at N = 90, 130 and 800 (KKT residual
1.6e-6, 1.5e-6, 1.3e-6 > 1e-6) and passed the certificate only narrowly, with t_f
above the grid's optimum, at N = 170, 700, 900. Newton now also starts from the
exact bang-bang input of the switch times.
"""

from __future__ import annotations

import numpy as np
import pytest

from dlqg_cli.integrate import integrate_zoh
from dlqg_cli.models import TwoLink
from dlqg_cli.optimize import OptimizeProblem, optimize
from dlqg_cli.optimize.switching import _Switching


def ibm(N: int) -> OptimizeProblem:
    """configs/ibm7535_angles.toml's problem on N intervals."""
    return OptimizeProblem(objective="time", x_initial=[0.0, 0.0, 0.0, 0.0], x_final=[2.5, 0.0, 0.0, 0.0],
                           u_max=[25.0, 9.0], segments=N)


def test_sharp_input_of_a_switch_near_a_node():
    # one input, +1 then -1, switching at 4.98 intervals: 0.02 before node 5 (< width / 2)
    st = _Switching(10, [[1.0, -1.0]], [[4.98]])
    sig = np.array([4.98])
    smooth, sharp = st.inputs(sig)[:, 0], st.inputs(sig, sharp=True)[:, 0]
    assert np.flatnonzero(np.abs(smooth) < 1.0).tolist() == [4, 5]  # the ramp straddles node 5
    assert np.flatnonzero(np.abs(sharp) < 1.0).tolist() == [4]
    # closed form: interval 4 spends 0.98 at +1 and 0.02 at -1
    expected = np.r_[np.ones(4), 0.98 - 0.02, -np.ones(5)]
    np.testing.assert_allclose(sharp, expected, rtol=0, atol=1e-15)  # a few round-offs of O(1) numbers
    # both keep the time-integral of the bang-bang input (4.98 - 5.02)
    assert abs(smooth.sum() - (-0.04)) < 1e-13 and abs(sharp.sum() - (-0.04)) < 1e-13


def test_sharp_input_equals_smoothed_away_from_nodes():
    # a ramp inside one interval: the two inputs are the same numbers, so problems whose
    # switches are all away from nodes take the path they took before, bit for bit
    st = _Switching(12, [[1.0, -1.0, 1.0], [-1.0, 1.0]], [[3.3, 8.93], [6.5]])
    sig = np.array([3.3, 8.93, 6.5])
    assert np.array_equal(st.inputs(sig), st.inputs(sig, sharp=True))


@pytest.fixture(scope="module")
def robot() -> TwoLink:
    return TwoLink()


@pytest.mark.slow
def test_ibm_with_switches_near_nodes_converges(robot):
    # N = 90: both switches of u2 land within 0.05 of a node (15.96, 51.95 intervals);
    # before: converged = False, KKT residual 1.6e-6, t_f 2.1e-7 above the optimum (~1.5 s)
    r = optimize(robot, ibm(90))
    assert r.converged, r.message
    # Newton's step finishes to round-off (1e-16 measured); 1e-12 is far below the
    # certificate's 1e-6, which a point stopped short of the optimum passed at N = 170, 700
    assert r.info["kkt_residual"] <= 1e-12
    # the returned input reaches x_final when integrated independently
    x = integrate_zoh(robot.f, np.zeros(4), r.u, r.t_samples, r.substeps)
    assert np.max(np.abs(x[-1] - [2.5, 0.0, 0.0, 0.0])) <= 1e-8  # terminal_tol's default
    # nested grids: 90 intervals can hold any input on 45, so t_f(90) <= t_f(45) up to the
    # RK4 step-length change between the grids (the 45-interval optimum integrated on 90
    # intervals misses x_final by 1e-7, measured: a t_f change of that order; 1e-6 covers it)
    coarse = optimize(robot, ibm(45))
    assert coarse.converged, coarse.message
    assert r.final_time <= coarse.final_time + 1e-6


@pytest.mark.slow
def test_ibm_newton_step_not_stalled_by_a_curved_constraint(robot):
    # N = 170: from the switch times, Newton's full step along the curved terminal constraint
    # raised |ceq| at second order and the merit rejected it; the steps crept at 1/16 and
    # stopped after 12 with KKT residual 1.9e-7 (5.3e-7 before the sharp start), t_f 1e-7
    # above the optimum. The second-order correction keeps the full step (~2 s).
    r = optimize(robot, ibm(170))
    assert r.converged, r.message
    assert r.info["kkt_residual"] <= 1e-12  # round-off, as above
