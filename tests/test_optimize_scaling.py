"""The time objective on many intervals: memory O(N (n + m)), pinned results.

The sensitivities of the final state come from one backward sweep (n x (N m + 1)
numbers), not from every sampling instant's ((N + 1) n (N m + 1), quadratic in
N); the peak memory of a solve must therefore grow like N. The IBM final times
are pinned: a restructuring of the solver must reach the same KKT points.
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
    # instant x16 (measured 10 with the linear parts when they were kept); 6 leaves 50%
    # for fixed overheads and thread interleaving and still fails any quadratic term
    assert large / small <= 6.0, f"peak {small / 2**20:.1f} MiB at N = 100, {large / 2**20:.1f} MiB at N = 400"


@pytest.mark.slow
def test_memory_stays_linear_on_a_singular_arc():
    # two decoupled double integrators, the second with half as far to go: its input is not
    # bang-bang (a singular arc), so nearly every input is off its bounds at the optimum and
    # Newton's Hessian perturbs each one; evaluated all at once that was quadratic in N
    # (170 MB at N = 100, 1.56 GB at N = 300), in batches of 64 MiB it is not
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    B = np.zeros((4, 2))
    B[2, 0] = B[3, 1] = 1.0
    model = LTI(A, B)

    def problem(N):
        return OptimizeProblem(objective="time", x_initial=[0.0] * 4, x_final=[1.0, 0.5, 0.0, 0.0],
                               u_max=[1.0, 1.0], segments=N, substeps=10)

    optimize(model, problem(10))  # lazy imports and caches outside the measurement
    peaks = {}
    for N in (50, 200):
        tracemalloc.start()
        try:
            r = optimize(model, problem(N))
            peaks[N] = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        assert r.converged, r.message
        assert abs(r.final_time - 2.0) <= 1e-9  # the first axis' bang-bang time, sqrt(4 x 1 / 1)
    # the Hessian's batch (64 MiB) plus a linear part; all at once N = 200 took about 700 MB
    assert peaks[200] <= 96 * 2**20, {N: p / 2**20 for N, p in peaks.items()}


@pytest.mark.slow
def test_double_integrator_many_intervals_closed_form():
    N = 1000  # ~1 s (dense O(N^2) sensitivities and O(N^3) steps would take about a minute)
    r = optimize(double_integrator(), rest_to_rest(N))
    assert r.converged, r.message
    # RK4 is exact for the double integrator and the switch at t_f / 2 is a sample instant:
    # only round-off separates t_f from 2
    assert abs(r.final_time - 2.0) <= 1e-10
    np.testing.assert_allclose(r.u[:, 0], np.where(np.arange(N) < N // 2, 1.0, -1.0), atol=1e-9)  # polish round-off
    assert r.max_terminal_error <= 1e-10  # the terminal equality to round-off


# IBM t_f on N intervals (10 RK4 steps each) as the solver finds them, to 17 digits; the
# gradients and Newton steps reach these KKT points to ~1e-15, so 1e-10 is a real change
IBM_T_F = {10: 1.4181223701289083, 15: 1.4082560681210015, 20: 1.4039593484112105,
           40: 1.403214181090378, 100: 1.402771600619982, 1000: 1.4026149937623604}


@pytest.mark.parametrize("N", [10, 15, 20, 40, 100, pytest.param(1000, marks=pytest.mark.slow)])
def test_ibm_final_times_unchanged(N):
    r = optimize(TwoLink(), ibm(N))
    assert r.converged, r.message
    assert abs(r.final_time - IBM_T_F[N]) <= 1e-10


def test_ibm_final_time_falls_on_nested_grids():
    # every input on 20 intervals is one on 100, so t_f cannot grow with N; the switch
    # times' quantisation makes it fall (by 1.2 ms here, >> the 1e-12 of round-off)
    assert IBM_T_F[100] <= IBM_T_F[20] - 1e-4
