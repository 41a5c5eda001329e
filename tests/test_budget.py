"""Up-front size checks (budget.py): refuse, before any work, what cannot fit.

The estimates are lower bounds: checked here against the peak memory numpy
really allocates (tracemalloc sees numpy's buffers), so refusing on them never
refuses a stage that would have fitted.
"""

from __future__ import annotations

import tracemalloc

import pytest
from typer.testing import CliRunner

from dlqg_cli.budget import estimate_optimize, estimate_simulate
from dlqg_cli.cli import app

runner = CliRunner()
LTI = "configs/lti_double_integrator.toml"
IBM = "configs/ibm7535_angles.toml"
# a fixed limit, so the outcome does not depend on the test machine's memory
LIMIT = ["--set", "budget.max_memory_gib=16"]


@pytest.fixture
def no_work(monkeypatch):
    import dlqg_cli.optimize
    import dlqg_cli.simulate

    def boom(*a, **k):
        raise AssertionError("work started before the budget was checked")

    monkeypatch.setattr(dlqg_cli.optimize, "optimize", boom)
    monkeypatch.setattr(dlqg_cli.simulate, "simulate", boom)


@pytest.mark.parametrize("args, key, what", [
    (["--set", "trajectory.segments=100000"], "trajectory.segments", "GiB"),
    (["--set", "trajectory.segments=1000000"], "trajectory.segments", "GiB"),
    (["--set", "trajectory.starts=1000000"], "trajectory.starts", "GiB"),
    (["--set", "trajectory.substeps=1000000000"], "trajectory.substeps", "GiB"),
    (["--set", "simulation.noise_substeps=1000000000"], "simulation.noise_substeps", "GiB"),
    (["--runs", "1000000000"], "simulation.runs", "GiB"),
    (["--set", "simulation.runs=1000000000"], "simulation.runs", "GiB"),
])
def test_run_refuses_what_cannot_fit_naming_the_key(no_work, tmp_path, args, key, what):
    r = runner.invoke(app, ["run", IBM, "-o", str(tmp_path / "r"), *LIMIT, *args])
    assert r.exit_code == 2, r.output
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and key in line, line
    # memory, or (the compiled engine holds no noise buffer) time
    assert ("would need at least" in line and what in line and "16 GiB of budget.max_memory_gib" in line
            or "would take at least" in line), line
    assert not (tmp_path / "r").exists() and list(tmp_path.iterdir()) == []


def test_time_budget_is_refused_naming_the_key(no_work, tmp_path):
    r = runner.invoke(app, ["optimize", IBM, "-o", str(tmp_path / "t.h5"), "--set", "trajectory.starts=1000000",
                            "--set", "budget.max_memory_gib=1000"])
    assert r.exit_code == 2 and "trajectory.starts" in r.stderr and "would take at least" in r.stderr, r.output
    assert "budget.max_seconds = 3600" in r.stderr


@pytest.mark.slow
def test_each_stage_checks_its_own_budget(tmp_path):
    d = tmp_path
    for args in (["optimize", LTI, "-o", str(d / "t.h5")], ["linearize", LTI, str(d / "t.h5"), "-o", str(d / "l.h5")],
                 ["design", LTI, str(d / "l.h5"), "-o", str(d / "c.h5")]):
        assert runner.invoke(app, args).exit_code == 0
    r = runner.invoke(app, ["simulate", LTI, str(d / "c.h5"), "-o", str(d / "s.h5"), "--runs", "1000000000", *LIMIT])
    assert r.exit_code == 2 and "simulation.runs" in r.stderr and not (d / "s.h5").exists(), r.output
    r = runner.invoke(app, ["simulate", LTI, str(d / "c.h5"), "-o", str(d / "s.h5"), "--set",
                            "budget.max_seconds=1e-9"])
    assert r.exit_code == 2 and "would take at least" in r.stderr, r.output
    for stage, art in (("linearize", "t.h5"), ("design", "l.h5")):
        r = runner.invoke(app, [stage, LTI, str(d / art), "-o", str(d / "x.h5"), "--set", "budget.max_memory_gib=1e-9"])
        assert r.exit_code == 2 and f"{stage} would need at least" in r.stderr, r.output


