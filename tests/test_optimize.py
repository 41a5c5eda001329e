"""Tests of the optimize stage (docs/mathematics.md section 3): dlqg_cli.optimize.

Every tolerance carries a one-line reason. The IBM 7535 results are computed
once per module (fixtures) to keep the file well under a minute.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy.linalg import expm

from dlqg_cli.errors import ConfigError, NumericalError
from dlqg_cli.integrate import integrate_zoh, rk4_step
from dlqg_cli.models import LTI, TwoLink, TwoLinkParams
from dlqg_cli.optimize import OptimizeProblem, OptimizeResult, optimize
from dlqg_cli.blas import single_thread_blas
from dlqg_cli.optimize.engine import _Engine, _Request

IBM_X0 = [0.0, 0.0, 0.0, 0.0]
IBM_XF = [2.5, 0.0, 0.0, 0.0]
IBM_UMAX = [25.0, 9.0]
# The IBM 7535 time-optimal final time on 20 intervals, 10 RK4 steps each, found
# by this module (and by every start that converges); 7 digits (the paper: ~1.4 s, T ~70 ms).
IBM_TF20 = 1.403959


def ibm(N: int, **kw) -> OptimizeProblem:
    return OptimizeProblem(objective="time", x_initial=IBM_X0, x_final=IBM_XF, u_max=IBM_UMAX, segments=N, **kw)


@pytest.fixture(scope="module")
def robot() -> TwoLink:
    return TwoLink()


@pytest.fixture(scope="module")
def ibm_runs(robot) -> dict[int, OptimizeResult]:
    return {N: optimize(robot, ibm(N)) for N in (5, 10, 20)}


def double_integrator() -> LTI:
    return LTI([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]])


# --------------------------------------------------------------------------
# The paper's case
# --------------------------------------------------------------------------


def test_ibm_n20_reproduced_by_integrate_zoh(robot, ibm_runs):
    r = ibm_runs[20]
    assert r.converged, r.message
    x = integrate_zoh(robot.f, IBM_X0, r.u, r.t_samples, r.substeps)
    # the same arithmetic as the returned nodes: equal to round-off
    assert np.max(np.abs(x - r.x_nodes)) <= 1e-12
    # the brief's requirement; the solver reaches round-off (~1e-14)
    assert np.max(np.abs(x[-1] - np.array(IBM_XF))) <= 1e-8
    assert r.max_terminal_error <= 1e-10  # constraints converge to round-off, not to a solver tolerance
    assert np.all(np.abs(r.u) <= np.array(IBM_UMAX) * (1 + 1e-12))  # bounds are hard
    assert r.t_samples.shape == (21,) and r.u.shape == (20, 2) and r.x_nodes.shape == (201, 4)
    np.testing.assert_allclose(np.diff(r.t_samples), r.sample_time, rtol=1e-12)  # equidistant grid


def test_ibm_n20_final_time_and_sample_time(ibm_runs):
    r = ibm_runs[20]
    # 7 digits: the KKT point is solved to round-off, so t_f is far better than 1e-7
    assert round(r.final_time, 6) == pytest.approx(IBM_TF20, abs=1e-12)
    assert abs(r.final_time - 1.4039593) < 1e-7
    # the paper's controller samples at about 70 ms (t_f / 20 = 70.198 ms)
    assert 0.069 < r.sample_time < 0.071


def test_ibm_n20_is_bang_bang(ibm_runs):
    r = ibm_runs[20]
    on = np.abs(r.u) >= np.array(IBM_UMAX) * (1 - 1e-6)  # 1e-6: "on the bound" up to the polish's round-off
    # time-optimal inputs are bang-bang: at most a switching interval or two lacks a saturated input
    assert on.any(axis=1).mean() >= 0.9
    assert on.mean() >= 0.85  # and most (input, interval) pairs are saturated


def test_nested_grids_never_slower(ibm_runs):
    t = [ibm_runs[N].final_time for N in (5, 10, 20)]
    # each grid contains the inputs of the coarser one (up to RK4's step-length change, ~1e-7,
    # far below the ~2e-2 gains), so a finer optimum may not be slower beyond solver round-off
    assert t[1] <= t[0] + 1e-9 and t[2] <= t[1] + 1e-9
    assert all(ibm_runs[N].converged for N in (5, 10, 20))


def test_starts_are_recorded(ibm_runs):
    r = ibm_runs[20]
    kinds = [s.kind for s in r.starts]
    # the first start converges alone on the coarse grid, so the others are not run
    assert kinds[0] == "bang-bang" and r.starts[0].converged and r.starts[0].segments == 5
    assert "bang-bang-mirrored" not in kinds
    assert any(s.converged and s.segments == 20 for s in r.starts)
    for s in r.starts:
        d = s.as_dict()
        assert {"kind", "t_f", "converged", "iterations"} <= set(d)


def test_progress_is_reported(robot):
    events = []
    r = optimize(robot, ibm(5, starts=1), progress=events.append)
    assert r.converged
    assert events and all(isinstance(e, dict) for e in events)
    assert {"start", "iteration", "t_f", "violation"} <= set(events[-1])


# --------------------------------------------------------------------------
# Analytic cases
# --------------------------------------------------------------------------


@pytest.mark.parametrize("N", [2, 4, 10])
def test_double_integrator_time_optimal_even_N(N):
    a, d = 2.0, 1.5
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[d, 0.0], u_max=[a], segments=N)
    r = optimize(double_integrator(), P)
    assert r.converged, r.message
    # RK4 is exact for the double integrator and the bang-bang switch sits on a sample
    # instant for even N, so only round-off separates t_f from 2 sqrt(d/a)
    assert abs(r.final_time - 2.0 * math.sqrt(d / a)) <= 1e-10
    np.testing.assert_allclose(r.u[:, 0], np.where(np.arange(N) < N // 2, a, -a), atol=1e-9)  # polish round-off


def test_double_integrator_odd_N_is_slower():
    a, d = 1.0, 1.0
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[d, 0.0], u_max=[a], segments=5)
    r = optimize(double_integrator(), P)
    assert r.converged
    # the switch cannot fall on a sample instant: strictly slower (by a margin >> round-off)
    assert r.final_time > 2.0 * math.sqrt(d / a) + 1e-3


def test_state_bounds_hold_at_every_node():
    a, d, vmax = 1.0, 4.0, 1.0
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[d, 0.0], u_max=[a], segments=12,
                        x_min=[-np.inf, -vmax], x_max=[np.inf, vmax])
    r = optimize(double_integrator(), P)
    assert r.converged, r.message
    v = r.x_nodes[:, 1]
    assert v.max() <= vmax + 1e-9 and v.min() >= -vmax - 1e-9  # inequality round-off of the polish
    # piecewise-constant inputs cannot beat the continuous bang-coast-bang time d/vmax + vmax/a
    t_cont = d / vmax + vmax / a
    assert r.final_time >= t_cont - 1e-9
    assert r.final_time <= 1.05 * t_cont  # and 12 intervals come close to it


@pytest.mark.slow
def test_state_bounds_ibm(robot):
    vmax = 2.5
    free = optimize(robot, ibm(10, starts=1))
    r = optimize(robot, ibm(10, starts=1, x_min=[-np.inf, -np.inf, -vmax, -np.inf],
                            x_max=[np.inf, np.inf, vmax, np.inf]))
    assert np.abs(free.x_nodes[:, 2]).max() > vmax  # the bound binds
    assert r.converged, r.message
    assert np.abs(r.x_nodes[:, 2]).max() <= vmax + 1e-9  # inequality round-off
    assert r.final_time > free.final_time


# --------------------------------------------------------------------------
# Fixed sample time
# --------------------------------------------------------------------------


def test_fixed_sample_time_least_N_double_integrator():
    a, d, T = 2.0, 1.0, 0.1
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[d, 0.0], u_max=[a], sample_time=T)
    r = optimize(double_integrator(), P)
    t_star = 2.0 * math.sqrt(d / a)  # 1.414...; the least time of any input, piecewise constant or not
    N = r.segments
    assert (N - 1) * T < t_star  # so N-1 intervals of T cannot reach the target ...
    cert = r.info["fixed_sample_time"]
    assert cert["infeasible_below"] == N - 1 and cert["tested"][N - 1] is False  # ... and the search found so
    assert r.converged and r.max_terminal_error <= 1e-10
    assert r.sample_time == pytest.approx(T, rel=1e-12)
    # least energy: an interior (non-bang-bang) input, well inside the bounds somewhere
    assert np.abs(r.u).min() < 0.99 * a
    assert r.objective == pytest.approx(np.sum(r.u**2) * T, rel=1e-12)


@pytest.mark.slow
def test_fixed_sample_time_ibm(robot, ibm_runs):
    T = 0.07
    P = OptimizeProblem(objective="time", x_initial=IBM_X0, x_final=IBM_XF, u_max=IBM_UMAX, sample_time=T)
    r = optimize(robot, P)
    # t_f*(20) = 1.40396 > 20 T = 1.4: twenty 70 ms intervals are too few, 21 are enough
    assert ibm_runs[20].final_time > 20 * T
    assert r.segments == 21
    assert r.info["fixed_sample_time"]["tested"][20] is False
    assert r.converged and r.max_terminal_error <= 1e-8


def test_fixed_sample_time_unreachable_within_max_segments():
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[100.0, 0.0], u_max=[1.0],
                        sample_time=0.1, max_segments=30)
    with pytest.raises(NumericalError, match="x_final unreachable with sample_time") as err:
        optimize(double_integrator(), P)
    # the estimate it quotes is said to be the coarse grid's: there t_f exceeds the continuous optimum,
    # 2 sqrt(100) = 20 s (bang-bang), by at most a few percent (a switch time off the 5-interval grid)
    match = re.search(r"time-optimal final time on (\d+) intervals is ([0-9.]+) s", str(err.value))
    assert match, str(err.value)
    assert 20.0 - 1e-6 <= float(match.group(2)) <= 20.0 * 1.1


# --------------------------------------------------------------------------
# Quadratic cost at a fixed final time
# --------------------------------------------------------------------------


def _rk4_lq_reference(A, B, Q, R, F, x0, xT, T_f, N, s, terminal):
    """The discrete LQ problem the optimiser solves, built independently.

    The cost Psi + int L is the RK4 quadrature of the augmented state, computed
    with the shared integrate_zoh; for a linear plant it is exactly quadratic in
    u, so three evaluations per pair of inputs identify it, and the minimiser is
    one linear (KKT) solve."""
    n, m = B.shape

    def f_aug(x, u, t):
        xs = x[..., :n]
        L = np.einsum("...i,ij,...j->...", xs, Q, xs) + np.einsum("...i,ij,...j->...", u, R, u)
        return np.concatenate([xs @ A.T + u @ B.T, L[..., None]], axis=-1)

    ts = np.linspace(0.0, T_f, N + 1)
    x0a = np.concatenate([x0, [0.0]])

    def final(u):
        xe = integrate_zoh(f_aug, x0a, u.reshape(N, m), ts, s)[-1]
        e = xe[:n] - xT
        return xe[:n], e @ F @ e + xe[n]

    k = N * m
    x_free, J0 = final(np.zeros(k))
    E = np.eye(k)
    G = np.stack([final(E[i])[0] - x_free for i in range(k)], axis=1)
    Ji = np.array([final(E[i])[1] for i in range(k)])
    Jm = np.array([final(-E[i])[1] for i in range(k)])
    H = np.diag((Ji + Jm - 2 * J0) / 2.0)
    for i in range(k):
        for j in range(i + 1, k):
            Jij = final(E[i] + E[j])[1]
            H[i, j] = H[j, i] = (Jij - Ji[i] - Ji[j] + J0) / 2.0
    b = (Ji - Jm) / 2.0
    if not terminal:
        return np.linalg.solve(2 * H, -b)
    K = np.block([[2 * H, G.T], [G, np.zeros((n, n))]])
    sol = np.linalg.solve(K, np.concatenate([-b, xT - x_free]))
    return sol[:k]


def _vanloan_lq(A, B, Q, R, F, x0, xT, T_f, N):
    """The exact continuous-time cost of a zero-order-hold input (Van Loan), minimised."""
    n, m = B.shape
    T = T_f / N
    # xi = (x, u) with u held: d xi/dt = Ah xi; the interval cost int xi' W xi dt is
    # F22' F12 of exp([[-Ah', W], [0, Ah]] T) (Van Loan 1978), and F22 = exp(Ah T)
    Z = np.zeros
    Ah = np.block([[A, B], [Z((m, n)), Z((m, m))]])
    W = np.block([[Q, Z((n, m))], [Z((m, n)), R]])
    E = expm(np.block([[-Ah.T, W], [Z((n + m, n + m)), Ah]]) * T)
    F12, F22 = E[: n + m, n + m:], E[n + m:, n + m:]
    M = F22.T @ F12
    Qk, Mk, Rk = M[:n, :n], M[:n, n:], M[n:, n:]
    Phi, Gam = F22[:n, :n], F22[:n, n:]
    # stack the affine map u -> (x_0..x_N) and minimise the exact quadratic
    k = N * m
    Sx = np.zeros((N + 1, n, k))
    c = np.zeros((N + 1, n))
    c[0] = x0
    for j in range(N):
        c[j + 1] = Phi @ c[j]
        Sx[j + 1] = Phi @ Sx[j]
        Sx[j + 1][:, j * m:(j + 1) * m] += Gam
    H = np.zeros((k, k))
    b = np.zeros(k)
    for j in range(N):
        Ej = np.zeros((m, k))
        Ej[:, j * m:(j + 1) * m] = np.eye(m)
        H += Sx[j].T @ Qk @ Sx[j] + Sx[j].T @ Mk @ Ej + Ej.T @ Mk.T @ Sx[j] + Ej.T @ Rk @ Ej
        b += Sx[j].T @ Qk @ c[j] + Ej.T @ Mk.T @ c[j]
    H += Sx[N].T @ F @ Sx[N]
    b += Sx[N].T @ F @ (c[N] - xT)
    return np.linalg.solve(H, -b)


def test_quadratic_matches_independent_discrete_lq():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    Q, R, F = np.diag([1.0, 0.1]), np.array([[0.5]]), np.diag([10.0, 10.0])
    x0, xT, T_f, N, s = np.array([0.0, 0.0]), np.array([1.0, 0.0]), 2.0, 10, 10
    P = OptimizeProblem(objective="quadratic", x_initial=x0, x_final=xT, u_max=[np.inf], segments=N,
                        final_time=T_f, Qx=Q, Ru=R, Fx=F, x_ref=[0.0, 0.0])
    r = optimize(LTI(A, B), P)
    assert r.converged, r.message
    u_ref = _rk4_lq_reference(A, B, Q, R, F, x0, xT, T_f, N, s, terminal=False)
    # the same discrete problem solved by one linear solve: agreement to solver round-off
    np.testing.assert_allclose(r.u[:, 0], u_ref, rtol=0, atol=1e-8)
    # and the exact continuous cost of a ZOH input (Van Loan) gives nearly the same input:
    # RK4's quadrature error is O(h^4) with h = 0.02
    u_exact = _vanloan_lq(A, B, Q, R, F, x0, xT, T_f, N)
    np.testing.assert_allclose(r.u[:, 0], u_exact, rtol=0, atol=1e-5)


def test_quadratic_with_terminal_constraint():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    Q, R = np.diag([1.0, 0.1]), np.array([[0.5]])
    x0, xT, T_f, N, s = np.array([0.0, 0.0]), np.array([1.0, 0.0]), 2.0, 10, 10
    P = OptimizeProblem(objective="quadratic", x_initial=x0, x_final=xT, u_max=[np.inf], segments=N,
                        final_time=T_f, Qx=Q, Ru=R, terminal_constraint=True, x_ref=[0.0, 0.0])
    r = optimize(LTI(A, B), P)
    assert r.converged, r.message
    assert r.max_terminal_error <= 1e-10  # an equality solved to round-off
    u_ref = _rk4_lq_reference(A, B, Q, R, np.zeros((2, 2)), x0, xT, T_f, N, s, terminal=True)
    np.testing.assert_allclose(r.u[:, 0], u_ref, rtol=0, atol=1e-8)  # solver round-off


def test_quadratic_terminal_constraint_unreachable():
    P = OptimizeProblem(objective="quadratic", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[0.2],
                        segments=10, final_time=2.0, Qx=[1.0, 0.1], Ru=[[0.5]], terminal_constraint=True)
    with pytest.raises(NumericalError, match=r"x_final unreachable in final_time 2 s: terminal error .* in x1"):
        optimize(double_integrator(), P)


def test_quadratic_nonlinear_with_bounds(robot):
    P = OptimizeProblem(objective="quadratic", x_initial=IBM_X0, x_final=IBM_XF, u_max=IBM_UMAX, segments=15,
                        final_time=2.0, Qx=[1.0, 1.0, 0.1, 0.1], Ru=[0.01, 0.01], Fx=[10, 10, 1, 1],
                        x_ref=IBM_XF)
    r = optimize(robot, P)
    assert r.converged, r.message
    assert np.all(np.abs(r.u) <= np.array(IBM_UMAX) * (1 + 1e-12))  # bounds are hard


# --------------------------------------------------------------------------
# Exact derivatives and the RK4 map
# --------------------------------------------------------------------------


def _rk4_final(f, x0, U, h, s):
    x = np.asarray(x0, dtype=complex)
    for k in range(U.shape[0]):
        for _ in range(s):
            x = rk4_step(f, x, U[k], 0.0, h)
    return x


def test_gradients_match_complex_step(robot):
    N, s = 6, 10
    rng = np.random.default_rng(3)
    U = rng.uniform(-1, 1, (N, 2)) * np.array(IBM_UMAX)
    h = 0.9 / (N * s)
    eng = _Engine(robot, np.zeros(4), s)
    ev = eng.evaluate([_Request(U, h, jac=True, nodes=True)])[0]
    G = np.zeros((4, N * 2 + 1))
    cs = 1e-30  # complex step: no cancellation, so the reference is exact to round-off
    for i in range(N * 2):
        Uc = U.astype(complex)
        Uc.flat[i] += 1j * cs
        G[:, i] = _rk4_final(robot.f, np.zeros(4), Uc, h, s).imag / cs
    G[:, -1] = _rk4_final(robot.f, np.zeros(4), U.astype(complex), h + 1j * cs, s).imag / cs
    # the final state's sensitivities without node sensitivities come from a backward sweep
    ev_end = eng.evaluate([_Request(U, h, jac=True)])[0]
    assert ev_end.S_nodes is None
    # exact derivatives of the discrete map: agreement to round-off relative to their size
    for S_end in (ev.S_end, ev_end.S_end, ev.S_nodes[-1]):
        assert np.max(np.abs(S_end - G)) <= 1e-11 * np.max(np.abs(G))


def test_gradients_time_varying_model():
    class TV(LTI):
        def f(self, x, u, t):
            return np.asarray(x) @ self.A.T + (1.0 + 0.3 * np.sin(2.0 * t)) * (np.asarray(u) @ self.B.T)

        def dfdu(self, x, u, t):
            return (1.0 + 0.3 * np.sin(2.0 * t)) * super().dfdu(x, u, t)

    model = TV([[0.0, 1.0], [-1.0, -0.2]], [[0.0], [1.0]])
    N, s = 4, 5
    U = np.array([[1.0], [-0.5], [0.3], [0.8]])
    h = 0.1
    eng = _Engine(model, np.array([0.2, 0.0]), s)
    assert not eng.time_invariant
    ev = eng.evaluate([_Request(U, h, jac=True)])[0]
    ts = np.arange(N + 1) * (s * h)
    assert np.max(np.abs(ev.nodes - integrate_zoh(model.f, [0.2, 0.0], U, ts, s))) <= 1e-14  # same arithmetic
    eps = 1e-6
    for i in range(N):
        Up, Um = U.copy(), U.copy()
        Up[i, 0] += eps
        Um[i, 0] -= eps
        fd = (integrate_zoh(model.f, [0.2, 0], Up, ts, s)[-1] - integrate_zoh(model.f, [0.2, 0], Um, ts, s)[-1]) / (2 * eps)
        assert np.max(np.abs(fd - ev.S_end[:, i])) <= 1e-9  # central differences, O(eps^2) + round-off/eps
    hp, hm = h + eps, h - eps
    fd = (integrate_zoh(model.f, [0.2, 0], U, np.arange(N + 1) * s * hp, s)[-1]
          - integrate_zoh(model.f, [0.2, 0], U, np.arange(N + 1) * s * hm, s)[-1]) / (2 * eps)
    # the step length also moves the stage times; df/dt is by central differences there (1e-6 step)
    assert np.max(np.abs(fd - ev.S_end[:, -1])) <= 1e-7


def test_compiled_rk4_map_reproduces_integrate_zoh(robot):
    N, s = 20, 10
    rng = np.random.default_rng(7)
    U = np.clip(rng.normal(0, 0.5, (N, 2)), -1, 1) * np.array(IBM_UMAX)
    h = 1.4 / (N * s)
    eng = _Engine(robot, np.zeros(4), s)
    assert eng.stats["compiled"]  # the robot's numba kernel integrates it
    ev = eng.evaluate([_Request(U, h)])[0]
    x = integrate_zoh(robot.f, np.zeros(4), U, np.arange(N + 1) * (s * h), s)
    # the same RK4 operations in the same order; the compiled and numpy right-hand sides
    # differ by a few ulps per call, carried through 200 steps
    assert np.max(np.abs(ev.nodes - x)) <= 1e-13 * np.max(np.abs(x))
    # a subclass may redefine f: it is integrated by the numpy path
    assert not _Engine(type("Sub", (type(robot),), {})(), np.zeros(4), s).stats["compiled"]


def test_numpy_engine_on_python_floats_gives_the_compiled_bits():
    # a small built-in plant's members are integrated one by one on Python floats with libm's
    # functions, as the compiled loop: the same nodes, stages and slopes, whatever the batch
    # (here with gravity and Coulomb friction, whose tanh numpy's arrays round otherwise), and
    # an overflowing member the same NaNs; numpy's RK4 on arrays agrees to round-off
    N, s = 20, 10
    robot = TwoLink(TwoLinkParams(gravity=9.81, coulomb=(1.5, 0.7), viscous=(0.4, 0.2)))
    rng = np.random.default_rng(11)
    U = [np.clip(rng.normal(0, 0.5, (N, 2)), -1, 1) * np.array(IBM_UMAX) for _ in range(9)]
    requests = [_Request(Ui, 1.4 / (N * s)) for Ui in U] + [_Request(U[0] * 1e3, 50.0)]
    floats = _Engine(robot, np.zeros(4), s, steps=N * s)
    compiled = _Engine(robot, np.zeros(4), s)
    arrays = _Engine(robot, np.zeros(4), s, steps=N * s)
    arrays._f_floats = None
    assert floats._f_floats is not None and not floats.stats["compiled"] and compiled.stats["compiled"]
    with np.errstate(all="ignore"):
        batch = floats.evaluate(requests)
        alone = [floats.evaluate([r])[0] for r in requests]
        by_loop = compiled.evaluate(requests)
        on_arrays = arrays.evaluate(requests[:-1])
    for e, a, c in zip(batch, alone, by_loop):
        for name in ("nodes", "stages", "ks"):
            assert np.array_equal(getattr(e, name), getattr(a, name), equal_nan=True), name
            assert np.array_equal(getattr(e, name), getattr(c, name), equal_nan=True), name
    assert not np.all(np.isfinite(batch[-1].nodes)) and np.isfinite(batch[-1].nodes[1]).all()
    for e, r in zip(batch, on_arrays):
        np.testing.assert_allclose(e.nodes, r.nodes, rtol=1e-12, atol=1e-12)
    # a subclass may redefine f: neither the floats nor the compiled kernels integrate it
    sub = _Engine(type("Sub", (TwoLink,), {})(), np.zeros(4), s, steps=N * s)
    assert sub._f_floats is None and not sub.stats["compiled"]


def test_which_models_and_lengths_skip_the_compiled_loop():
    # numba's start-up is repaid above 250 RK4 steps, and on floats only a small plant is cheap
    from dlqg_cli.optimize.engine import _COMPILE_ABOVE_STEPS, _compiled_kernels

    assert _COMPILE_ABOVE_STEPS == 250
    assert _compiled_kernels(TwoLink(), 250) is None and _compiled_kernels(TwoLink(), 251) is not None
    assert _compiled_kernels(TwoLink(), None) is not None  # a search over N: as many as it takes
    assert _compiled_kernels(LTI(np.zeros((2, 2)), np.ones((2, 1))), 100) is None
    assert _compiled_kernels(LTI(np.eye(8), np.ones((8, 4))), 100) is not None  # 96 terms a point


def test_short_solves_integrate_with_numpy_and_give_the_compiled_bits(monkeypatch):
    # up to 250 RK4 steps a trajectory the robot is integrated by numpy (numba's start-up would
    # cost more than its loop saves); both engines compute the states with libm's functions and
    # the Jacobians with the same numpy code, so the optimum is the same to the bit
    import dlqg_cli.optimize.engine as engine

    short = optimize(TwoLink(), ibm(20))
    assert not short.info["engine"]["compiled"]
    monkeypatch.setattr(engine, "_COMPILE_ABOVE_STEPS", 0)
    compiled = optimize(TwoLink(), ibm(20))
    assert compiled.info["engine"]["compiled"] and short.converged and compiled.converged
    assert np.array_equal(short.u, compiled.u) and short.final_time == compiled.final_time
    # and a longer trajectory is compiled again
    monkeypatch.undo()
    assert optimize(TwoLink(), ibm(30)).info["engine"]["compiled"]


def _dense_bounded_fit(D, g, upper, lower, lo_b):
    """The misfit of one bounded least-squares solve with every active bound as a unit column."""
    from scipy.optimize import lsq_linear

    cols, lo = [D], list(lo_b)
    for mask, sign in ((upper, -1.0), (lower, 1.0)):
        idx = np.flatnonzero(mask)
        E = np.zeros((g.size, idx.size))
        E[idx, np.arange(idx.size)] = sign
        cols.append(E)
        lo += [0.0] * idx.size
    M = np.concatenate(cols, axis=1)
    res = lsq_linear(M, g, bounds=(np.array(lo), np.full(len(lo), np.inf)), method="bvls", tol=1e-14,
                     lsmr_tol=None)
    return g - M @ res.x


@pytest.mark.parametrize("seed", range(8))
def test_kkt_certificate_equals_one_dense_bounded_fit(seed):
    # the certificate eliminates the bound multipliers in closed form; a second method, one
    # dense bounded least-squares solve over every multiplier, must leave the same misfit
    from dlqg_cli.optimize.kkt import _reduced_fit

    rng = np.random.default_rng(seed)
    nz, ne, ni = 24, 3, 2
    D = rng.standard_normal((nz, ne + ni))
    g = rng.standard_normal(nz)
    upper = rng.random(nz) < 0.4
    lower = ~upper & (rng.random(nz) < 0.5)
    lo_b = np.array([-np.inf] * ne + [0.0] * ni)
    r = _reduced_fit(D, g, upper, lower, lo_b)
    # the fitted values are unique (strictly convex in them); BVLS stops at 1e-14 on O(1) data
    np.testing.assert_allclose(r, _dense_bounded_fit(D, g, upper, lower, lo_b), atol=1e-9)


# --------------------------------------------------------------------------
# Bad problem definitions
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, key",
    [
        (dict(x_final=[2.5, 0.0, 0.0]), "trajectory.x_final"),
        (dict(u_max=[25.0, 0.0]), "trajectory.u_max"),
        (dict(u_max=[25.0, -9.0]), "trajectory.u_max"),
        (dict(segments=0), "trajectory.segments"),
        (dict(segments=20, sample_time=0.07), "trajectory.segments"),
        (dict(segments=None), "trajectory.segments"),
        (dict(x_initial=[0.0, 0.0]), "trajectory.x_initial"),
        (dict(objective="fastest"), "trajectory.objective"),
        (dict(final_time=2.0), "trajectory.final_time"),
    ],
)
def test_bad_definitions_raise_config_error(robot, kwargs, key):
    base = dict(objective="time", x_initial=IBM_X0, x_final=IBM_XF, u_max=IBM_UMAX, segments=20)
    base.update(kwargs)
    P = OptimizeProblem(**base)
    with pytest.raises(ConfigError) as info:
        optimize(robot, P)
    assert info.value.key == key
    assert key in str(info.value)


def test_quadratic_definition_errors():
    base = dict(objective="quadratic", x_initial=[0.0, 0.0], u_max=[1.0], segments=10, final_time=2.0)
    with pytest.raises(ConfigError) as info:
        OptimizeProblem(**{**base, "terminal_constraint": True}).validate(2, 1)
    assert info.value.key == "trajectory.x_final"
    with pytest.raises(ConfigError) as info:
        OptimizeProblem(**{**base, "segments": None, "sample_time": 0.3}).validate(2, 1)
    assert info.value.key == "trajectory.sample_time"  # 2.0 is not a whole number of 0.3 s
    with pytest.raises(ConfigError) as info:
        OptimizeProblem(**{**base, "Qx": [[1.0, 2.0], [0.0, 1.0]]}).validate(2, 1)
    assert info.value.key == "trajectory.Qx"
    with pytest.raises(ConfigError) as info:
        OptimizeProblem(**{**base, "x_min": [0.0, 0.0], "x_max": [1.0, -1.0]}).validate(2, 1)
    assert info.value.key == "trajectory.x_min"


def test_validate_section_prefix():
    P = OptimizeProblem(objective="time", x_initial=[0.0], x_final=[1.0, 0.0], u_max=[1.0], segments=3)
    with pytest.raises(ConfigError) as info:
        P.validate(2, 1, section="ideal")
    assert info.value.key == "ideal.x_initial"


def test_unreachable_on_too_few_intervals():
    # one held input cannot bring a double integrator from rest to rest elsewhere
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[1.0, 0.0], u_max=[1.0], segments=1)
    with pytest.raises(NumericalError, match=r"x_final unreachable with segments = 1: .*terminal error"):
        optimize(double_integrator(), P)


def test_blas_thread_count_restored():
    from threadpoolctl import threadpool_info

    before = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    with single_thread_blas():
        assert all(p["num_threads"] == 1 for p in threadpool_info() if p["user_api"] == "blas")
    assert [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"] == before


def test_fixed_sample_time_with_velocity_bound():
    # bang-coast-bang: accelerate 1 s, coast 3 s at the velocity bound, brake 1 s: 5 s in
    # continuous time, and both switches fall on a 0.25 s grid, so 20 intervals suffice, 19 do not
    P = OptimizeProblem(objective="time", x_initial=[0.0, 0.0], x_final=[4.0, 0.0], u_max=[1.0],
                        sample_time=0.25, x_min=[-np.inf, -1.0], x_max=[np.inf, 1.0])
    r = optimize(double_integrator(), P)
    assert r.converged and r.segments == 20
    assert r.info["fixed_sample_time"]["tested"][19] is False
    assert np.abs(r.x_nodes[:, 1]).max() <= 1.0 + 1e-9  # inequality round-off
