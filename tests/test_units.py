"""Units are stored one per column, as an array of strings: a unit may hold a comma.

A dataset's ``units`` attribute is an HDF5 array of variable-length strings
(what plain h5py reads as an array of str): one unit per entry of the last
axis, or one unit for every entry. A unit containing a comma, written by a
run of an LTI plant, reads back through every reader: the artifact reader,
the schema check, plain h5py, the report's axis labels and every export
format.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.io

from dlqg_cli.artifacts import read_artifact, write_artifact
from dlqg_cli.config import load_config
from dlqg_cli.errors import ArtifactError
from dlqg_cli.export import export_controller
from dlqg_cli.pipeline import design_file, linearize_file, optimize_file, simulate_file

ROOT = Path(__file__).resolve().parent.parent
LTI = ROOT / "configs" / "lti_double_integrator.toml"
STATE_UNITS = ["m, from the wall", "m/s"]
INPUT_UNITS = ["N, net"]


def small(tmp_path: Path, units: dict, name: str = "a.h5") -> Path:
    # a stage without a schema of its own: only the container's rules (units among them) apply
    data = {"t_samples": np.array([0.0, 0.5, 1.0]), "u_nominal": np.zeros((2, 1)), "x_nominal": np.zeros((3, 2)),
            "x_nodes": np.zeros((3, 2)), "y_nominal": np.zeros((2, 1))}
    return write_artifact(tmp_path / name, "scratch", data, units=units, dims=(2, 1, 1))


def test_one_unit_per_column_is_an_array_of_strings_plain_h5py_reads(tmp_path):
    path = small(tmp_path, {"t_samples": "s", "x_nominal": STATE_UNITS, "u_nominal": ["N, net"],
                            "x_nodes": ["", ""], "y_nominal": ""})
    with h5py.File(path) as f:
        assert f["x_nominal"].attrs["units"].tolist() == STATE_UNITS
        assert f["t_samples"].attrs["units"].tolist() == ["s"]
        assert h5py.check_string_dtype(f["x_nominal"].attrs.get_id("units").dtype).encoding == "utf-8"
        assert "units" not in f["x_nodes"].attrs and "units" not in f["y_nominal"].attrs  # no units: none stored
    art = read_artifact(path, "scratch")
    assert art.units == {"t_samples": ["s"], "x_nominal": STATE_UNITS, "u_nominal": ["N, net"]}
    assert art.column_units("x_nominal") == STATE_UNITS
    assert art.column_units("t_samples") == ["s"] * 3 and art.column_units("x_nodes") == ["", ""]


def test_a_units_list_of_the_wrong_length_is_refused_on_writing_and_reading(tmp_path):
    with pytest.raises(ValueError, match="'x_nominal': 3 units for 2 columns"):
        small(tmp_path, {"x_nominal": ["m", "m/s", "kg"]})
    path = small(tmp_path, {"x_nominal": STATE_UNITS})
    with h5py.File(path, "a") as f:
        f["x_nominal"].attrs.create("units", ["m", "m/s", "kg"], dtype=h5py.string_dtype())
    with pytest.raises(ArtifactError, match=r"dataset 'x_nominal' has units \['m', 'm/s', 'kg'\], expected 1 unit "
                                            r"or 2 \(one per column of its last axis\)"):
        read_artifact(path, "scratch")
    with h5py.File(path, "a") as f:
        f["x_nominal"].attrs["units"] = np.array([1.0, 2.0])
    with pytest.raises(ArtifactError, match="dataset 'x_nominal' has a 'units' attribute of ndarray, expected an "
                                            "array of strings"):
        read_artifact(path, "scratch")


def test_a_single_string_of_an_older_writer_is_one_unit(tmp_path):
    path = small(tmp_path, {})
    with h5py.File(path, "a") as f:
        f["t_samples"].attrs["units"] = "s"
    assert read_artifact(path, "scratch").units == {"t_samples": ["s"]}


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("units")
    text = LTI.read_text().replace(
        "[output]", f"state_units = {json.dumps(STATE_UNITS)}\ninput_units = {json.dumps(INPUT_UNITS)}\n\n[output]", 1)
    (out / "lti.toml").write_text(text)
    cfg = load_config(out / "lti.toml")
    traj, _ = optimize_file(cfg, out / "trajectory.h5")
    lin = linearize_file(cfg, traj, out / "linear.h5")
    ctrl, _ = design_file(cfg, lin, out / "controller.h5")
    sim, _ = simulate_file(cfg, ctrl, out / "simulation.h5", runs=16)
    return {"trajectory": traj, "linear": lin, "controller": ctrl, "simulation": sim, "dir": out}


@pytest.mark.slow
def test_a_unit_with_a_comma_reads_back_from_every_stage(run):
    for stage in ("trajectory", "linear", "controller", "simulation"):
        art = read_artifact(run[stage], ("optimize", "linearize", "design", "simulate"))
        assert art.attrs["state_units"] == STATE_UNITS and art.attrs["input_units"] == INPUT_UNITS, stage
        assert art.column_units("x_nominal") == STATE_UNITS and art.units["t_samples"] == ["s"], stage
        with h5py.File(run[stage]) as f:
            assert f["x_nominal"].attrs["units"].tolist() == STATE_UNITS, stage
    sim = read_artifact(run["simulation"], "simulate")
    assert sim.column_units("stored/x") == STATE_UNITS and sim.column_units("runs/peak_input") == INPUT_UNITS
    assert sim.column_units("stored/y") == ["m, from the wall"]  # the measured position
    ctrl = read_artifact(run["controller"], "design")
    assert ctrl.column_units("dxhat0") == STATE_UNITS and ctrl.column_units("u_nominal") == INPUT_UNITS


@pytest.mark.slow
def test_a_unit_with_a_comma_labels_the_report_axes(run):
    from dlqg_cli.report import collect_inputs
    from dlqg_cli.report.figures import figure_plan

    inputs = collect_inputs([run["simulation"], run["controller"]])
    states = next(p for p in figure_plan(inputs) if p.name == "states.png").draw()
    labels = [ax.get_ylabel() for ax in states.axes if ax.get_ylabel()]
    assert any(label.startswith("x1 [m, from the wall]") for label in labels), labels
    assert any(label.startswith("x2 [m/s]") for label in labels), labels
    inp = next(p for p in figure_plan(inputs) if p.name == "inputs.png").draw()
    assert any(ax.get_ylabel().startswith("u1 [N, net]") for ax in inp.axes), [ax.get_ylabel() for ax in inp.axes]


@pytest.mark.slow
def test_a_unit_with_a_comma_reaches_every_export_format(run, tmp_path):
    (mat,) = export_controller(run["controller"], "mat", tmp_path).paths
    m = scipy.io.loadmat(mat)
    assert [str(c[0]) for c in m["state_units"][0]] == STATE_UNITS
    assert [str(c[0]) for c in m["input_units"][0]] == INPUT_UNITS
    (js,) = export_controller(run["controller"], "json", tmp_path).paths
    doc = json.loads(js.read_text())
    assert doc["state_units"] == STATE_UNITS and doc["input_units"] == INPUT_UNITS
    header, _ = export_controller(run["controller"], "c", tmp_path, name="ctl").paths
    assert " * States:  x1 [m, from the wall], x2 [m/s]\n" in header.read_text()
    assert " * Inputs:  u1 [N, net]\n" in header.read_text()
