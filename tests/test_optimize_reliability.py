"""Reliability of the time-optimal search: no false "degenerate", no
"unreachable" said on a NaN, state bounds that solve, and messages that do not contradict
themselves. Every tolerance carries a one-line reason.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linprog

from dlqg_cli.config import load_config
from dlqg_cli.errors import NumericalError
from dlqg_cli.integrate import integrate_zoh
from dlqg_cli.models import LTI
from dlqg_cli.optimize import OptimizeProblem, optimize
from dlqg_cli.pipeline import optimize_problem
from example_user_model import DampedPendulum

ROOT = Path(__file__).resolve().parent.parent

# --------------------------------------------------------------------------
# A swing-up is not "degenerate"
# --------------------------------------------------------------------------

# m g l = 4.905 N m > u_max = 2 N m: the pendulum must pump energy in several swings.
PENDULUM = dict(mass=1.0, length=0.5, damping=0.05)
SWING_UP = dict(objective="time", x_initial=[0.0, 0.0], x_final=[math.pi, 0.0], u_max=[2.0])


def test_time_scale_of_a_swing_up_is_not_degenerate():
    # "the free motion already ends at x_final" must not be said here: a degeneracy test scaled
    # by max|G| would say it, as G explodes once the RK4 steps of the estimate are unstable
    from dlqg_cli.optimize.transcription import _Context, _rk4_time_limit, _time_scale

    ctx = _Context(DampedPendulum(**PENDULUM), OptimizeProblem(**SWING_UP, segments=10), None)
    t, v = _time_scale(ctx, 5)
    assert 0 < t <= _rk4_time_limit(ctx, 5) and np.all(np.isfinite(v))


@pytest.mark.slow
def test_pendulum_swing_up_solves():
    model = DampedPendulum(**PENDULUM)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = optimize(model, OptimizeProblem(**SWING_UP, segments=10))
    # overflowing trial points are detected, not warned about (multi-line RuntimeWarnings)
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], [str(w.message) for w in caught]
    assert r.converged, r.message
    x = integrate_zoh(model.f, SWING_UP["x_initial"], r.u, r.t_samples, r.substeps)
    assert np.max(np.abs(x[-1] - SWING_UP["x_final"])) <= 1e-8  # the brief's terminal accuracy
    assert np.all(np.abs(r.u) <= 2.0 * (1 + 1e-12))  # |u| <= u_max up to round-off
    # independent: scipy least_squares from random starts on this grid reached x_final at
    # t_f = 2.5 s (max error 8e-11), so the time-optimal t_f on 10 intervals is at most that
    assert r.final_time <= 2.5
    # a swing-up needs more than the free fall's half period pi / sqrt(g / l) = 0.71 s
    assert r.final_time > math.pi / math.sqrt(9.81 / 0.5)
    # every start failed on the coarse grid, each tried in turn; then the finer grid's ascent solved it
    kinds = [s.kind for s in r.starts]
    assert kinds[:2] == ["bang-bang", "random-1"] and "ascent" in kinds


def test_degenerate_target_still_refused():
    # a target the free motion really reaches (rest at the bottom stays there) is degenerate
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[0.0, 0.0], u_max=[2.0], segments=10)
    with pytest.raises(NumericalError, match="degenerate"):
        optimize(DampedPendulum(**PENDULUM), P)


# --------------------------------------------------------------------------
# Overflowing starts are retried; "unreachable" is never said on a NaN
# --------------------------------------------------------------------------


@pytest.mark.slow
def test_ibm_under_weak_gravity_solves():
    # at g = 1 m/s^2 the holding torques (about 12 and 3.4 N m) are inside the bounds;
    # every start overflows from its first guess: retried shorter, they must solve it
    cfg = load_config(ROOT / "configs" / "ibm7535_angles.toml", ["model.gravity=1.0"])
    model = cfg.design_model()
    P = optimize_problem(cfg)
    r = optimize(model, P)
    assert r.converged, r.message
    x = integrate_zoh(model.f, P.x_initial, r.u, r.t_samples, r.substeps)
    assert np.max(np.abs(x[-1] - P.x_final)) <= 1e-8  # the brief's terminal accuracy
    assert any("retried" in s.message for s in r.starts)  # the overflowing start was retried


class _OverflowsWhenDriven(LTI):
    """A double integrator whose f is NaN under any nonzero input: every start overflows."""

    time_invariant = True

    def f(self, x, u, t):
        out = super().f(x, u, t)
        bad = np.any(np.asarray(u) != 0.0, axis=-1)
        return np.where(bad[..., None], np.nan, out)


def test_all_starts_overflow_is_not_called_unreachable():
    model = _OverflowsWhenDriven([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[1.0], segments=10)
    with pytest.raises(NumericalError) as err:
        optimize(model, P)
    msg = str(err.value)
    assert "unreachable" not in msg and "nan" not in msg.lower(), msg
    assert "overflow" in msg or "floating-point range" in msg, msg


def test_fixed_time_solve_that_overflows_says_so():
    # x' = 60 x over 20 s from x = 1: e^1200 overflows at the SQP's first point; the user must get
    # a NumericalError naming the solve, never the solver's internal exception
    P = OptimizeProblem(objective="quadratic", x_initial=[1.0], u_max=[1.0], final_time=20.0, segments=10,
                        Qx=[[1.0]])
    with pytest.raises(NumericalError, match="quadratic solve on 10 intervals over 20 s .* floating-point range"):
        optimize(LTI([[60.0]], [[1.0]]), P)
    # on many intervals the adjoint L-BFGS-B path solves it: its end point overflows too, and it says so
    # rather than return non-finite states as a result that merely did not converge
    with pytest.raises(NumericalError, match="quadratic solve on 100 intervals over 20 s .* floating-point range"):
        optimize(LTI([[60.0]], [[1.0]]), dataclasses.replace(P, segments=100))


def test_time_optimal_at_a_fixed_sample_time_names_the_unreachable_state():
    # x2' = 0: x_final's x2 = 1 is out of reach at any final time; the message says where and why
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 1.0], u_max=[1.0], sample_time=0.1)
    with pytest.raises(NumericalError, match=r"unreachable on \d+ intervals at any final time: no start reached it "
                                             r"\(terminal error 1 in x\d left\)"):
        optimize(LTI([[0.0, 0.0], [0.0, 0.0]], [[1.0], [0.0]]), P)


# --------------------------------------------------------------------------
# State bounds on the double integrator
# --------------------------------------------------------------------------


def _lp_time_optimal(N: int, s: int, vmax: float, xmax: float) -> float:
    """The time-optimal t_f of the double integrator on N held intervals with the bounds at
    every one of the N s integration nodes, by bisection on T of an LP feasibility problem
    (the node states are linear in u for fixed T; RK4 is exact for this plant)."""
    di = LTI([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])

    # node states for T = 1 per unit input; for interval T velocity scales as T, position as T^2
    M1 = np.stack([integrate_zoh(di.f, [0.0, 0.0], np.eye(N)[:, [k]], np.arange(N + 1.0), s)
                   for k in range(N)], axis=-1)

    def feasible(T: float) -> bool:
        M = M1 * np.array([T**2, T])[None, :, None]
        A_ub = np.concatenate([M[1:, 1], M[1:, 0]])  # v <= vmax, x <= xmax at every node
        b_ub = np.concatenate([np.full(N * s, vmax), np.full(N * s, xmax)])
        res = linprog(np.zeros(N), A_ub=A_ub, b_ub=b_ub, A_eq=M[-1], b_eq=[1.0, 0.0],
                      bounds=[(-1.0, 1.0)] * N, method="highs")
        return res.status == 0

    lo, hi = 1.0 / N, 10.0 / N
    for _ in range(34):  # 34 halvings of [0.1, 1]: T to 5e-11
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if feasible(mid) else (mid, hi)
    return N * hi


@pytest.mark.parametrize("vmax", [0.7, 0.9])
@pytest.mark.slow
def test_double_integrator_velocity_bound(vmax):
    # a velocity bound makes a coast arc: with x_max = [2.0, 0.9] the target is reachable, and
    # with [2.0, 0.7] a quasi-Newton SQP stops short of the bound, which Newton's step must finish
    di = LTI([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[1.0], segments=10,
                        x_max=[2.0, vmax])
    r = optimize(di, P)
    assert r.converged, r.message
    assert np.max(r.x_nodes[:, 1]) <= vmax + 1e-9  # the bound at every node, to the solver's feasibility
    # the same problem solved independently (LP bisection): the LP's feasibility tolerance
    # (1e-7 in HiGHS) limits the agreement
    assert abs(r.final_time - _lp_time_optimal(10, P.substeps, vmax, 2.0)) <= 1e-6
    # and never faster than the continuous-time optimum 1/vmax + vmax (coast at the bound)
    assert r.final_time >= 1.0 / vmax + vmax - 1e-12


def test_not_converged_message_leads_with_the_reason():
    from dlqg_cli.optimize.driver import _not_converged_message
    from dlqg_cli.optimize.problem import _Candidate

    cand = _Candidate(kind="bang-bang", N=10, z=None, nlp=None, kkt=3.3e-2,
                      message="Optimization terminated successfully; Newton's KKT step did not converge")
    msg = _not_converged_message(cand, 5.8e-15, 1e-9, 1e-9, None)
    assert msg.startswith("NOT converged: the end point is not a certified optimum")
    assert msg.index("not a certified optimum") < msg.index("terminated successfully")
    assert "[solver: " in msg
