"""dlqg.sweep: the sweep in memory, its table as a result type, and the command line on the same function."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import numpy as np
import pytest

from sweep_helpers import LTI


@pytest.fixture(scope="module")
def small():
    """Two points of the double integrator, one method, a small Monte-Carlo: in memory, nothing written."""
    import dlqg_cli as dlqg

    cfg = dlqg.load_config(LTI)
    seen = []
    table = dlqg.sweep(cfg, {"trajectory.segments": [8, 10]}, methods="digital", runs=64, seed=3,
                       progress=lambda done, total: seen.append((done, total)))
    return cfg, table, seen


def test_the_sweep_runs_in_memory_and_writes_nothing(small, tmp_path, monkeypatch):
    import dlqg_cli as dlqg

    cfg, table, seen = small
    assert isinstance(table, dlqg.SweepTable) and table.path is None and table.complete
    assert (table.methods, table.runs, table.seed, table.points) == (("digital",), 64, 3, [0, 1])
    assert seen == [(0, 2), (1, 2), (2, 2)]
    rows = table.records()
    assert [(r["trajectory.segments"], r["method"], r["segments"]) for r in rows] == [(8, "digital", 8),
                                                                                     (10, "digital", 10)]
    assert all(r["ok"] and np.isfinite(r["mc_mean"]) for r in rows)
    # nothing on disk: no checkpoint, no artifact (the engine is given a path only as a name)
    monkeypatch.chdir(tmp_path)
    dlqg.sweep(cfg, {"trajectory.segments": [8]}, methods="digital", runs=8)
    assert list(tmp_path.iterdir()) == []


def test_each_record_is_what_the_stages_give_at_that_point(small):
    """A second method: the stage chain run by hand on the point's config gives the same numbers, bit for bit."""
    import dlqg_cli as dlqg

    cfg, table, _ = small
    for r in table.records():
        point = dlqg.override(cfg, {"trajectory.segments": r["trajectory.segments"]})
        des = dlqg.design(point, dlqg.linearize(point, dlqg.optimize(point)), method="digital")
        sim = dlqg.simulate(point, des, runs=64, seed=3)
        assert (r["predicted"], r["mc_mean"], r["mc_se"]) == (des.expected_cost, sim.mean_cost,
                                                              sim.cost_standard_error)


def test_the_table_writes_itself_and_reads_back(small, tmp_path):
    import dlqg_cli as dlqg

    _, table, _ = small
    written = table.to_artifact(tmp_path / "s.h5")
    assert written.path == tmp_path / "s.h5" and table.path is None
    assert {p.name for p in tmp_path.iterdir()} == {"s.h5", "s.md", "s.png"}
    for back in (dlqg.read(tmp_path / "s.h5"), dlqg.SweepTable.from_artifact(tmp_path / "s.h5")):
        assert isinstance(back, dlqg.SweepTable) and back.path == tmp_path / "s.h5"
        assert back == table  # every record, exactly (floats as stored)
    assert "1/1" not in repr(table) and "points=2" in repr(table)


def test_a_changed_sweep_artifact_is_refused_by_read(small, tmp_path):
    import h5py

    import dlqg_cli as dlqg
    from dlqg_cli.errors import ArtifactError

    _, table, _ = small
    path = table.to_artifact(tmp_path / "s.h5", figure=False).path
    with h5py.File(path, "r+") as f:
        f["mc_mean_cost"][0, 0] = 1.0
    with pytest.raises(ArtifactError, match="mc_mean_cost"):
        dlqg.read(path)


def test_the_dataframe_is_the_records_and_pandas_stays_optional(small, monkeypatch):
    _, table, _ = small
    fake = types.ModuleType("pandas")
    fake.DataFrame = types.SimpleNamespace(from_records=lambda records: ("frame", records))
    monkeypatch.setitem(sys.modules, "pandas", fake)
    assert table.to_dataframe() == ("frame", table.records())
    monkeypatch.setitem(sys.modules, "pandas", None)  # not installed
    with pytest.raises(ImportError, match="pip install pandas"):
        table.to_dataframe()


@pytest.mark.parametrize("kwargs, match", [
    ({"grid": {}}, "give the points to sweep"),
    ({"grid": {"segments": [8]}}, "dotted key"),
    ({"grid": {"trajectory.segments": 8}}, "non-empty list"),
    ({"grid": {"trajectory.segments": [8, 8]}}, "8 is given twice"),
    ({"grid": {"simulation.runs": [8, 16]}}, "give runs="),
    ({"grid": {"design.method": ["digital"]}}, "give methods="),
    ({"methods": "digital,psychic"}, "unknown method 'psychic'"),
    ({"runs": 0}, "at least 1"),
    ({"jobs": 0}, "at least 1"),
    ({"shard": (3, 2)}, "1 <= I <= K"),
    ({"resume": True}, "give output="),
    ({"grid": {"trajectory.segments": [8, -1]}}, "segments"),  # every point's config, before any work
])
def test_bad_arguments_are_one_line_errors_before_any_work(kwargs, match):
    import dlqg_cli as dlqg
    from dlqg_cli.errors import ConfigError

    args = {"grid": {"trajectory.segments": [8]}} | kwargs
    with pytest.raises(ConfigError, match=match):
        dlqg.sweep(dlqg.load_config(LTI), **args)


def test_a_model_object_needs_one_process(user_model):
    import dlqg_cli as dlqg
    from dlqg_cli.errors import ConfigError

    cfg = dlqg.make_config(user_model.DampedPendulum(), trajectory=dict(objective="time", x_initial=[0.0, 0.0],
                                                                          x_final=[1.0, 0.0], u_max=[5.0],
                                                                          segments=10))
    with pytest.raises(ConfigError, match="jobs=1"):
        dlqg.sweep(cfg, {"trajectory.segments": [8, 10]}, jobs=2)


@pytest.mark.slow
def test_the_api_and_the_command_line_give_the_same_sweep(tmp_path):
    """The same records from ``dlqg sweep`` and from ``dlqg.sweep(output=...)``; the API's checkpoint is gone."""
    from typer.testing import CliRunner

    import dlqg_cli as dlqg
    from dlqg_cli.cli import app

    cli = tmp_path / "cli.h5"
    result = CliRunner().invoke(app, ["sweep", LTI, "--grid", "trajectory.segments=8,10", "--runs", "64",
                                      "--seed", "3", "-o", str(cli)])
    assert result.exit_code == 0, result.output
    table = dlqg.sweep(dlqg.load_config(LTI), {"trajectory.segments": [8, 10]}, runs=64, seed=3,
                       output=tmp_path / "api.h5")
    assert table.path == tmp_path / "api.h5" and table.methods == ("digital", "discrete", "emulated")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["api.h5", "api.md", "api.png", "cli.h5", "cli.md",
                                                          "cli.png"]
    back = dlqg.read(cli)
    assert {k: r.numbers() for k, r in back.results.items()} == {k: r.numbers() for k, r in table.results.items()}
    # the API records the resolved config (a Config keeps no document), the CLI the file's text: all else agrees
    assert Path(tmp_path / "api.md").read_text() == Path(cli.with_suffix(".md")).read_text()