def _peak(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.slow
def test_estimates_are_lower_bounds_of_what_is_really_allocated():
    from dlqg_cli.config import load_config
    from dlqg_cli.optimize import optimize
    from dlqg_cli.pipeline import optimize_problem

    cfg = load_config(LTI, ["trajectory.segments=60", "trajectory.starts=2"])
    peak = _peak(lambda: optimize(cfg.design_model(), optimize_problem(cfg)))
    est = estimate_optimize(60, 10, 2, 2, 1, bounds=False)
    # measured ratio 0.13: a lower bound, within a factor 20 of the truth. If optimize's arrays
    # change, budget.estimate_optimize must follow them (it refuses what would surely not fit).
    assert peak / 20 <= est.memory <= peak, ("update budget.estimate_optimize", est.memory, peak)

    import numpy as np

    from dlqg_cli.simulate import Compensator, Uncertainty, simulate

    N, s, n = 20, 10, 2
    t = np.linspace(0, 2, N + 1)
    comp = Compensator(t_samples=t, substeps=s, u_nominal=np.zeros((N, 1)), x_nominal=np.zeros((N * s + 1, n)),
                       y_nominal=np.zeros((N, 1)), Phi=np.tile(np.eye(n), (N, 1, 1)), Gamma=np.zeros((N, n, 1)),
                       C=np.tile([[1.0, 0.0]], (N, 1, 1)), L=np.zeros((N, 1, n)), H=np.zeros((N, n, 1)),
                       dxhat0=np.zeros(n))
    unc = Uncertainty(x0_mean=np.zeros(n), Sigma0=np.eye(n) * 1e-4, Xi=np.diag([0.0, 1e-2]), Theta=[[1e-4]])
    # the compiled engine draws the noise step by step: a fine noise grid costs it no memory
    cases = {"numpy": ((5000, 1), (640, 8)), "compiled": ((5000, 1), (640, 8), (64, 200))}
    for engine, sizes in cases.items():
        for runs, q in sizes:
            def run():
                return simulate(cfg.design_model(), comp, unc, np.eye(n), np.eye(1), np.eye(n), runs=runs, seed=0,
                                noise_substeps=q, engine=engine)

            run()  # compile first: numba's own allocations are not the simulation's
            peak = _peak(run)
            est = estimate_simulate(N, s, n, 1, 1, runs=runs, noise_substeps=q, chunk_size=None, store_runs=10,
                                    workers=1, compiled=engine == "compiled")
            # measured ratios 0.08-0.6: a lower bound, and not a vacuous one
            assert peak / 20 <= est.memory <= peak, ("update budget.estimate_simulate", engine, runs, q,
                                                     est.memory, peak)


def test_starts_are_budgeted_with_a_fixed_sample_time_too(no_work, tmp_path):
    r = runner.invoke(app, ["optimize", IBM, "-o", str(tmp_path / "t.h5"), "--set", "trajectory.segments=none",
                            "--set", "trajectory.sample_time=0.07", "--set", "trajectory.starts=10000000",
                            "--set", "budget.max_memory_gib=1000"])
    assert r.exit_code == 2 and "trajectory.starts" in r.stderr and "would take at least" in r.stderr, r.output


def test_the_jacobian_grid_is_budgeted_by_its_own_key(no_work, tmp_path):
    r = runner.invoke(app, ["run", LTI, "-o", str(tmp_path / "r"), *LIMIT, "--set", "linearize.substeps=100000000"])
    assert r.exit_code == 2 and "linearize.substeps" in r.stderr and "linearize would need" in r.stderr, r.output
