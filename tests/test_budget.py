"""Up-front size checks (budget.py): refuse, before any work, what cannot fit.

Each stage's estimate lives beside its code (optimize/footprint.py, linearize.py,
design/footprint.py, simulate/footprint.py) and models the arrays it allocates: checked here against the
peak memory numpy really allocates (tracemalloc sees numpy's buffers), at a
small and a large size of every stage, within a factor 2.
"""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.optimize.footprint import estimate_optimize
from dlqg_cli.simulate.footprint import estimate_simulate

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
    (["--set", "trajectory.segments=300000"], "trajectory.segments", "GiB"),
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


HOLD_CFG = """
[model]
kind = "lti"
A = [[0.0, 1.0], [0.0, 0.0]]
B = [[0.0], [1.0]]

[output]
measured = ["x1"]

[trajectory]
objective = "hold"
x_initial = [0.0, 0.0]
u_max = [1.0]
segments = 2000
sample_time = 0.01

[noise]
Sigma0 = [1e-4, 1e-4]
Xi = [0.0, 1e-2]
Theta = [1e-4]

[cost]
Q0 = [1.0, 0.1]
R0 = [0.1]
F0 = [10.0, 1.0]

[design]
hold = true
"""


def _stage_peaks(monkeypatch, cfg, d, runs, hold_time=None):
    """(estimate, traced peak) of optimize, linearize, design and simulate run as the CLI runs them."""
    import dlqg_cli.budget as budget
    from dlqg_cli.pipeline import design_file, linearize_file, optimize_file, simulate_file

    seen = []
    check = budget.check_budget
    monkeypatch.setattr(budget, "check_budget", lambda est, *a, **k: (seen.append(est), check(est, *a, **k))[1])
    out = {}
    traj = _measure(out, seen, lambda: optimize_file(cfg, d / "t.h5")[0])
    lin = _measure(out, seen, lambda: linearize_file(cfg, traj, d / "l.h5"))
    ctrl = _measure(out, seen, lambda: design_file(cfg, lin, d / "c.h5")[0])
    simulate_file(cfg, ctrl, d / "s.h5", runs=64, hold_time=hold_time)  # numba compiles first: not the simulation's
    _measure(out, seen, lambda: simulate_file(cfg, ctrl, d / "s.h5", runs=runs, hold_time=hold_time))
    return out


def _measure(out, seen, fn):
    n = len(seen)
    result, peak = None, 0

    def run():
        nonlocal result
        result = fn()

    peak = _peak(run)
    est = seen[n]
    out[est.stage] = (est, peak)
    return result


def _within_two(stage, est, peak):
    # the estimate models the code's arrays: within a factor 2 of what it allocates, either way
    assert peak / 2 <= est.memory <= 2 * peak, (f"update estimate_{stage} beside {stage}'s code", est.memory, peak)


@pytest.mark.slow
@pytest.mark.parametrize("segments", [60, 4000])
def test_the_optimize_estimate_is_within_a_factor_two_of_its_peak(segments, tmp_path):
    from dlqg_cli.config import load_config
    from dlqg_cli.pipeline import optimize_file

    # numba loads first: a trajectory of more than 250 RK4 steps is integrated by the compiled loop
    optimize_file(load_config(LTI, ["trajectory.segments=30"]), tmp_path / "warm.h5")
    cfg = load_config(LTI, [f"trajectory.segments={segments}"])
    # the stage as the CLI runs it (config, model and artifact included), as the estimate counts it
    peak = _peak(lambda: optimize_file(cfg, tmp_path / "t.h5"))
    est = estimate_optimize(segments, 10, 3, 2, 1, bounds=False)
    _within_two("optimize", est, peak)


@pytest.mark.slow
@pytest.mark.parametrize("size", ["small", "large"])
def test_each_stage_estimate_is_within_a_factor_two_of_its_peak(monkeypatch, tmp_path, size):
    from dlqg_cli.config import load_config

    if size == "small":  # N = 10, the Jacobian grid 1610 points, 1000 runs of 100 steps
        cfg, runs, hold = load_config(LTI, ["design.hold=true"]), 1000, 1.0
    else:  # N = 2000 at rest: 320 001 grid points, 1000 runs of 20 000 steps
        (tmp_path / "big.toml").write_text(HOLD_CFG)
        cfg, runs, hold = load_config(tmp_path / "big.toml"), 1000, None
    out = _stage_peaks(monkeypatch, cfg, tmp_path, runs, hold)
    for stage in ("linearize", "design", "simulate"):
        _within_two(stage, *out[stage])


@pytest.mark.slow  # optimize, linearize and design first
def test_a_hold_time_beyond_the_budget_is_refused_naming_it(tmp_path):
    d = tmp_path
    sets = ["--set", "design.hold=true"]
    for args in (["optimize", LTI, "-o", str(d / "t.h5")], ["linearize", LTI, str(d / "t.h5"), "-o", str(d / "l.h5")],
                 ["design", LTI, str(d / "l.h5"), "-o", str(d / "c.h5")]):
        assert runner.invoke(app, [*args, *sets]).exit_code == 0
    for value in ("1e9", "1e300"):
        r = runner.invoke(app, ["simulate", LTI, str(d / "c.h5"), "-o", str(d / "s.h5"), "--hold-time", value,
                                *sets, *LIMIT])
        assert r.exit_code == 2, r.output
        line = r.stderr.strip()
        assert "\n" not in line and "--hold-time" in line and f"{float(value):g}" in line, line
        assert value == "1e300" or "16 GiB of budget.max_memory_gib" in line, line
        assert not (d / "s.h5").exists()


def test_starts_are_budgeted_with_a_fixed_sample_time_too(no_work, tmp_path):
    r = runner.invoke(app, ["optimize", IBM, "-o", str(tmp_path / "t.h5"), "--set", "trajectory.segments=none",
                            "--set", "trajectory.sample_time=0.07", "--set", "trajectory.starts=10000000",
                            "--set", "budget.max_memory_gib=1000"])
    assert r.exit_code == 2 and "trajectory.starts" in r.stderr and "would take at least" in r.stderr, r.output


def test_the_jacobian_grid_is_budgeted_by_its_own_key(no_work, tmp_path):
    r = runner.invoke(app, ["run", LTI, "-o", str(tmp_path / "r"), *LIMIT, "--set", "linearize.substeps=100000000"])
    assert r.exit_code == 2 and "linearize.substeps" in r.stderr and "linearize would need" in r.stderr, r.output


def test_budget_names_each_stage_estimate_without_importing_the_stages():
    # the estimates live beside their code; budget.py, light for the CLI, imports them when asked
    import subprocess
    import sys

    code = ("import sys, dlqg_cli.budget as b\n"
            "print(any(k in sys.modules for k in ('dlqg_cli.optimize', 'dlqg_cli.design', 'dlqg_cli.simulate',"
            " 'dlqg_cli.linearize', 'numpy')))\n"
            "import dlqg_cli.optimize.footprint as o, dlqg_cli.linearize as l, dlqg_cli.design.footprint as d, "
            "dlqg_cli.simulate.footprint as s\n"
            "print(b.estimate_optimize is o.estimate_optimize and b.estimate_linearize is l.estimate_linearize"
            " and b.estimate_design is d.estimate_design and b.estimate_simulate is s.estimate_simulate)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=Path(__file__).parent.parent)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["False", "True"]
