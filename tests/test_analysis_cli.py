"""Where users see the structure analysis: `dlqg design` warns, `dlqg analyze` prints, the artifact stores.

The oscillator of configs/lti_oscillator.toml sampled at T = pi / omega_d = 0.5 s
loses both properties (the Kalman-Ho-Narendra condition) and at 0.4 s keeps
them; the IBM arm measured by its encoders is healthy, measured by its joint
velocities only it cannot reconstruct theta1 (which no dynamics of the
horizontal arm depend on), and the analysis says so before any Monte-Carlo.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent
OSC = str(ROOT / "configs" / "lti_oscillator.toml")
IBM = str(ROOT / "configs" / "ibm7535_angles.toml")
VELOCITIES = 'output.measured=["dtheta1","dtheta2"]'


def _ok(*args: str):
    result = runner.invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result


def _linear(tmp: Path, config: str, *sets: str) -> str:
    opts = [a for s in sets for a in ("--set", s)]
    _ok("optimize", config, *opts, "-o", str(tmp / "t.h5"))
    _ok("linearize", config, str(tmp / "t.h5"), *opts, "-o", str(tmp / "l.h5"))
    return str(tmp / "l.h5")


@pytest.fixture(scope="module")
def oscillator(tmp_path_factory):
    out = {}
    for T in ("0.4", "0.5"):
        d = tmp_path_factory.mktemp(f"osc{T}")
        out[T] = (d, _linear(d, OSC, f"trajectory.sample_time={T}"))
    return out


def test_design_warns_at_the_pathological_sample_time_and_stores_the_figures(oscillator):
    d, lin = oscillator["0.5"]
    result = _ok("design", OSC, lin, "--set", "trajectory.sample_time=0.5", "-o", str(d / "c.h5"))
    assert "warning: design: the sampled linearization is not 4-step controllable on [0, 6] s" in result.output
    assert "not 4-step reconstructible on [0, 6] s" in result.output
    with h5py.File(d / "c.h5") as f:
        assert f["analysis/reachability/sigma"][()].max() < 1e-12  # round-off: the modes alias exactly
        assert f["analysis/reachability/sigma_continuous"][()].min() > 0.5  # continuous time does not care
        assert f.attrs["analysis_window"] == 4 and len(f.attrs["analysis_warnings"]) == 2


def test_no_warning_away_from_it(oscillator):
    d, lin = oscillator["0.4"]
    result = _ok("design", OSC, lin, "--set", "trajectory.sample_time=0.4", "-o", str(d / "c.h5"))
    assert "sampled linearization" not in result.output


def test_analyze_prints_the_table_and_strict_fails_on_a_loss(oscillator):
    _, lin = oscillator["0.5"]
    result = runner.invoke(app, ["analyze", OSC, lin, "--set", "trajectory.sample_time=0.5", "--json", "--strict"])
    assert result.exit_code == 1
    doc = json.loads(result.stdout)
    reach, seen = doc["properties"]
    assert reach["property"] == "reachability" and reach["sigma_min"] < 1e-12 and reach["lost"]
    assert seen["sigma_continuous_min"] > 0.5
    _, lin = oscillator["0.4"]
    result = _ok("analyze", OSC, lin, "--set", "trajectory.sample_time=0.4", "--strict")
    assert "reachability" in result.stdout and "reconstructibility" in result.stdout


@pytest.mark.parametrize("override, expected", [
    ("analysis.window=0", "analysis.window"),
    ("analysis.window=13", "analysis.window: 13 intervals is longer than the horizon"),
    ("analysis.window=2.5", "analysis.window"),
    ("analysis.rtol=0", "analysis.rtol"),
    ("analysis.rtol=-1e-8", "analysis.rtol"),
    ("analysis.windw=3", "did you mean 'window'"),  # a misspelt key names the nearest one
])
def test_bad_analysis_keys_are_one_line_errors(oscillator, override, expected):
    _, lin = oscillator["0.4"]
    result = runner.invoke(app, ["analyze", OSC, lin, "--set", "trajectory.sample_time=0.4", "--set", override])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expected in lines[0], result.output


@pytest.mark.slow
def test_the_ibm_arm_measuring_velocities_only_cannot_reconstruct_theta1(tmp_path):
    lin = _linear(tmp_path, IBM)
    healthy = _ok("design", IBM, lin, "-o", str(tmp_path / "c.h5"))
    assert "sampled linearization" not in healthy.output
    (tmp_path / "v").mkdir()
    lin_v = _linear(tmp_path / "v", IBM, VELOCITIES)
    result = _ok("design", IBM, lin_v, "--set", VELOCITIES, "-o", str(tmp_path / "cv.h5"))
    assert "not 8-step reconstructible on [0, 1.404] s: smallest scaled singular value 0" in result.output
    assert "controllable" not in result.output
    with h5py.File(tmp_path / "c.h5") as f, h5py.File(tmp_path / "cv.h5") as g:
        assert f["analysis/reconstructibility/sigma"][()].min() > 1e-3
        assert np.all(g["analysis/reconstructibility/sigma"][()] == 0.0)
        # the inputs reach as much whatever is measured
        np.testing.assert_array_equal(f["analysis/reachability/sigma"][()], g["analysis/reachability/sigma"][()])


@pytest.mark.slow
def test_a_sweep_over_sample_times_records_the_worst_window_of_each_point(tmp_path):
    out = tmp_path / "sweep.h5"
    _ok("sweep", OSC, "--sample-times", "0.4,0.5", "--methods", "digital,discrete", "--runs", "64", "-o", str(out))
    with h5py.File(out) as f:
        reach, seen = f["sigma_reachability"][()], f["sigma_reconstructibility"][()]
    assert reach.shape == seen.shape == (2, 2)
    assert reach[0].min() > 0.1 and seen[0].min() > 0.1  # T = 0.4 s: healthy
    assert reach[1].max() < 1e-12 and seen[1].max() < 1e-12  # T = pi / omega_d: lost, whatever the method
    assert "worst sigma (reach, recon)" in (tmp_path / "sweep.md").read_text()
