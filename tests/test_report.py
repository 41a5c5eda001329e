"""The report: corrupt inputs are exit 3 naming file and dataset, titles fit any plant, output is byte-stable."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.config import load_config
from dlqg_cli.pipeline import run_pipeline
from dlqg_cli.report import collect_inputs, summary_rows, write_report
from dlqg_cli.report.canvas import thin
from dlqg_cli.report.processes import render
from dlqg_cli.report.figures import figure_plan

runner = CliRunner()
LTI = "configs/lti_double_integrator.toml"
ARTIFACTS = ("simulation.h5", "open_loop.h5", "controller.h5", "trajectory.h5")


def _run(out: Path, *sets: str) -> Path:
    cfg = load_config(LTI, sets)
    run_pipeline(cfg, out, runs=64)
    return out


@pytest.fixture(scope="module")
def lti_cli_run(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("lti")
    result = runner.invoke(app, ["run", LTI, "-o", str(out), "--runs", "64", "--json"])
    assert result.exit_code == 0, result.output
    return out, json.loads(result.stdout)


@pytest.fixture(scope="module")
def lti_run(lti_cli_run) -> Path:
    return lti_cli_run[0]


@pytest.mark.slow
def test_run_json_says_how_long_each_stage_took(lti_cli_run):
    _, info = lti_cli_run
    seconds = info["seconds"]
    stages = ["optimize", "linearize", "design", "simulate", "simulate (open loop)", "report"]
    assert list(seconds) == [*stages, "run"]
    assert all(seconds[s] >= 0 for s in stages) and sum(seconds[s] for s in stages) <= seconds["run"] + 1e-9


def _copy(run: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "run"
    dst.mkdir()
    for name in ARTIFACTS:
        shutil.copy(run / name, dst / name)
    return dst


def _replace(path: Path, name: str, value) -> None:
    with h5py.File(path, "r+") as f:
        del f[name]
        f[name] = value


def _report(run: Path, tmp_path: Path, *names: str):
    return runner.invoke(app, ["report", *[str(run / n) for n in names or ARTIFACTS], "-o", str(tmp_path / "r")])


# -- corrupt but well-formed inputs: exit 3, the file and the dataset named, nothing written ------


@pytest.mark.parametrize("name, mutate, words", [
    ("stored/x", lambda x: x[:, :-3, :], "shape"),           # truncated in time
    ("stored/x", lambda x: x[..., :1], "shape"),             # a state missing
    ("stored/x", lambda x: x.transpose(0, 2, 1).copy(), "shape"),
    ("runs/cost", lambda c: c[:0], ""),                      # zero runs
    ("runs/final_error", lambda e: e[:, :1], "shape"),
    ("dx_mean", lambda d: np.full_like(d, np.nan), "finite"),
    ("t_samples", lambda t: t[::-1].copy(), "increasing"),
])
def test_corrupt_simulation_dataset_is_exit_3_naming_file_and_dataset(lti_run, tmp_path, name, mutate, words):
    run = _copy(lti_run, tmp_path)
    with h5py.File(run / "simulation.h5", "r") as f:
        value = f[name][()]
    _replace(run / "simulation.h5", name, mutate(value))
    result = _report(run, tmp_path, "simulation.h5")
    assert result.exit_code == 3, result.output
    line = result.stderr.strip()
    assert line.startswith(f"error: {run / 'simulation.h5'}: ") and f"'{name}'" in line and words in line
    assert "\n" not in line
    assert not (tmp_path / "r").exists()  # checked before anything is written


def test_zero_runs_everywhere_is_exit_3(lti_run, tmp_path):
    run = _copy(lti_run, tmp_path)
    with h5py.File(run / "simulation.h5", "r+") as f:
        for name in ("runs/cost", "runs/final_error", "runs/max_deviation", "runs/peak_input"):
            value = f[name][()]
            del f[name]
            f[name] = value[:0]
        f.attrs["runs"] = 0
    result = _report(run, tmp_path, "simulation.h5")
    assert result.exit_code == 3 and str(run / "simulation.h5") in result.stderr and "runs" in result.stderr


@pytest.mark.parametrize("attr, value", [("state_names", ["x1"]), ("input_units", ["N", "N"]),
                                         ("state_names", "x1"), ("u_max", [1.0, 2.0, 3.0])])
def test_names_and_units_of_the_wrong_length_are_exit_3(lti_run, tmp_path, attr, value):
    run = _copy(lti_run, tmp_path)
    with h5py.File(run / "simulation.h5", "r+") as f:
        f.attrs[attr] = value
    result = _report(run, tmp_path, "simulation.h5")
    assert result.exit_code == 3, result.output
    assert f"{run / 'simulation.h5'}: attribute '{attr}'" in result.stderr


def test_corrupt_design_gains_are_exit_3(lti_run, tmp_path):
    run = _copy(lti_run, tmp_path)
    with h5py.File(run / "controller.h5", "r") as f:
        L = f["L"][()]
    _replace(run / "controller.h5", "L", L.transpose(0, 2, 1).copy())
    # the closed-loop artifact names the design by sha256: point it at the corrupt copy
    from dlqg_cli.artifacts import sha256_file

    with h5py.File(run / "simulation.h5", "r+") as f:
        f.attrs["input_sha256"] = [sha256_file(run / "controller.h5")]
    result = _report(run, tmp_path, "simulation.h5", "controller.h5")
    assert result.exit_code == 3 and f"{run / 'controller.h5'}: " in result.stderr and "'L'" in result.stderr


@pytest.mark.parametrize("twice, words", [("simulation.h5", "two closed-loop simulation artifacts"),
                                            ("open_loop.h5", "two open-loop simulation artifacts"),
                                            ("controller.h5", "two design artifacts")])
def test_two_artifacts_of_one_kind_are_named_by_kind(lti_run, tmp_path, twice, words):
    result = _report(lti_run, tmp_path, *ARTIFACTS, twice)
    line = result.stderr.strip()
    assert result.exit_code == 2 and len(line.splitlines()) == 1 and words in line, result.output
    assert not (tmp_path / "r").exists()


# -- what the figures say -----------------------------------------------------------------------


def test_titles_name_the_model_not_a_robot(lti_run):
    plan = figure_plan(collect_inputs([lti_run / n for n in ARTIFACTS]))
    titles = {}
    for p in plan:
        fig = p.draw()
        titles[p.name] = fig.get_suptitle() + " ".join(
            ax.get_title() for ax in fig.axes)
    assert not any("robot" in t for t in titles.values()), titles
    for name in ("states.png", "states_band.png", "inputs.png", "open_loop.png", "gains.png"):
        assert "lti model" in titles[name], (name, titles[name])


@pytest.mark.slow
def test_no_warning_even_when_legend_placement_is_slow(lti_run, tmp_path, monkeypatch):
    # matplotlib warns (three lines on stderr) when a legend at the default loc="best"
    # takes over a second to place; a clock that jumps makes every such search "slow"
    import matplotlib.legend

    clock = iter(range(0, 10**7, 5))
    monkeypatch.setattr(matplotlib.legend.time, "perf_counter", lambda: float(next(clock)))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_report([lti_run / n for n in ARTIFACTS], tmp_path / "r", processes=1)


@pytest.mark.slow
def test_summary_says_when_the_simulated_plant_differs(tmp_path):
    run = _run(tmp_path / "run", "simulation.plant.A=[[0.0, 1.0], [0.0, -0.5]]", "simulation.Xi=[0.0, 0.02]")
    rows = dict(summary_rows(collect_inputs([run / "simulation.h5"])))
    assert "A = [[0.0, 1.0], [0.0, -0.5]]" in rows["simulated plant differs from the design"]
    assert rows["simulated noise differs from the design"] == "Xi = [[0.0, 0.0], [0.0, 0.02]]"
    with h5py.File(run / "simulation.h5", "r+") as f:
        f.attrs["plant_overrides"] = "json:{}"  # the design's own plant
        f.attrs["plant_differs"] = np.bool_(False)
    rows = dict(summary_rows(collect_inputs([run / "simulation.h5"])))
    assert "simulated plant differs from the design" not in rows


def test_summary_says_when_the_simulated_noise_differs(lti_run, tmp_path):
    # the attributes the simulate stage writes when [simulation] overrides [noise]
    run = _copy(lti_run, tmp_path)
    with h5py.File(run / "simulation.h5", "r+") as f:
        f.attrs["noise_differs"] = 'json:["Xi", "Theta"]'
        f.attrs["plant_differs"] = np.bool_(False)
        f.attrs["Xi_convention"] = "intensity"
    rows = dict(summary_rows(collect_inputs([run / "simulation.h5"])))
    assert rows["simulated noise differs from the design"] == "Xi, Theta"
    assert rows["noise convention (how Xi is read)"] == "intensity"
    assert "simulated plant differs from the design" not in rows


# -- byte-stable output, the same in one process or two ----------------------------------------


@pytest.mark.slow
def test_a_rerun_writes_the_same_bytes(lti_run, tmp_path):
    # a second run into another directory (other paths, other `created` times in
    # the artifacts): every report file must come out byte for byte the same, so
    # that committed results stay clean under `git status`
    again = _run(tmp_path / "again")
    names = ["summary.md", "index.md", "states.png", "states_band.png", "inputs.png", "open_loop.png",
             "gains.png", "cost.png"]
    for name in names:
        assert (again / name).read_bytes() == (lti_run / name).read_bytes(), name
    write_report([again / n for n in ARTIFACTS], tmp_path / "one", processes=1)
    for name in names:
        assert (tmp_path / "one" / name).read_bytes() == (lti_run / name).read_bytes(), name


@pytest.mark.slow
def test_a_reused_figure_draws_the_same_bytes_as_a_new_one(lti_run, tmp_path):
    from dlqg_cli.report.canvas import save_figure

    inputs = collect_inputs([lti_run / n for n in ARTIFACTS])
    plan = {p.name: p for p in figure_plan(inputs)}
    assert {n for n, p in plan.items() if p.family} == {"states.png", "states_band.png", "open_loop.png"}
    for name in ("open_loop.png", "states.png", "states_band.png"):  # each after another on one figure
        save_figure(plan[name].draw(), tmp_path / f"reused_{name}")
    for name in ("states.png", "states_band.png", "open_loop.png"):
        fresh = {p.name: p for p in figure_plan(inputs)}[name].draw()  # a new plan draws on a new figure
        save_figure(fresh, tmp_path / name)
        assert (tmp_path / name).read_bytes() == (tmp_path / f"reused_{name}").read_bytes(), name


def test_an_error_in_the_second_process_comes_back_as_itself(tmp_path):
    from dlqg_cli.errors import ArtifactError, ConfigError

    def fail_artifact():
        raise ArtifactError(tmp_path / "x.h5", "dataset 'L' is wrong")

    def fail_config():
        raise ConfigError("cannot write here", source="out/")

    done = []
    with pytest.raises(ArtifactError, match="dataset 'L' is wrong") as err:
        render([lambda: done.append(1), fail_artifact], processes=2)
    assert err.value.path == str(tmp_path / "x.h5") and done == [1]
    with pytest.raises(ConfigError) as err:
        render([lambda: None, fail_config], processes=2)
    assert err.value.source == "out/"
    with pytest.raises(RuntimeError, match="ZeroDivisionError"):
        render([lambda: None, lambda: 1 / 0], processes=2)


# -- thinning lines to the pixel width ----------------------------------------------------------


def test_thinning_keeps_every_pixel_columns_range_and_the_end_points():
    rng = np.random.default_rng(1)
    K, columns = 100_003, 500
    x = np.linspace(0.0, 2.0, K)
    y = np.cumsum(rng.standard_normal(K))
    xs, ys = thin(x, y, columns)
    assert xs.size <= 4 * columns + K % columns and xs.size < K / 40
    assert np.all(np.diff(xs) > 0) and (xs[0], ys[0], xs[-1], ys[-1]) == (x[0], y[0], x[-1], y[-1])
    # each block of K // columns points: the same lowest and highest value drawn
    size = K // columns
    for b in range(columns):
        block = slice(b * size, (b + 1) * size)
        kept = (xs >= x[block][0]) & (xs <= x[block][-1])
        assert ys[kept].min() == y[block].min() and ys[kept].max() == y[block].max()
    short = np.arange(10.0)
    assert thin(short, short, columns)[0] is short  # a short line is drawn as it is


# -- imports --------------------------------------------------------------------------------


@pytest.mark.slow
def test_only_the_report_stage_imports_matplotlib(tmp_path):
    code = (
        "import sys; from dlqg_cli.config import load_config; from dlqg_cli import pipeline as p; "
        f"cfg = load_config({LTI!r}, ()); d = sys.argv[1]; "
        "t, _ = p.optimize_file(cfg, d + '/t.h5'); l = p.linearize_file(cfg, t, d + '/l.h5'); "
        "c, _ = p.design_file(cfg, l, d + '/c.h5'); p.simulate_file(cfg, c, d + '/s.h5', runs=8); "
        "print(','.join(m for m in ('matplotlib', 'PIL') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_many_gains_in_one_panel_are_told_apart_by_colour_and_dash():
    """A 6-state, 3-input plant has 18 regulator gains: past the cycle's ten colours the lines are dashed."""
    from dlqg_cli.artifacts import Artifact
    from dlqg_cli.report.figures import gains_figure

    N, n, m, p = 4, 6, 3, 2
    design = Artifact(Path("controller.h5"), "design", {"method": "digital", "model_name": "six-state"},
                      {"t_samples": np.linspace(0.0, 1.0, N + 1), "L": np.ones((N, m, n)), "H": np.ones((N, n, p))})
    fig = gains_figure(design)
    lines = [line for line in fig.axes[0].get_lines() if line.get_label().startswith("L[")]  # not the ticks
    styles = [(line.get_color(), line.get_linestyle()) for line in lines]
    assert len(lines) == m * n and len(set(styles)) == m * n, styles
    assert styles[3] == ("C3", "-") and styles[13] == ("C3", "--")  # past the ten colours: dashed
