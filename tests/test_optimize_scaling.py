"""The time objective on many intervals (issue 11): memory O(N (n + m)), results unchanged.

The sensitivities of the final state come from one backward sweep (n x (N m + 1)
numbers) where every sampling instant's were kept before ((N + 1) n (N m + 1),
quadratic in N); the peak memory of a solve must therefore grow like N. The
results must be those the solver gave before that change: pinned values.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from dlqg_cli.models import LTI, TwoLink
from dlqg_cli.optimize import OptimizeProblem, optimize


def double_integrator() -> LTI:
    return LTI([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])


def rest_to_rest(N: int) -> OptimizeProblem:
    """x'' = u, |u| <= 1, (0, 0) -> (1, 0): t_f = 2 (switch at t_f / 2, a sample instant for even N)."""
    return OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[1.0], segments=N)


def ibm(N: int) -> OptimizeProblem:
    return OptimizeProblem(objective="time", x_initial=[0.0, 0.0, 0.0, 0.0], x_final=[2.5, 0.0, 0.0, 0.0],
                           u_max=[25.0, 9.0], segments=N)


def traced_peak(model, problem: OptimizeProblem) -> int:
    """Peak bytes allocated (Python and numpy) during one solve."""
    tracemalloc.start()
    try:
        r = optimize(model, problem)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert r.converged, r.message
    assert abs(r.final_time - 2.0) <= 1e-10
    return peak


@pytest.mark.slow
def test_time_objective_memory_grows_linearly_in_N():
    model = double_integrator()
    optimize(model, rest_to_rest(4))  # lazy imports and caches outside the measurement
    small, large = traced_peak(model, rest_to_rest(100)), traced_peak(model, rest_to_rest(400))
    # N x4: linear storage gives x4 (measured 3.9), the sensitivities of every sampling
    # instant x16 (measured 10 with the linear parts: the code before issue 11); 6 leaves 50%
    # for fixed overheads and thread interleaving and still fails any quadratic term
    assert large / small <= 6.0, f"peak {small / 2**20:.1f} MiB at N = 100, {large / 2**20:.1f} MiB at N = 400"


@pytest.mark.slow
def test_double_integrator_many_intervals_closed_form():
    N = 1000  # ~1 s; before issue 11 about a minute (dense O(N^2) sensitivities, O(N^3) steps)
    r = optimize(double_integrator(), rest_to_rest(N))
    assert r.converged, r.message
    # RK4 is exact for the double integrator and the switch at t_f / 2 is a sample instant:
    # only round-off separates t_f from 2
    assert abs(r.final_time - 2.0) <= 1e-10
    np.testing.assert_allclose(r.u[:, 0], np.where(np.arange(N) < N // 2, 1.0, -1.0), atol=1e-9)  # polish round-off
    assert r.max_terminal_error <= 1e-10  # the terminal equality to round-off


@pytest.mark.slow
def test_ibm_final_times_unchanged():
    robot = TwoLink()
    t = {}
    for N in (20, 100):
        r = optimize(robot, ibm(N))
        assert r.converged, r.message
        t[N] = r.final_time
    # the values of the solver before issue 11 (main at 4de24f5), printed to 12 digits: the new
    # gradients and Newton steps reach the same KKT points to round-off (~1e-15 measured)
    assert abs(t[20] - 1.403959348411) <= 1e-10
    assert abs(t[100] - 1.402771600620) <= 1e-10
    # nested grids: every input on 20 intervals is one on 100, so t_f cannot grow with N;
    # the switch times' quantisation makes it fall (by 1.2 ms here, >> the 1e-12 of round-off)
    assert t[100] <= t[20] - 1e-4
