"""Bad input to the stages: wrong artifacts, mismatched configs, bad options.

Each must give one line on stderr naming the file or key, the documented
exit code (1 numerical, 2 usage/config, 3 artifact) and no output file.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app

runner = CliRunner()
LTI = "configs/lti_double_integrator.toml"
IBM = "configs/ibm7535_angles.toml"


@pytest.fixture(scope="module")
def lti(tmp_path_factory):
    d = tmp_path_factory.mktemp("lti")
    for args in (["optimize", LTI, "-o", str(d / "t.h5")],
                 ["linearize", LTI, str(d / "t.h5"), "-o", str(d / "l.h5")],
                 ["design", LTI, str(d / "l.h5"), "-o", str(d / "c.h5")]):
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output
    return d


def _fails(args: list[str], code: int, *needles: str, out: Path | None = None) -> None:
    r = runner.invoke(app, args)
    assert r.exit_code == code, r.output
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.output and r.stdout == ""
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    if out is not None:
        assert not out.exists()


def test_wrong_stage_artifacts(lti, tmp_path):
    out = tmp_path / "x.h5"
    _fails(["design", LTI, str(lti / "t.h5"), "-o", str(out)], 3, str(lti / "t.h5"),
           "is an 'optimize' artifact, expected 'linearize'", out=out)
    _fails(["simulate", LTI, str(lti / "l.h5"), "-o", str(out)], 3, "expected 'design'", out=out)
    _fails(["linearize", LTI, str(lti / "c.h5"), "-o", str(out)], 3, "expected 'optimize'", out=out)


def test_artifact_of_another_model(lti, tmp_path):
    out = tmp_path / "x.h5"
    _fails(["design", IBM, str(lti / "l.h5"), "-o", str(out)], 3, str(lti / "l.h5"),
           "n=2, m=1, p=1", "n=4, m=2, p=2", out=out)
    _fails(["simulate", IBM, str(lti / "c.h5"), "-o", str(out)], 3, "was made for a model", out=out)
    # same dimensions, another output selection: p differs
    _fails(["simulate", LTI, str(lti / "c.h5"), "-o", str(out), "--set", 'output.measured=["x1", "x2"]',
            "--set", "noise.Theta=[1e-4, 1e-4]"],
           3, "p=1", "p=2", out=out)


def test_substeps_changed_since_the_trajectory(lti, tmp_path):
    out = tmp_path / "x.h5"
    _fails(["linearize", LTI, str(lti / "t.h5"), "-o", str(out), "--set", "trajectory.substeps=20"],
           3, "was made with trajectory.substeps = 10, but", "has 20: re-run from `dlqg optimize`", out=out)


def test_config_changed_since_the_artifact(lti, tmp_path):
    # a stage never silently mixes two configs: the prediction of a design made
    # for other weights or noise would be wrong, a linearisation of another model meaningless
    out = tmp_path / "x.h5"
    _fails(["simulate", LTI, str(lti / "c.h5"), "-o", str(out), "--set", "cost.Q0=[100, 100]"], 3,
           str(lti / "c.h5"), "cost.Q0", "re-run from `dlqg design`", out=out)
    _fails(["simulate", LTI, str(lti / "c.h5"), "-o", str(out), "--set", "noise.x0_mean=[0.5, 0]"], 3,
           "noise.x0_mean", out=out)
    _fails(["linearize", LTI, str(lti / "t.h5"), "-o", str(out), "--set", "model.A=[[0, 1], [-1, 0]]"], 3,
           "model.A", "re-run from `dlqg optimize`", out=out)
    # what a stage itself reads may change: a design with other weights, a simulation of another plant
    for args in (["design", LTI, str(lti / "l.h5"), "-o", str(out), "--set", "cost.R0=[1.0]"],
                 ["simulate", LTI, str(lti / "c.h5"), "-o", str(out), "--runs", "64", "--set", "simulation.seed=3"]):
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output


def test_truncated_and_foreign_artifacts(lti, tmp_path):
    cut = tmp_path / "cut.h5"
    data = (lti / "c.h5").read_bytes()
    cut.write_bytes(data[: len(data) // 3])
    out = tmp_path / "x.h5"
    _fails(["simulate", LTI, str(cut), "-o", str(out)], 3, str(cut), "truncated or corrupt", out=out)
    _fails(["simulate", LTI, str(tmp_path / "absent.h5"), "-o", str(out)], 3, "no such file", out=out)


def test_bad_design_config(lti, tmp_path):
    out = tmp_path / "x.h5"
    _fails(["design", LTI, str(lti / "l.h5"), "-o", str(out), "--set", "noise.Theta=[-1e-4]"], 2,
           "noise.Theta (from --set): must be positive definite (smallest eigenvalue -0.0001)", out=out)
    bare = tmp_path / "bare.toml"
    text = Path(LTI).read_text()
    bare.write_text(text[: text.index("[noise]")])
    _fails(["design", str(bare), str(lti / "l.h5"), "-o", str(out)], 2, str(bare),
           "missing section [noise] (needed by design)", out=out)


def test_bad_simulate_options(lti, tmp_path):
    out = tmp_path / "x.h5"
    _fails(["simulate", LTI, str(lti / "c.h5"), "-o", str(out), "--runs", "0"], 2, "--runs: must be at least 1",
           out=out)
    _fails(["simulate", LTI, str(lti / "c.h5"), "-o", str(out), "--seed", "-1"], 2, "--seed", out=out)
    _fails(["simulate", LTI, str(lti / "c.h5"), "-o", str(out), "--set", "simulation.runs=0"], 2,
           "simulation.runs (from --set): must be at least 1, got 0", out=out)


@pytest.mark.parametrize("setting, needle", [
    ("trajectory.x_final=[1.0]", "trajectory.x_final (from --set): expected an array of 2 numbers"),
    ("trajectory.u_max=[0.0]", "trajectory.u_max (from --set): every entry must be positive"),
    ("trajectory.segments=0", "trajectory.segments (from --set): must be at least 1, got 0"),
    ("trajectory.sample_time=0.2", "needs exactly one of segments or sample_time, both are set"),
])
def test_bad_optimize_problem(tmp_path, setting, needle):
    out = tmp_path / "t.h5"
    _fails(["optimize", LTI, "-o", str(out), "--set", setting], 2, needle, out=out)


def test_unreachable_target_exits_1_and_writes_nothing(tmp_path):
    out = tmp_path / "t.h5"
    # the double integrator needs t_f = 2 s: 0.1 s samples need N >= 20, but at most 5 are allowed
    cfg = tmp_path / "fixed_T.toml"
    cfg.write_text(Path(LTI).read_text().replace("segments = 10 ", "sample_time = 0.1 \nmax_segments = 5 "))
    _fails(["optimize", str(cfg), "-o", str(out)], 1, "unreachable", out=out)


def test_unwritable_output(lti):
    _fails(["design", LTI, str(lti / "l.h5"), "-o", "/proc/dlqg/c.h5"], 2, "/proc/dlqg/c.h5")


def test_bad_method_is_a_usage_error(lti, tmp_path):
    r = runner.invoke(app, ["design", LTI, str(lti / "l.h5"), "-o", str(tmp_path / "x.h5"), "--method", "lqr"])
    assert r.exit_code == 2 and not (tmp_path / "x.h5").exists()


def test_arguments_swapped(lti, tmp_path):
    _fails(["linearize", str(lti / "t.h5"), LTI, "-o", str(tmp_path / "x.h5")], 2, str(lti / "t.h5"),
           "is an HDF5 artifact, expected a TOML config (are the arguments swapped?)")


def test_output_is_the_input_or_a_directory(lti, tmp_path):
    copy = tmp_path / "t.h5"
    copy.write_bytes((lti / "t.h5").read_bytes())
    before = copy.read_bytes()
    _fails(["linearize", LTI, str(copy), "-o", str(copy)], 2, "is also an input of this command")
    assert copy.read_bytes() == before
    _fails(["linearize", LTI, str(copy), "-o", str(tmp_path)], 2, "is a directory, expected a file name")


def test_uncontrollable_plant_is_a_numerical_failure(tmp_path):
    out = tmp_path / "t.h5"
    _fails(["optimize", LTI, "-o", str(out), "--set", "model.B=[[0.0], [0.0]]"], 1,
           "trajectory.x_final unreachable", out=out)


def test_set_none_removes_a_key(tmp_path):
    r = runner.invoke(app, ["config", LTI, "--set", "trajectory.segments=none", "--set", "trajectory.sample_time=0.25"])
    assert r.exit_code == 0, r.output
    traj = tomllib.loads(r.stdout)["trajectory"]
    assert traj["sample_time"] == 0.25 and "segments" not in traj and traj["max_segments"] == 200
    # a typo must not be removed silently
    _fails(["config", LTI, "--set", "trajectory.segmnts=none"], 2, "trajectory.segmnts is not in the config")
    _fails(["config", LTI, "--set", "noise.Xi=none", "--set", "noise.Sigma0=none"], 2, "noise.Sigma0")


@pytest.mark.slow
def test_sweep_where_every_point_fails_exits_1(tmp_path):
    out = tmp_path / "sweep.h5"
    r = runner.invoke(app, ["sweep", LTI, "--sample-times", "0.05,0.1", "--runs", "64", "--methods", "digital",
                            "--set", "trajectory.max_segments=5", "-o", str(out)])
    assert r.exit_code == 1 and "every point failed" in r.stderr
    assert out.exists() and "failed" in out.with_suffix(".md").read_text()  # the reasons are kept


def test_sweep_bad_sample_times_is_a_usage_error(tmp_path):
    r = runner.invoke(app, ["sweep", LTI, "--sample-times", "0.05,abc", "-o", str(tmp_path / "s.h5")])
    assert r.exit_code == 2 and "--sample-times" in r.output and "internal error" not in r.output


def test_target_outside_the_state_bounds(tmp_path):
    _fails(["optimize", LTI, "-o", str(tmp_path / "t.h5"), "--set", "trajectory.x_max=[0.5, inf]"], 2,
           "trajectory.x_final: entry 0 (1.0) violates the state bounds x_min/x_max ([-inf, 0.5])")


@pytest.mark.parametrize("kind", ["loop", "dangling"])
def test_an_artifact_path_that_is_a_broken_symlink_says_what_it_is(lti, tmp_path, kind):
    link = tmp_path / "l.h5"
    if kind == "loop":
        (tmp_path / "other.h5").symlink_to(link)
        link.symlink_to(tmp_path / "other.h5")
        needle = "a loop of symbolic links"
    else:
        link.symlink_to(tmp_path / "gone.h5")
        needle = f"a symbolic link to {tmp_path / 'gone.h5'}, which does not exist"
    _fails(["design", LTI, str(link), "-o", str(tmp_path / "c.h5")], 3, str(link), needle)


@pytest.mark.parametrize("keep", ["a_file", "a_file/below"])
def test_keep_artifacts_that_cannot_be_a_directory_is_refused_before_work(tmp_path, keep):
    (tmp_path / "a_file").write_text("the user's")
    where = str(tmp_path / keep)
    _fails(["sweep", LTI, "--sample-times", "0.2", "--methods", "digital", "--runs", "8",
            "-o", str(tmp_path / "sweep.h5"), "--keep-artifacts", where], 2, where)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]
