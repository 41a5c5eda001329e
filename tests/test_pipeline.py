"""End to end: `dlqg run`, `dlqg report`, `dlqg sweep` and the stages chained by hand."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from dlqg_cli.artifacts import read_artifact, sha256_file
from dlqg_cli.cli import app

runner = CliRunner()
LTI = "configs/lti_double_integrator.toml"
IBM = "configs/ibm7535_angles.toml"


def _not_blank(png: Path) -> bool:
    import matplotlib.image as mpimg

    img = mpimg.imread(png)[..., :3]
    # a figure with plotted data has many pixels that are neither white nor one flat colour
    coloured = np.abs(img - img.reshape(-1, 3).max(axis=0)).sum(axis=-1) > 0.1
    return coloured.mean() > 0.01


@pytest.fixture(scope="module")
def ibm_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ibm")
    result = runner.invoke(app, ["run", IBM, "-o", str(out), "--runs", "256"])
    assert result.exit_code == 0, result.output
    return out, result


@pytest.mark.slow
def test_run_writes_every_artifact_with_provenance_chained_by_sha256(ibm_run):
    out, result = ibm_run
    printed = [Path(line) for line in result.stdout.split()]
    names = {"trajectory.h5": "optimize", "linear.h5": "linearize", "controller.h5": "design",
             "simulation.h5": "simulate", "open_loop.h5": "simulate"}
    for name in names:
        assert out / name in printed  # stdout carries the paths, nothing else
    arts = {name: read_artifact(out / name, stage) for name, stage in names.items()}
    chain = [("linear.h5", "trajectory.h5"), ("controller.h5", "linear.h5"),
             ("simulation.h5", "controller.h5"), ("open_loop.h5", "controller.h5")]
    for child, parent in chain:
        assert arts[child].attrs["input_sha256"] == [sha256_file(out / parent)]
        assert arts[child].attrs["input_stages"] == [names[parent]]
    for art in arts.values():
        assert "[trajectory]" in art.attrs["config_toml"] and art.attrs["dlqg_version"]
    assert arts["simulation.h5"].attrs["open_loop"] is False and arts["open_loop.h5"].attrs["open_loop"] is True


@pytest.mark.slow
def test_run_report_figures_exist_and_have_plotted_data(ibm_run):
    out, _ = ibm_run
    for name in ("states.png", "states_band.png", "inputs.png", "open_loop.png", "gains.png", "cost.png"):
        assert (out / name).is_file(), name
        assert _not_blank(out / name), name
    index = (out / "index.md").read_text()
    assert "![" in index and "states.png" in index
    summary = (out / "summary.md").read_text()
    assert "Monte-Carlo mean cost" in summary and "predicted expected cost" in summary


def _final_angle_rms(path: Path) -> float:
    e = read_artifact(path, "simulate")["runs/final_error"]
    return float(np.sqrt(np.mean(e[:, :2] ** 2)))


@pytest.mark.slow
def test_closed_loop_reaches_the_target_far_closer_than_open_loop(ibm_run):
    # paper figures 5 and 9: without feedback the noise carries the arm away.
    # Read as an intensity the paper's Xi is large (docs/mathematics.md 6): measured ratio of
    # final joint-angle RMS errors 0.31 (512 runs); 0.45 is well above its
    # sampling spread at 256 runs (relative SE of each RMS ~ 3 %).
    out, _ = ibm_run
    ratio = _final_angle_rms(out / "simulation.h5") / _final_angle_rms(out / "open_loop.h5")
    assert ratio < 0.45
    closed = read_artifact(out / "simulation.h5", "simulate").attrs
    opened = read_artifact(out / "open_loop.h5", "simulate").attrs
    assert closed["mean_cost"] < 0.5 * opened["mean_cost"]  # measured 338 against 1446


@pytest.mark.slow
def test_with_a_hundredth_of_the_noise_the_loop_nearly_hits_the_target(tmp_path):
    # Sigma0, Xi and Theta scaled by 0.01: the plant stays where its
    # linearisation holds; measured final-angle RMS ratio 0.05 and Monte-Carlo
    # cost 8 % above the linear prediction (512 runs). The cost band 0.9-1.3 leaves
    # room for that 8 % bias plus 3 standard errors at 128 runs (measured SE 6 % of the mean).
    scaled = {"noise.Sigma0": [1e-4, 1e-4, 9e-4, 9e-4], "noise.Xi": [2.35e-3, 5.63e-3, 3.2e-2, 0.343],
              "noise.Theta": [1e-6, 1e-6]}
    sets = [a for k, v in scaled.items() for a in ("--set", f"{k}={v}")]
    result = runner.invoke(app, ["run", IBM, "-o", str(tmp_path), "--runs", "128", *sets])
    assert result.exit_code == 0, result.output
    ratio = _final_angle_rms(tmp_path / "simulation.h5") / _final_angle_rms(tmp_path / "open_loop.h5")
    assert ratio < 0.15
    attrs = read_artifact(tmp_path / "simulation.h5", "simulate").attrs
    assert 0.9 < attrs["mean_cost"] / attrs["predicted_cost"] < 1.3


@pytest.mark.slow
def test_report_rejects_a_wrong_stage_artifact(ibm_run, tmp_path):
    out, _ = ibm_run
    result = runner.invoke(app, ["report", str(out / "linear.h5"), "-o", str(tmp_path / "r")])
    assert result.exit_code == 2  # a linearization alone has no simulation to report
    result = runner.invoke(app, ["report", str(out / "simulation.h5"), str(tmp_path / "nothing.h5"),
                                 "-o", str(tmp_path / "r")])
    assert result.exit_code == 3 and str(tmp_path / "nothing.h5") in result.stderr
    bogus = tmp_path / "sweep.h5"
    with h5py.File(bogus, "w") as f:
        f.attrs["dlqg_stage"] = "sweep"
        f.attrs["schema_version"] = 1
    result = runner.invoke(app, ["report", str(bogus), "-o", str(tmp_path / "r")])
    assert result.exit_code == 3
    assert result.stderr.strip().startswith(f"error: {bogus}: is a 'sweep' artifact, expected")


def test_stages_by_hand_with_json_output(tmp_path):
    traj = tmp_path / "t.h5"
    r = runner.invoke(app, ["optimize", LTI, "-o", str(traj), "--json"])
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    assert info["optimize"] == str(traj) and abs(info["final_time"] - 2.0) < 1e-6
    for args in (["linearize", LTI, str(traj), "-o", str(tmp_path / "l.h5")],
                 ["design", LTI, str(tmp_path / "l.h5"), "-o", str(tmp_path / "c.h5"), "--method", "discrete"],
                 ["simulate", LTI, str(tmp_path / "c.h5"), "-o", str(tmp_path / "s.h5"), "--runs", "100"]):
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output
        assert r.stdout.strip() == args[args.index("-o") + 1]
    assert read_artifact(tmp_path / "c.h5", "design").attrs["method"] == "discrete"


def test_stage_rejects_an_artifact_of_another_model(tmp_path):
    traj = tmp_path / "t.h5"
    assert runner.invoke(app, ["optimize", LTI, "-o", str(traj)]).exit_code == 0
    r = runner.invoke(app, ["linearize", IBM, str(traj), "-o", str(tmp_path / "l.h5")])
    assert r.exit_code == 3
    assert "was made for a model with n=2, m=1" in r.stderr and str(traj) in r.stderr
    assert not (tmp_path / "l.h5").exists()


@pytest.mark.slow
def test_sweep_records_a_failed_point_and_finishes_the_others(tmp_path):
    # max_segments = 12 cannot reach the target at T = 0.1 s (needs N = 20); 0.2 and 0.25 s can
    out = tmp_path / "sweep.h5"
    r = runner.invoke(app, ["sweep", LTI, "--sample-times", "0.2,0.1,0.25", "--runs", "64",
                            "--set", "trajectory.max_segments=12", "-o", str(out)])
    assert r.exit_code == 1 and "1 of 3 points have no result" in r.stderr, r.output  # a hole in the grid
    art = read_artifact(out, "sweep")  # ... yet every point is written, its status beside it
    np.testing.assert_array_equal(art["grid/trajectory.sample_time"], [0.2, 0.1, 0.25])
    np.testing.assert_array_equal(art["ok"].all(axis=1), [True, False, True])  # one status per (point, method)
    assert "max_segments" in str(art["reason"][1, 0]) or "unreachable" in str(art["reason"][1, 0])
    assert art["mc_mean_cost"].shape == (3, 3) and np.isfinite(art["mc_mean_cost"][[0, 2]]).all()
    table = out.with_suffix(".md").read_text()
    assert table.count("| digital |") == 3 and "failed" in table
    assert _not_blank(out.with_suffix(".png"))


@pytest.mark.slow
def test_linear_plant_matches_both_predictions_closed_and_open_loop(tmp_path):
    # On an LTI plant the linear predictions are exact up to the noise discretisation
    # (bias ~0.3 %, far below the SE): closed loop by the design, open loop by the
    # moment propagation with zero gains. 3 SE: a false alarm has probability 0.3 %.
    r = runner.invoke(app, ["run", LTI, "-o", str(tmp_path), "--runs", "2000"])
    assert r.exit_code == 0, r.output
    for name in ("simulation.h5", "open_loop.h5"):
        a = read_artifact(tmp_path / name, "simulate").attrs
        assert abs(a["mean_cost"] - a["predicted_cost"]) < 3 * a["cost_standard_error"], (name, a["z_score"])


# -- a --set carried down the chain ------------------------------------------------


def _stage(*args: str):
    r = runner.invoke(app, list(args))
    return r, r.stdout.strip()


@pytest.fixture(scope="module")
def set_chain(tmp_path_factory):
    """optimize with --set trajectory.segments=30, then every later stage with the plain config."""
    d = tmp_path_factory.mktemp("set_chain")
    r, traj = _stage("optimize", LTI, "--set", "trajectory.segments=30", "-o", str(d / "t.h5"))
    assert r.exit_code == 0, r.output
    return d, Path(traj)


def test_a_set_on_optimize_is_taken_by_the_later_stages_from_the_artifact(set_chain):
    d, traj = set_chain
    r, lin = _stage("linearize", LTI, str(traj), "-o", str(d / "l.h5"))
    assert r.exit_code == 0, r.output
    r, ctrl = _stage("design", LTI, lin, "-o", str(d / "c.h5"))
    assert r.exit_code == 0, r.output
    r, sim = _stage("simulate", LTI, ctrl, "--runs", "64", "-o", str(d / "s.h5"))
    assert r.exit_code == 0, r.output
    for path, stage in ((lin, "linearize"), (ctrl, "design"), (sim, "simulate")):
        art = read_artifact(path, stage)
        assert art["t_samples"].size == 31  # the 30 segments of the trajectory
        assert "segments = 30" in art.config_toml  # each records the config it was made with
        assert art.attrs["config_overrides"] == ["trajectory.segments"]
    # what a stage reads itself still comes from its config (and its own --set)
    r, _ = _stage("design", LTI, lin, "--set", "cost.R0=[1.0]", "-o", str(d / "c2.h5"))
    assert r.exit_code == 0, r.output


def test_a_set_that_contradicts_the_upstream_artifact_is_refused_naming_both_values(set_chain):
    d, traj = set_chain
    out = d / "l_other.h5"
    r, _ = _stage("linearize", LTI, str(traj), "--set", "trajectory.segments=40", "-o", str(out))
    assert r.exit_code == 3 and "Traceback" not in r.output, r.output
    line, = r.stderr.strip().splitlines()
    assert line.startswith(f"error: {traj}: was made with trajectory.segments = 30, but ")
    assert "with --set has 40" in line and "pass the same --set trajectory.segments=30 as `dlqg optimize`" in line
    assert not out.exists()
    r, _ = _stage("linearize", LTI, str(traj), "--set", "trajectory.segments=30", "-o", str(out))  # the same: fine
    assert r.exit_code == 0, r.output


def test_a_config_changed_since_the_artifact_is_still_refused(set_chain, tmp_path):
    # u_max was the file's, not a --set: a file edited since the trajectory is not silently ignored
    d, traj = set_chain
    edited = tmp_path / "edited.toml"
    edited.write_text(Path(LTI).read_text().replace("u_max = [1.0]", "u_max = [2.0]"))
    r, _ = _stage("linearize", str(edited), str(traj), "-o", str(tmp_path / "l.h5"))
    assert r.exit_code == 3, r.output
    assert (f"was made with trajectory.u_max = [1.0], but {edited} has [2.0]: re-run from `dlqg optimize`, "
            "or pass --set trajectory.u_max=[1.0] to use the artifact's") in r.stderr
