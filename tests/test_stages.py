"""The stage results: their tables are the schema's, they write and read themselves, and the stages
chained in memory give the numbers the file-to-file stages give."""

from __future__ import annotations

import dataclasses

import h5py
import numpy as np
import pytest

from dlqg_cli import schema
from dlqg_cli.config import load_config
from dlqg_cli.errors import ArtifactError
from dlqg_cli.simulate import Compensator
from dlqg_cli.stages.design import COMPENSATOR, Design, design
from dlqg_cli.stages.linearization import Linearization, linearize
from dlqg_cli.stages.simulation import Simulation, simulate
from dlqg_cli.stages.trajectory import Trajectory, optimize

RESULTS = {"optimize": Trajectory, "linearize": Linearization, "design": Design, "simulate": Simulation}


@pytest.fixture(scope="module")
def chain(lti_config):
    cfg = load_config(lti_config)
    traj = optimize(cfg)
    lin = linearize(cfg, traj)
    des = design(cfg, lin)
    sim = simulate(cfg, des, runs=64, seed=3)
    return cfg, traj, lin, des, sim


def test_the_schema_validates_by_the_stage_tables():
    for stage, cls in RESULTS.items():
        assert schema.DATASETS[stage] is cls.DATASETS, stage
        for name, spec in cls.DATASETS.items():
            # a unit is seconds or the model's per-column unit; a shape symbol names a dimension (D: diverged runs)
            assert spec.units in ("", "s", "state", "input", "output"), (stage, name)
            assert all(sym.partition("+")[0] in schema.DIMENSIONS or sym in ("D",)
                       for sym in spec.shape), (stage, name)


def test_the_compensator_table_fills_every_field_of_the_compensator():
    fields = {f.name for f in dataclasses.fields(Compensator) if f.default is dataclasses.MISSING}
    assert {v for v in COMPENSATOR.values() if v is not None} | {"substeps"} == fields
    assert set(COMPENSATOR) <= set(Design.DATASETS)
    from dlqg_cli.export.tables import REQUIRED

    assert set(REQUIRED) <= set(COMPENSATOR)


def test_each_result_writes_itself_and_reads_back_the_same(chain, tmp_path):
    for res in chain[1:]:
        written = res.to_artifact(tmp_path / f"{res.STAGE}.h5")
        assert written.path == tmp_path / f"{res.STAGE}.h5" and len(written.sha256) == 64
        back = type(res).from_artifact(written.path)
        assert back.sha256 == written.sha256 and back.dims == res.dims
        assert set(back.data) == set(res.data), res.STAGE
        for name in res.data:
            np.testing.assert_array_equal(back[name], res[name], err_msg=f"{res.STAGE} {name}")
        assert back.attrs["substeps"] == res.attrs["substeps"]
        with h5py.File(written.path) as f:  # the tables' units and descriptions are the file's
            for name, spec in res.DATASETS.items():
                if name in f and spec.description and name in res.descriptions:
                    assert f[name].attrs["description"] == res.descriptions[name], name


def test_a_later_stage_records_what_it_was_made_from(chain, tmp_path):
    cfg, traj, *_ = chain
    traj = traj.to_artifact(tmp_path / "trajectory.h5")
    lin = linearize(cfg, traj).to_artifact(tmp_path / "linear.h5")
    with h5py.File(lin.path) as f:
        assert list(f.attrs["input_sha256"]) == [traj.sha256]
        assert list(f.attrs["input_stages"]) == ["optimize"]


def test_a_result_reads_like_its_artifact(chain):
    _, traj, lin, des, sim = chain
    assert traj.t_samples is traj["t_samples"] and traj.substeps == traj.attr("substeps")
    assert (traj.n, traj.m, traj.p) == (2, 1, 1)
    assert des.L.shape == (des.t_samples.size - 1, 1, 2)
    assert sim["runs/cost"].shape == (64,) and sim.runs == 64
    assert "in memory" in repr(des) or "N=" in repr(des)
    with pytest.raises(AttributeError):
        traj.no_such_thing
    with pytest.raises(ArtifactError, match="in memory.*missing dataset 'nothing'"):
        traj["nothing"]


def test_a_stage_refuses_the_result_of_another_stage(chain):
    cfg, traj, lin, *_ = chain
    with pytest.raises(ArtifactError, match="'optimize' result, expected a 'linearize'"):
        design(cfg, traj)


