"""Artifacts open in xarray (netCDF through h5netcdf) with named dimensions and coordinates.

Every axis of every dataset carries an HDF5 dimension scale, so
``xarray.open_dataset(path, engine="h5netcdf")`` needs no ``phony_dims``: the
dimensions are ``sample``, ``interval``, ``node``, ``state``, ``input``,
``output``, ... with the sampling instants, node times and names as
coordinates; ``units`` and ``description`` arrive as variable attributes. h5py
users and dlqg's own reader see the stage's datasets exactly as before.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from dlqg_cli.artifacts import read_artifact
from dlqg_cli.cli import app
from dlqg_cli.schema import COORDINATES, DATASETS, dimension_names

# found, not imported: importing xarray costs each test process a second at collection (fixture ``xr``)
pytestmark = pytest.mark.skipif(not (importlib.util.find_spec("xarray") and importlib.util.find_spec("h5netcdf")),
                                reason="xarray and h5netcdf (the test extra) are not installed")

runner = CliRunner()
ROOT = Path(__file__).resolve().parent.parent
LTI = str(ROOT / "configs" / "lti_double_integrator.toml")
FILES = {"optimize": "t.h5", "linearize": "l.h5", "design": "c.h5", "simulate": "s.h5", "sweep": "w.h5"}


@pytest.fixture(scope="module")
def xr():
    import xarray

    return xarray


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    d = tmp_path_factory.mktemp("xr")
    for args in (["optimize", LTI, "-o", str(d / "t.h5")], ["linearize", LTI, str(d / "t.h5"), "-o", str(d / "l.h5")],
                 ["design", LTI, str(d / "l.h5"), "-o", str(d / "c.h5")],
                 ["simulate", LTI, str(d / "c.h5"), "-o", str(d / "s.h5"), "--runs", "64"],
                 ["sweep", LTI, "--grid", "trajectory.segments=8,10", "--methods", "digital,discrete", "--runs",
                  "64", "-o", str(d / "w.h5")]):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
    return d


def _groups(path: Path) -> list[str]:
    with h5py.File(path) as f:
        return [""] + [k for k, v in f.items() if isinstance(v, h5py.Group)]


@pytest.mark.parametrize("stage", FILES)
def test_every_group_opens_without_phony_dims(made, stage, xr):
    for group in _groups(made / FILES[stage]):
        ds = xr.open_dataset(made / FILES[stage], engine="h5netcdf", group=group or None)
        assert ds.data_vars, group
        assert not [d for d in ds.sizes if str(d).startswith("phony_dim")], (stage, group, dict(ds.sizes))
        ds.close()


def test_the_controller_reads_as_a_labelled_dataset(made, xr):
    art = read_artifact(made / "c.h5", "design")
    with xr.open_dataset(made / "c.h5", engine="h5netcdf") as ds:
        assert ds["Phi"].dims == ("interval", "state", "state_col")
        assert ds["L"].dims == ("interval", "input", "state")
        assert ds["H"].dims == ("interval", "state", "output")
        assert ds["S"].dims == ("sample", "state", "state_col")
        assert ds["x_nodes"].dims == ("node", "state")
        # coordinates: the instants and names the artifact records
        np.testing.assert_array_equal(ds["sample"].values, art["t_samples"])
        np.testing.assert_array_equal(ds["interval"].values, art["t_samples"][:-1])
        assert list(ds["state"].values) == art.attrs["state_names"] == ["x1", "x2"]
        assert list(ds["input"].values) == art.attrs["input_names"]
        assert list(ds["output"].values) == art.attrs["output_names"]
        # the nodes of interval k are t_k + j T_k / s
        s = art.attrs["substeps"]
        np.testing.assert_allclose(ds["node"].values[::s], art["t_samples"], rtol=0, atol=1e-15)
        assert ds["node"].size == (art["t_samples"].size - 1) * s + 1
        # the values are the artifact's, selectable by name
        np.testing.assert_array_equal(ds["L"].sel(state="x2").values, art["L"][:, :, 1])
        assert ds["Gamma"].attrs["description"]
        assert list(np.atleast_1d(ds["t_samples"].attrs["units"])) == ["s"]


def test_units_and_descriptions_are_variable_attributes(made, xr):
    for stage in ("optimize", "linearize", "design", "simulate"):
        path = made / FILES[stage]
        with h5py.File(path) as f, xr.open_dataset(path, engine="h5netcdf") as ds:
            for name, var in ds.data_vars.items():
                for key in ("units", "description"):
                    if key in f[name].attrs:
                        assert key in var.attrs, (stage, name, key)


def test_the_simulation_groups_share_the_root_dimensions(made, xr):
    with xr.open_dataset(made / "s.h5", engine="h5netcdf", group="runs") as runs:
        assert runs["cost"].dims == ("run",) and runs.sizes["run"] == 64
        assert runs["final_error"].dims == ("run", "state")
    with xr.open_dataset(made / "s.h5", engine="h5netcdf", group="stored") as stored:
        assert stored["x"].dims == ("stored_run", "node", "state")
        assert stored["u"].dims == ("stored_run", "interval", "input")
    tree = xr.open_datatree(made / "s.h5", engine="h5netcdf")
    assert list(tree["runs"]["final_error"]["state"].values) == ["x1", "x2"]  # inherited from the root
    tree.close()


def test_the_sweep_is_a_point_by_method_table(made, xr):
    with xr.open_dataset(made / "w.h5", engine="h5netcdf") as ds:
        assert ds["mc_mean_cost"].dims == ("point", "method")
        assert list(ds["method"].values) == ["digital", "discrete"]
        assert ds["final_time"].dims == ("point",)
    with xr.open_dataset(made / "w.h5", engine="h5netcdf", group="grid") as grid:
        np.testing.assert_array_equal(grid["trajectory.segments"].values, [8, 10])
        assert grid["trajectory.segments"].dims == ("point",)


@pytest.mark.parametrize("stage", ["optimize", "linearize", "design", "simulate"])
def test_the_reader_sees_only_the_stage_datasets(made, stage):
    """The coordinates are not data: dlqg's reader (and its dataset digests) leave them out."""
    art = read_artifact(made / FILES[stage], stage)
    assert not set(art.data) & set(COORDINATES)
    assert set(art.data) <= set(DATASETS[stage])


