"""`dlqg run` replaces its results directory whole or not at all (rundir.staged_directory)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dlqg_cli.artifacts import read_artifact, temporary_name
from dlqg_cli.cli import app

runner = CliRunner()
LTI = "configs/lti_double_integrator.toml"


def _snapshot(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "results"
    r = runner.invoke(app, ["run", LTI, "-o", str(out), "--runs", "64"])
    assert r.exit_code == 0, r.output
    return out


@pytest.mark.slow
def test_provenance_names_the_final_directory_not_the_temporary(done):
    lin = read_artifact(done / "linear.h5", "linearize")
    assert lin.attrs["input_paths"] == [str(done / "trajectory.h5")]
    assert sorted(p.name for p in done.parent.iterdir()) == ["results"]  # no temporary beside it


@pytest.mark.parametrize("failure", [KeyboardInterrupt, "numerical"])
def test_a_failed_run_leaves_the_previous_results_untouched(done, monkeypatch, failure):
    import dlqg_cli.stages.simulation as stage
    from dlqg_cli.errors import NumericalError

    before = _snapshot(done)
    real = stage.simulate

    def fail_open_loop(*a, open_loop=False, **k):
        if open_loop:  # the last artifact: trajectory, linear, controller, simulation are new by now
            raise KeyboardInterrupt if failure is KeyboardInterrupt else NumericalError("simulated failure")
        return real(*a, open_loop=open_loop, **k)

    monkeypatch.setattr(stage, "simulate", fail_open_loop)
    r = runner.invoke(app, ["run", LTI, "-o", str(done), "--runs", "64", "--seed", "7"])
    assert r.exit_code == (130 if failure is KeyboardInterrupt else 1), r.output
    assert _snapshot(done) == before  # nothing mixed: not one file of the failed run
    assert sorted(p.name for p in done.parent.iterdir()) == ["results"]  # nothing left beside it


@pytest.mark.slow
def test_a_successful_rerun_replaces_every_file(done, tmp_path):
    copy = tmp_path / "results"
    copy.mkdir()
    for name, data in _snapshot(done).items():
        (copy / name).write_bytes(data)
    before = _snapshot(copy)
    r = runner.invoke(app, ["run", LTI, "-o", str(copy), "--runs", "64", "--seed", "3"])
    assert r.exit_code == 0, r.output
    after = _snapshot(copy)
    assert after.keys() == before.keys()
    assert after["simulation.h5"] != before["simulation.h5"] and after["summary.md"] != before["summary.md"]


def test_directory_with_foreign_files_or_the_config_is_refused_before_work(tmp_path, monkeypatch):
    import dlqg_cli.optimize

    monkeypatch.setattr(dlqg_cli.optimize, "optimize", lambda *a, **k: pytest.fail("work started"))
    out = tmp_path / "mine"
    out.mkdir()
    (out / "notes.txt").write_text("precious")
    r = runner.invoke(app, ["run", LTI, "-o", str(out)])
    assert r.exit_code == 2 and "'notes.txt'" in r.stderr and "does not write" in r.stderr, r.output
    assert (out / "notes.txt").read_text() == "precious"
    cfg = tmp_path / "di.toml"
    cfg.write_text(Path(LTI).read_text())
    r = runner.invoke(app, ["run", str(cfg), "-o", str(tmp_path)])
    assert r.exit_code == 2 and "holds the input" in r.stderr, r.output
    a_file = tmp_path / "file"
    a_file.write_text("x")
    r = runner.invoke(app, ["run", LTI, "-o", str(a_file)])
    assert r.exit_code == 2 and "is not a directory" in r.stderr, r.output


def test_a_killed_runs_temporary_directory_is_removed_by_the_next_run(tmp_path, monkeypatch):
    import dlqg_cli.optimize
    from dlqg_cli.errors import NumericalError

    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    out = tmp_path / "results"
    stale = tmp_path / temporary_name(out, pid=proc.pid)
    stale.mkdir()
    (stale / "simulation.h5").write_bytes(b"x" * 100)
    live = tmp_path / temporary_name(out, pid=os.getppid())
    live.mkdir()

    def fail(*a, **k):
        raise NumericalError("stop after the clean-up")

    monkeypatch.setattr(dlqg_cli.optimize, "optimize", fail)
    r = runner.invoke(app, ["run", LTI, "-o", str(out)])
    assert r.exit_code == 1, r.output
    assert not stale.exists() and live.exists() and not out.exists()


@pytest.mark.slow
def test_a_symlinked_results_directory_keeps_its_link(done, tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "link"
    link.symlink_to(real)
    r = runner.invoke(app, ["run", LTI, "-o", str(link), "--runs", "64"])
    assert r.exit_code == 0, r.output
    assert link.is_symlink() and (real / "simulation.h5").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


@pytest.mark.slow
def test_ctrl_c_during_a_real_run_exits_130_and_leaves_the_old_results(done, tmp_path):
    import signal
    import time

    copy = tmp_path / "results"
    copy.mkdir()
    for name, data in _snapshot(done).items():
        (copy / name).write_bytes(data)
    before = _snapshot(copy)
    dlqg = Path(sys.executable).parent / "dlqg"
    proc = subprocess.Popen([str(dlqg), "run", LTI, "-o", str(copy), "--runs", "200000"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    # wait until the run has written into its temporary directory, then interrupt it
    while time.monotonic() < deadline and not any((p / "controller.h5").exists() for p in tmp_path.glob(".results.*")):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (out, err)
    assert "Traceback" not in err and err.strip().splitlines()[-1] == "error: interrupted", err
    assert out == "" and _snapshot(copy) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]


def test_every_file_a_run_writes_is_known_to_the_directory_check(done):
    from dlqg_cli.pipeline import run_file_names

    # else a second run into the same directory would be refused for the first run's files
    assert {p.name for p in done.iterdir()} <= run_file_names()
