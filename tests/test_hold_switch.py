"""The switch to the hold law at t_N when the nominal misses x_final.

A quadratic objective with a soft terminal weight leaves the nominal short of
``x_final``: ``c = x0(t_N) - x_final`` is not zero. At the switch the
estimated state carries over (the deviation estimate gains ``c``), so the
held loop pulls the plant from ``x0(t_N)`` to ``x_final``; the cost
prediction (the moment propagation with ``dx_N`` shifted by ``c``), the
Monte-Carlo of both engines and the exported C must all agree on that.
Truth: the Monte-Carlo mean of the linear plant at tiny noise (the cost is
then almost all the deterministic pull, predicted exactly by Van Loan's
integrals), a brute-force moment propagation, and the simulation itself for
the C.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from dlqg_cli.artifacts import read_artifact
from dlqg_cli.config import load_config
from dlqg_cli.design import IntervalIntegrals, expected_cost_moments
from dlqg_cli.export import export_controller
from dlqg_cli.export.host import HostController
from dlqg_cli.export.reference import run_controller
from dlqg_cli.export.tables import read_controller
from dlqg_cli.hold import hold_from_artifact
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file, simulate_file

PLANT = """
[model]
kind = "lti"
A = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, -1.0]]
B = [[0.0], [0.0], [1.0]]

[output]
measured = ["x1", "x2"]

[trajectory]
objective = "quadratic"
x_initial = [0.0, 0.0, 0.0]
x_final = [1.0, 0.0, 0.0]
u_max = [5.0]
final_time = 2.0
segments = 10
Ru = [1.0]
Fx = [1.0, 1.0, 1.0]

[noise]
Sigma0 = [1e-7, 1e-7, 1e-7]
Xi = [0.0, 0.0, 1e-7]
Theta = [1e-7, 1e-7]

[cost]
Q0 = [1.0, 1.0, 1.0]
R0 = [0.1]
F0 = [1.0, 1.0, 1.0]

[design]
hold = true