def test_a_repeated_symbol_names_the_second_axis_col():
    assert dimension_names("design", "Rk", (5, 2, 2)) == ("interval", "input", "input_col")
    assert dimension_names("design", "hold/S", (3, 3)) == ("state", "state_col")
    # an axis the schema does not describe gets a name of its own
    assert dimension_names("design", "extra/thing", (4, 2)) == ("extra_thing_dim0", "extra_thing_dim1")


def test_a_sweep_over_a_vector_key_reads_back_and_merges(tmp_path, xr):
    """A vector grid column has an axis the schema does not name: its coordinate is no sweep dataset."""
    from dlqg_cli.sweep import read_sweep

    out = tmp_path / "v.h5"
    result = runner.invoke(app, ["sweep", LTI, "--grid", "cost.R0=[0.1],[0.2]", "--methods", "digital", "--runs",
                                 "64", "-o", str(out)])
    assert result.exit_code == 0, result.output
    table, art = read_sweep(out)  # checks every dataset against its recorded digest
    assert "grid/cost.R0" in art.data and not [k for k in art.data if k.endswith("_dim1")]
    with xr.open_dataset(out, engine="h5netcdf", group="grid") as grid:
        assert grid["cost.R0"].dims[0] == "point"


def test_a_delayed_current_design_names_every_axis(tmp_path, xr):
    """The augmented matrices of a delayed design read with named, labelled axes, not ``<name>_dim<i>``."""
    d, s = tmp_path, ["--set", "design.delay=0.05", "--set", "design.estimator=current"]
    for args in (["optimize", LTI, "-o", str(d / "t.h5")], ["linearize", LTI, str(d / "t.h5"), "-o", str(d / "l.h5")],
                 ["design", LTI, str(d / "l.h5"), "-o", str(d / "c.h5")]):
        result = runner.invoke(app, [*args, *s])
        assert result.exit_code == 0, result.output
    with xr.open_dataset(d / "l.h5", engine="h5netcdf") as lin:
        assert lin["A"].dims == ("subinterval", "grid_point", "state", "state_col")
    with xr.open_dataset(d / "c.h5", engine="h5netcdf") as ds:
        assert not [v for v in ds.variables for dim in ds[v].dims if "_dim" in str(dim)], dict(ds.sizes)
        assert ds["Omega"].dims == ("interval", "cost_variable", "cost_variable_col")
        assert ds["S_aug"].dims == ("sample", "augmented", "augmented_col")
        n, m = ds.sizes["state"], ds.sizes["input"]
        assert ds.sizes["augmented"] == n + m and ds.sizes["cost_variable"] == n + 2 * m
        held = [str(v) for v in ds["augmented"].values[n:]]
        assert held == [f"{u} (held)" for u in ds["input"].values]
