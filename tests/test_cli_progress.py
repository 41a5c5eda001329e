"""What long commands say on stderr while they work, in a log (stderr not a terminal).

Under pytest stderr is not a terminal, so these see what a CI log sees: plain lines.
"""

from __future__ import annotations

import time

import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app, console
from dlqg_cli.cli.console import progress_bar, stage_status

# the notes' timer fires after SLOW_START; waiting 10x that leaves a loaded machine ample margin
QUICK = 0.02
WAIT = 10 * QUICK


def test_a_silent_start_gets_one_line_saying_why(monkeypatch, capsys):
    monkeypatch.setattr(console, "SLOW_START", QUICK)
    with progress_bar("simulate", total=10, slow_start="loading the engine") as bar:
        time.sleep(WAIT)  # e.g. numba compiling before the first run
        bar(0, 10)
        time.sleep(WAIT)
    assert capsys.readouterr().err.splitlines().count("simulate: loading the engine") == 1


def test_no_note_when_the_work_starts_at_once(monkeypatch, capsys):
    monkeypatch.setattr(console, "SLOW_START", WAIT)
    with progress_bar("simulate", total=10, slow_start="loading the engine") as bar:
        bar(0, 10)
        time.sleep(2 * WAIT)  # past SLOW_START: the note was cancelled by the first call
    assert "loading the engine" not in capsys.readouterr().err


def test_a_stage_status_logs_each_new_stage_once_and_notes_a_slow_one(monkeypatch, capsys):
    monkeypatch.setattr(console, "SLOW_START", QUICK)
    with stage_status("run") as status:
        status.update("[bold]optimize[/bold] (0.0 s)", stage="optimize")
        status.update("[bold]optimize[/bold]: iteration 3")  # same stage, within LOG_EVERY: not logged
        status.update("[bold]simulate[/bold] (0.5 s)", stage="simulate")
        status.note("[bold]simulate[/bold]: compiling")
        time.sleep(WAIT)
        status.update("[bold]report[/bold] (9.0 s)", stage="report")
        status.note("never said: the block ends first")
    time.sleep(WAIT)
    assert capsys.readouterr().err.splitlines() == [
        "run: optimize (0.0 s)", "run: simulate (0.5 s)", "run: simulate: compiling", "run: report (9.0 s)"]


@pytest.mark.slow
def test_dlqg_run_in_a_log_says_each_stage_as_it_starts(tmp_path, lti_config):
    r = CliRunner().invoke(app, ["run", lti_config, "--runs", "64", "-o", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    stages = [line.split(" (")[0] for line in r.stderr.splitlines() if line.startswith("run: ")]
    assert stages == ["run: optimize", "run: linearize", "run: design", "run: simulate", "run: simulate",
                      "run: report"], r.stderr
