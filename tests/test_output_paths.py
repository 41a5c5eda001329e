"""The one check of every command's ``-o`` (artifacts.check_output), done before any work.

Refused: an input of the command (config or artifact, also through a symlink
or a hard link), a target that exists and is not a regular file (a rename
would replace a FIFO or a device), ``-o DIR/`` (a directory: a file name is
expected, none is guessed) and a directory that cannot be written.
"""

from __future__ import annotations

import os
import shutil
import stat
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dlqg_cli.artifacts import check_output
from dlqg_cli.cli import app
from dlqg_cli.errors import ConfigError

runner = CliRunner()
LTI = "configs/lti_double_integrator.toml"


@pytest.fixture(scope="module")
def lti(tmp_path_factory):
    d = tmp_path_factory.mktemp("lti_out")
    shutil.copy(LTI, d / "di.toml")
    for args in (["optimize", str(d / "di.toml"), "-o", str(d / "t.h5")],
                 ["linearize", str(d / "di.toml"), str(d / "t.h5"), "-o", str(d / "l.h5")],
                 ["design", str(d / "di.toml"), str(d / "l.h5"), "-o", str(d / "c.h5")]):
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output
    return d


def _refused(args: list[str], *needles: str) -> str:
    r = runner.invoke(app, args)
    assert r.exit_code == 2, r.output
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and line.startswith("error: ") and r.stdout == "", r.output
    for needle in needles:
        assert needle in line, (needle, line)
    return line


def _no_work(monkeypatch):
    """Make every stage's numerical core fail loudly: the check must come first."""
    import dlqg_cli.design
    import dlqg_cli.linearize
    import dlqg_cli.optimize
    import dlqg_cli.simulate

    def boom(*a, **k):
        raise AssertionError("work started before the output path was checked")

    for module, name in ((dlqg_cli.optimize, "optimize"), (dlqg_cli.linearize, "linearize"),
                         (dlqg_cli.design, "design"), (dlqg_cli.simulate, "simulate")):
        monkeypatch.setattr(module, name, boom)


def _stage_commands(d: Path, out: str) -> list[list[str]]:
    cfg = str(d / "di.toml")
    return [["optimize", cfg, "-o", out], ["linearize", cfg, str(d / "t.h5"), "-o", out],
            ["design", cfg, str(d / "l.h5"), "-o", out], ["simulate", cfg, str(d / "c.h5"), "-o", out]]


def test_output_that_is_the_config_is_refused_also_through_links(lti, tmp_path, monkeypatch):
    _no_work(monkeypatch)
    before = (lti / "di.toml").read_bytes()
    hard = tmp_path / "hard.toml"
    os.link(lti / "di.toml", hard)
    soft = tmp_path / "soft.h5"
    soft.symlink_to(lti / "di.toml")
    for out in (str(lti / "di.toml"), str(hard), str(soft)):
        for args in _stage_commands(lti, out):
            _refused(args, out, "is also an input of this command")
    assert (lti / "di.toml").read_bytes() == before


def test_output_that_is_the_input_artifact_is_refused_through_a_hard_link(lti, tmp_path, monkeypatch):
    _no_work(monkeypatch)
    before = (lti / "l.h5").read_bytes()
    hard = tmp_path / "other_name.h5"
    os.link(lti / "l.h5", hard)
    _refused(["design", str(lti / "di.toml"), str(lti / "l.h5"), "-o", str(hard)], "is also an input")
    assert (lti / "l.h5").read_bytes() == before


def test_output_that_is_not_a_regular_file_is_refused(lti, tmp_path, monkeypatch):
    _no_work(monkeypatch)
    fifo = tmp_path / "pipe.h5"
    os.mkfifo(fifo)
    for args in _stage_commands(lti, str(fifo)):
        _refused(args, str(fifo), "is not a regular file (a FIFO)")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    # a device: /dev/null is one on every Linux; refusing it keeps /dev/full, /dev/null intact as root
    _refused(["optimize", str(lti / "di.toml"), "-o", "/dev/null"], "a character device")
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