[simulation]
runs = 512
store_runs = 8
"""
pytestmark = pytest.mark.slow  # the pipeline end to end, and Monte-Carlo
HOLD_TIME = 4.0  # s: 20 samples of 0.2 s, the pull from x0(t_N) to x_final settled


@pytest.fixture(scope="module")
def missed(tmp_path_factory):
    d = tmp_path_factory.mktemp("hold_switch")
    (d / "plant.toml").write_text(PLANT)
    cfg = load_config(d / "plant.toml")
    traj, _ = optimize_file(cfg, d / "t.h5")
    lin = linearize_file(cfg, traj, d / "l.h5")
    ctrl, _ = design_file(cfg, lin, d / "c.h5")
    return {"dir": d, "cfg": cfg, "controller": ctrl}


def test_the_soft_terminal_weight_misses_and_the_design_records_the_shift(missed):
    art = read_artifact(missed["controller"], "design")
    h = hold_from_artifact(art)
    miss = art["x_nominal"][-1] - np.array([1.0, 0.0, 0.0])
    assert np.linalg.norm(miss) > 0.05  # the case at issue: a nominal that stops short
    np.testing.assert_array_equal(h.estimate_shift, miss)
    with h5py.File(missed["controller"]) as f:
        assert "x0(t_N) - x_eq" in f["hold/estimate_shift"].attrs["description"]


def test_the_shifted_moment_propagation_is_the_moments_of_the_shifted_loop(missed):
    # brute force: the same loop written out with explicit (dx, e) moments, the shift applied to dx
    art = read_artifact(missed["controller"], "design")
    h, cfg = hold_from_artifact(art), missed["cfg"]
    N, J, n = art["L"].shape[0], 7, 3
    rep = lambda a: np.broadcast_to(a, (J,) + np.shape(a))  # noqa: E731
    ii = IntervalIntegrals(**{k: np.concatenate([art[k], rep(getattr(h, k))])
                              for k in ("Phi", "Gamma", "Qk", "Mk", "Rk", "Wk", "Vk")})
    L = np.concatenate([art["L"], np.broadcast_to(h.L, (J, 1, n))])
    H = np.concatenate([art["H"], np.broadcast_to(h.H, (J, n, 2))])
    C = np.concatenate([art["C"], np.broadcast_to(h.C, (J, 2, n))])
    got = expected_cost_moments(ii, L, H, C, cfg.noise.Theta, cfg.noise.Sigma0, art["dxhat0"], cfg.cost.F0,
                                estimate_shift=(N, h.estimate_shift))
    mu, e_mu = np.array(art["dxhat0"], dtype=float), np.zeros(n)
    Sdd = Sde = See = np.asarray(cfg.noise.Sigma0, dtype=float)
    total = 0.0
    for k in range(N + J):
        if k == N:
            c = h.estimate_shift
            Sdd = Sdd + np.outer(mu, c) + np.outer(c, mu) + np.outer(c, c)
            Sde = Sde + np.outer(c, e_mu)
            mu = mu + c
        # [dx; du] with du = -L (dx - e)
        Exx, Exe = Sdd, Sde
        Eee = See
        Edu = -L[k] @ (Exx - Exe.T)
        Eduu = L[k] @ (Exx - Exe - Exe.T + Eee) @ L[k].T
        total += (np.trace(ii.Qk[k] @ Exx) + 2 * np.trace(ii.Mk[k] @ Edu) + np.trace(ii.Rk[k] @ Eduu) + ii.Vk[k])
        A, G = ii.Phi[k] - ii.Gamma[k] @ L[k], ii.Gamma[k] @ L[k]
        E = ii.Phi[k] - H[k] @ C[k]
        W, V = ii.Wk[k], H[k] @ cfg.noise.Theta @ H[k].T
        Sdd, Sde, See = (A @ Sdd @ A.T + A @ Sde @ G.T + G @ Sde.T @ A.T + G @ See @ G.T + W,
                         A @ Sde @ E.T + G @ See @ E.T + W, E @ See @ E.T + W + V)
        mu, e_mu = A @ mu + G @ e_mu, E @ e_mu
    total += np.trace(cfg.cost.F0 @ Sdd)
    # two orders of the same sums of products of O(1) numbers: 1e-12 relative
    assert got.cost == pytest.approx(total, rel=1e-12)


@pytest.fixture(scope="module")
def simulated(missed):
    out = {}
    for engine in ("compiled", "numpy"):
        cfg = load_config(missed["dir"] / "plant.toml", [f"simulation.engine='{engine}'"])
        path, res = simulate_file(cfg, missed["controller"], missed["dir"] / f"s_{engine}.h5", hold_time=HOLD_TIME)
        out[engine] = (path, res)
    return out


def test_held_monte_carlo_matches_the_prediction_after_a_miss(simulated):
    path, res = simulated["compiled"]
    with h5py.File(path) as f:
        mean, se, pred, z = (float(f.attrs[k]) for k in ("mean_cost", "cost_standard_error", "predicted_cost",
                                                          "z_score"))
    # the deterministic pull from x0(t_N) is most of the cost; the trapezoid rule of the simulated cost has an
    # O(h^2) bias on it of 2.5e-5 relative (measured at 1e-10 noise), 0.4 standard errors at this noise
    assert abs(z) <= 3, (mean, se, pred, z)
    # the two engines run the same arithmetic per run (1e-10, as for every simulation)
    np.testing.assert_allclose(simulated["numpy"][1].cost, res.cost, rtol=1e-10, atol=0)
    np.testing.assert_allclose(simulated["numpy"][1].xhat, res.xhat, rtol=0, atol=1e-10)


def test_the_exported_controllers_shift_as_the_simulation_does(missed, simulated, tmp_path):
    _, res = simulated["compiled"]
    t = read_controller(missed["controller"])
    assert np.linalg.norm(t.hold.estimate_shift) > 0.05
    u_ref, _ = run_controller(t, res.y)
    # the numpy emulation of the C law and the simulation's compensator: 1e-12 relative, as in test_export.py
    assert np.max(np.abs(u_ref - res.u)) <= 1e-12 * np.max(np.abs(res.u))
    export_controller(missed["controller"], "c", tmp_path, name="miss")
    c = HostController(tmp_path, "miss", "double", 3, 1, 2)
    u_c, x_c = c.replay(res.y)
    assert np.max(np.abs(u_c - res.u)) <= 1e-12 * np.max(np.abs(res.u))
    mat = export_controller(missed["controller"], "mat", tmp_path).paths[0]
    import scipy.io

    assert np.array_equal(scipy.io.loadmat(mat)["hold_estimate_shift"].ravel(), t.hold.estimate_shift)