def test_the_design_predicts_what_simulate_compares_with(chain):
    cfg, _, _, des, sim = chain
    from dlqg_cli.design import IntervalIntegrals, expected_cost_moments
    from dlqg_cli.stages.design import INTEGRALS

    noise, cost = cfg.noise, cfg.cost
    assert sim.predicted_cost == des.expected_cost
    # the stored open-loop prediction is the moment propagation with zero gains, recomputed here
    ii = IntervalIntegrals(**{k: des[k] for k in INTEGRALS})
    moments = expected_cost_moments(ii, np.zeros_like(des.L), des.H, des.C, noise.Theta, noise.Sigma0, des.dxhat0,
                                    cost.F0)
    assert des.expected_cost_open_loop == float(moments.cost)
    # and with gains the same propagation gives the closed-loop prediction (to rounding: the design's own
    # propagation sums the same terms, so 1e-12 relative is ample)
    closed = expected_cost_moments(ii, des.L, des.H, des.C, noise.Theta, noise.Sigma0, des.dxhat0, cost.F0)
    assert float(closed.cost) == pytest.approx(des.expected_cost, rel=1e-12)
    assert des.expected_cost_open_loop > des.expected_cost  # feedback helps: the nominal alone drifts
    open_sim = simulate(cfg, des, runs=64, seed=3, open_loop=True)
    assert open_sim.predicted_cost == des.expected_cost_open_loop


def test_the_chain_in_memory_gives_the_file_stages_numbers(chain, tmp_path):
    from dlqg_cli.artifacts import read_artifact
    from dlqg_cli.pipeline import design_file, linearize_file, optimize_file, simulate_file

    cfg, *results = chain
    paths = [tmp_path / f"{s}.h5" for s in ("t", "l", "d", "s")]
    optimize_file(cfg, paths[0])
    linearize_file(cfg, paths[0], paths[1])
    design_file(cfg, paths[1], paths[2])
    simulate_file(cfg, paths[2], paths[3], runs=64, seed=3)
    for res, path in zip(results, paths):
        art = read_artifact(path, res.STAGE)
        assert set(art.data) == set(res.data), res.STAGE
        for name in res.data:  # bit for bit: the same computation on the same numbers
            np.testing.assert_array_equal(art[name], res[name], err_msg=f"{res.STAGE} {name}")


def test_the_readme_artifact_table_names_the_stage_tables_datasets(repo_root):
    """Each row of the README's artifact table names only datasets its stage's table has, and (but
    for the design's, summarised in words) every dataset the table requires."""
    import re

    text = (repo_root / "README.md").read_text().split("\n## Artifacts\n", 1)[1].split("\n## ", 1)[0]
    extra = {"design": {"Qd", "Md", "Rd"}}  # written with the discrete method only
    for stage, cls in RESULTS.items():
        row = re.search(rf"^\| {stage} \| (.*) \|$", text, flags=re.M)
        assert row, stage
        datasets_part = re.split(r";? attributes | Attributes ", row.group(1))[0]
        named = {t for t in re.findall(r"`([A-Za-z_][\w/]*)`", datasets_part)}
        known = set(cls.DATASETS) | extra.get(stage, set())
        if stage == "linearize":
            known |= set(Trajectory.DATASETS)
        words = {"hold/", "description", "digital", "discrete", "emulated", "store_runs"}  # a group, words, keys
        assert named - words <= known, (stage, named - words - known)
        if stage != "design":
            required = {k for k, v in cls.DATASETS.items() if not v.optional}
            if stage == "linearize":  # "the above plus"
                required -= set(Trajectory.DATASETS)
            assert required <= named, (stage, required - named)


def test_a_result_as_an_artifact_is_what_reading_its_file_gives(chain, tmp_path):
    from dlqg_cli.artifacts import read_artifact

    for res in chain[1:]:
        written = res.to_artifact(tmp_path / f"{res.STAGE}.h5")
        mem, disk = written.as_artifact(), read_artifact(written.path, res.STAGE)
        assert mem.stage == disk.stage and mem.sha256 == disk.sha256 and mem.path == disk.path
        assert mem.units == disk.units, res.STAGE
        assert set(mem.attrs) == set(disk.attrs), (res.STAGE, set(mem.attrs) ^ set(disk.attrs))
        for key, value in disk.attrs.items():
            if key == "created":  # the file's clock
                continue
            got = mem.attrs[key]
            assert type(got) is type(value) and np.array_equal(got, value) if isinstance(value, np.ndarray) \
                else got == value and type(got) is type(value), (res.STAGE, key, got, value)
        assert set(mem.data) == set(disk.data)
        for name in disk.data:
            np.testing.assert_array_equal(mem.data[name], disk.data[name], err_msg=f"{res.STAGE} {name}")