def test_trailing_slash_means_a_directory_and_is_refused(lti, tmp_path, monkeypatch):
    _no_work(monkeypatch)
    target = tmp_path / "newdir"
    for args, name in zip(_stage_commands(lti, f"{target}/"),
                          ("trajectory.h5", "linear.h5", "controller.h5", "simulation.h5")):
        _refused(args, "names a directory, expected a file name", f"-o {target}/{name}")
    assert not target.exists()


def test_empty_output_is_refused_naming_the_option(lti, monkeypatch):
    # Path("") is ".", the current directory: the message must say what was wrong, not "'' is a directory"
    _no_work(monkeypatch)
    for out in ("", "  "):
        for args in _stage_commands(lti, out):
            _refused(args, "-o: empty, expected a file name")


def test_unwritable_directory_is_refused_before_computing(lti, tmp_path, monkeypatch):
    _no_work(monkeypatch)
    a_file = tmp_path / "plain.txt"
    a_file.write_text("x")
    for out in ("/proc/dlqg/x.h5", str(a_file / "x.h5")):
        for args in _stage_commands(lti, out):
            _refused(args, out, "cannot write here")


def test_check_output_library_contract(tmp_path):
    (tmp_path / "a.h5").write_text("x")
    assert check_output(tmp_path / "new" / "deeper" / "b.h5") == tmp_path / "new" / "deeper" / "b.h5"
    assert not (tmp_path / "new").exists()  # checking creates nothing
    assert check_output(tmp_path / "a.h5", [tmp_path / "missing.toml"]) == tmp_path / "a.h5"
    with pytest.raises(ConfigError, match="is a directory"):
        check_output(tmp_path)
    with pytest.raises(ConfigError, match="not a directory"):
        check_output(tmp_path / "a.h5", kind="directory")
    assert check_output(tmp_path, kind="directory") == tmp_path
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5"]  # the write probe is gone


def test_inputs_that_are_not_regular_files_are_refused_without_blocking(lti, tmp_path):
    fifo = tmp_path / "in.fifo"
    os.mkfifo(fifo)
    r = runner.invoke(app, ["config", str(fifo)])
    assert r.exit_code == 2 and "is not a regular file" in r.stderr, r.output
    r = runner.invoke(app, ["config", "/dev/zero"])  # would never end
    assert r.exit_code == 2 and "/dev/zero: is not a regular file" in r.stderr, r.output
    r = runner.invoke(app, ["linearize", str(lti / "di.toml"), str(fifo), "-o", str(tmp_path / "l.h5")])
    assert r.exit_code == 3 and f"{fifo}: is not a regular file" in r.stderr, r.output
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:
        fh.truncate(17 * 2**20)  # sparse: no disk used
    r = runner.invoke(app, ["config", str(big)])
    assert r.exit_code == 2 and "17 MiB, expected a TOML config of at most 16 MiB" in r.stderr, r.output


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "r"
    r = runner.invoke(app, ["run", LTI, "--runs", "16", "-o", str(out)])
    assert r.exit_code == 0, r.output
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["index.md", "summary.md", "states.png", "open_loop.png"])
def test_report_refuses_a_directory_holding_a_users_file_of_its_names(run_dir, tmp_path, name):
    out = tmp_path / "report"
    out.mkdir()
    mine = b"# my notes\n" if name.endswith(".md") else (run_dir / "states.png").read_bytes()  # a PNG, not beside a report
    (out / name).write_bytes(mine)
    r = runner.invoke(app, ["report", str(run_dir / "simulation.h5"), "-o", str(out)])
    assert r.exit_code == 2, r.output
    assert r.stderr.strip() == (f"error: {out}: holds {name!r}, which is not a dlqg report's: the report would "
                                "replace it, so choose another -o or move it away")
    assert [p.name for p in out.iterdir()] == [name] and (out / name).read_bytes() == mine


@pytest.mark.slow
def test_report_replaces_a_reports_files_and_writes_beside_a_runs_artifacts(run_dir, tmp_path):
    out = tmp_path / "r"
    shutil.copytree(run_dir, out)
    (out / "notes.txt").write_text("the user's, not of a report's names: kept")
    for args in (["report", str(out / "simulation.h5"), "-o", str(out)],  # the README's example: a run's directory
                 ["report", str(out / "simulation.h5"), "-o", str(out)]):  # and a report over its own report
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output
    assert (out / "notes.txt").read_text().endswith("kept")
