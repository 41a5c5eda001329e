"""The command line: help, version, the error mapping and pipeline manners."""

from __future__ import annotations

import subprocess
import sys

import pytest
from typer.testing import CliRunner

from dlqg_cli import __version__
from dlqg_cli.cli import app

runner = CliRunner()


def test_help_lists_the_subcommands_in_pipeline_order():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    lines = result.output.split("Commands:")[1].splitlines()
    names = [line.split()[0] for line in lines if line.startswith("  ") and not line.startswith("   ")]
    assert names == ["optimize", "linearize", "analyze", "design", "simulate", "export", "report", "run", "sweep",
                     "sweep-merge", "config"]


def test_every_subcommand_help_has_an_example():
    for name in ("optimize", "linearize", "analyze", "design", "simulate", "report", "run", "sweep", "sweep-merge",
                 "config"):
        result = runner.invoke(app, [name, "--help"])
        assert result.exit_code == 0 and "Example" in result.output, name


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.output.strip() == f"dlqg {__version__}"


def test_errors_are_one_line_without_traceback(tmp_path):
    result = runner.invoke(app, ["config", str(tmp_path / "nope.toml")])
    assert result.exit_code == 2
    assert result.stderr.strip() == f"error: {tmp_path / 'nope.toml'}: config file not found"
    assert "Traceback" not in result.output


def test_debug_shows_the_traceback(tmp_path):
    result = runner.invoke(app, ["--debug", "config", str(tmp_path / "nope.toml")])
    assert result.exit_code != 0 and result.exception is not None
    assert type(result.exception).__name__ == "ConfigError"


def test_bad_artifact_exits_3_naming_the_file(tmp_path):
    bogus = tmp_path / "trajectory.h5"
    bogus.write_text("hello")
    result = runner.invoke(app, ["linearize", "configs/ibm7535_angles.toml", str(bogus), "-o", str(tmp_path / "l.h5")])
    assert result.exit_code == 3
    assert result.stderr.strip() == f"error: {bogus}: not an HDF5 file"
    assert not (tmp_path / "l.h5").exists()


@pytest.mark.slow
def test_help_does_not_import_heavy_modules():
    # `dlqg --help` must be instant: numpy, scipy, h5py, matplotlib and rich load lazily
    code = (
        "import sys; from typer.testing import CliRunner; from dlqg_cli.cli import app; "
        "r = CliRunner().invoke(app, ['--help']); assert r.exit_code == 0; "
        "heavy = [m for m in ('numpy', 'scipy', 'h5py', 'matplotlib', 'rich') if m in sys.modules]; "
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def _dlqg(*args: str) -> subprocess.CompletedProcess:
    # the console script's main(), not the test runner: usage errors are formatted there
    return subprocess.run([sys.executable, "-m", "dlqg_cli", *args], capture_output=True, text=True)


@pytest.mark.slow
def test_usage_errors_are_one_line_with_exit_2():
    cases = {
        ("optimize", "--bogus"): "No such option: --bogus",
        ("optimize",): "Missing argument 'CONFIG'",
        ("simulate", "configs/lti_double_integrator.toml", "c.h5", "--runs", "abc"): "'--runs'",
        ("design", "a.toml", "b.h5", "--method", "lqr"): "'lqr' is not one of 'digital', 'discrete', 'emulated'",
        ("sweep", "configs/lti_double_integrator.toml", "--sample-times", "0.1,abc"): "--sample-times",
    }
    for args, needle in cases.items():
        r = _dlqg(*args)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and r.stdout == "", (args, r)
        assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], (args, lines)
        assert f"(see `dlqg {args[0]} --help`)" in lines[0]


@pytest.mark.slow
def test_plain_dlqg_prints_the_help_and_debug_keeps_the_exit_code():
    r = _dlqg()
    assert r.returncode == 0 and "Commands:" in r.stdout
    r = _dlqg("--debug", "config", "nope.toml")
    assert r.returncode == 2 and "Traceback" in r.stderr and "ConfigError" in r.stderr
