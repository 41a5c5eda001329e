"""`dlqg sweep`: any key, one status per (point, method), outputs, shards, resume and their refusals."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from dlqg_cli.artifacts import read_artifact
from dlqg_cli.cli import app
from dlqg_cli.errors import ArtifactError, ConfigError
from dlqg_cli.sweep import checkpoint_dir, parse_grid_option, parse_methods
from sweep_helpers import LTI, MSD, assert_same_sweep

runner = CliRunner()
FAST = ["--runs", "64", "--methods", "digital,emulated"]


def _sweep(*args: str):
    return runner.invoke(app, ["sweep", *args])


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """An uninterrupted, unsharded sweep of three sample times (the reference of several tests)."""
    out = tmp_path_factory.mktemp("base") / "sweep.h5"
    r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "-o", str(out))
    assert r.exit_code == 0, r.output
    return out


# -- the grid ------------------------------------------------------------------


def test_grid_values_are_toml_and_arrays_keep_their_commas():
    assert parse_grid_option("trajectory.u_max=[20, 7.2],[25,9]").values == ([20, 7.2], [25, 9])
    assert parse_grid_option("trajectory.sample_time=0.05,1e-1").values == (0.05, 0.1)
    assert parse_grid_option("design.method=digital,discrete").values == ("digital", "discrete")  # bare words
    assert parse_grid_option('model.kind="lti"').values == ("lti",)
    for bad, says in [("trajectory.u_max=", "at least one value"), ("u_max=1,2", "dotted key"),
                      ("cost.R0=[1,", r"'\[1,' is not a TOML value"), ("cost.R0=1,1.0", "given twice"),
                      ("nokey", "KEY=V1,V2")]:
        with pytest.raises(ConfigError, match=says):
            parse_grid_option(bad)


@pytest.mark.slow
def test_two_keys_sweep_their_cartesian_product_with_one_column_each(tmp_path):
    out = tmp_path / "grid.h5"
    r = _sweep(LTI, "--grid", "trajectory.sample_time=0.2,0.25", "--grid", "cost.R0=[0.1],[1.0]",
               "--runs", "64", "--methods", "digital", "-o", str(out))
    assert r.exit_code == 0, r.output
    art = read_artifact(out, "sweep")
    np.testing.assert_array_equal(art["grid/trajectory.sample_time"], [0.2, 0.2, 0.25, 0.25])
    np.testing.assert_array_equal(art["grid/cost.R0"], [[0.1], [1.0], [0.1], [1.0]])
    assert art.attrs["grid_keys"] == ["trajectory.sample_time", "cost.R0"]
    header = out.with_suffix(".md").read_text().splitlines()[2]
    assert header.startswith("| trajectory.sample_time | cost.R0 | N |")
    # independent truth: the last point chained by hand through the stages with --set
    d = tmp_path / "byhand"
    sets = ["--set", "trajectory.segments=none", "--set", "trajectory.sample_time=0.25", "--set", "cost.R0=[1.0]"]
    for args in (["optimize", LTI, "-o", str(d / "t.h5")], ["linearize", LTI, str(d / "t.h5"), "-o", str(d / "l.h5")],
                 ["design", LTI, str(d / "l.h5"), "-o", str(d / "c.h5")],
                 ["simulate", LTI, str(d / "c.h5"), "-o", str(d / "s.h5"), "--runs", "64"]):
        assert runner.invoke(app, [*args, *sets]).exit_code == 0, args
    sim = read_artifact(d / "s.h5", "simulate").attrs
    assert art["predicted_cost"][3, 0] == sim["predicted_cost"] and art["mc_mean_cost"][3, 0] == sim["mean_cost"]
    assert art["segments"][3] == read_artifact(d / "t.h5", "optimize").attrs["segments"]


@pytest.mark.slow
def test_sample_times_is_shorthand_for_the_sample_time_grid(tmp_path, base):
    out = tmp_path / "g.h5"
    r = _sweep(LTI, "--grid", "trajectory.sample_time=0.2,0.25,0.4", *FAST, "-o", str(out))
    assert r.exit_code == 0, r.output
    assert_same_sweep(out, base)


# -- one status per (point, method) --------------------------------------------


@pytest.mark.slow
def test_a_failed_method_keeps_the_other_methods_of_its_point(tmp_path, monkeypatch):
    # A Riccati breakdown of one method is injected in the design stage only (no built-in case
    # breaks down reliably): what is tested is the sweep's bookkeeping around it.
    import dlqg_cli.stages.design as stage
    from dlqg_cli.errors import NumericalError

    real = stage.design

    def design(cfg, lin, *, method=None, **kw):
        if method == "emulated" and cfg.trajectory.sample_time == 0.2:
            raise NumericalError("emulated: the continuous Riccati solution K(t) blew up at k=1")
        return real(cfg, lin, method=method, **kw)

    monkeypatch.setattr(stage, "design", design)
    cfg = tmp_path / "msd.toml"
    cfg.write_text(MSD)
    out = tmp_path / "msd.h5"
    r = _sweep(str(cfg), "--sample-times", "0.1,0.2", "-o", str(out), "--json")
    assert r.exit_code == 0, r.output
    art = read_artifact(out, "sweep")
    ok = art["ok"]
    np.testing.assert_array_equal(ok, [[True, True, True], [True, True, False]])
    assert art["stage"][1, 2] == "design" and art["exit_code"][1, 2] == 1 and "Riccati" in art["reason"][1, 2]
    assert np.isfinite(art["mc_mean_cost"][1, :2]).all() and math.isnan(art["mc_mean_cost"][1, 2])
    assert np.isfinite(art["predicted_cost"][1, :2]).all() and art["segments"][1] > 0
    assert "5 of 6 (point, method) results; 1 failed" in r.stderr
    assert "1 x failed in design (exit 1): emulated" in r.stderr
    failed = json.loads(r.stdout)["failed"]
    assert [(f["point"], f["method"], f["stage"]) for f in failed] == [(1, "emulated", "design")]


@pytest.mark.slow
def test_no_result_at_any_point_exits_1_with_the_reasons_kept(tmp_path):
    out = tmp_path / "s.h5"
    r = _sweep(LTI, "--sample-times", "0.05,0.1", "--runs", "64", "--methods", "digital",
               "--set", "trajectory.max_segments=5", "-o", str(out))
    assert r.exit_code == 1 and "every point failed; reasons in" in r.stderr and "optimize" in r.stderr
    assert "0 of 2 (point, method) results; 2 failed" in r.stderr
    assert out.exists() and "failed in optimize" in out.with_suffix(".md").read_text()


@pytest.mark.slow
def test_a_point_without_any_result_fails_the_sweep_though_others_have_results(tmp_path):
    # CI reads the exit code: a grid with a hole in it must not pass. T = 0.05 needs 40 intervals
    # (t_f = 2 s) and max_segments = 5 refuses it; T = 0.5 needs 4 and succeeds.
    out = tmp_path / "s.h5"
    r = _sweep(LTI, "--sample-times", "0.05,0.5", "--runs", "64", "--methods", "digital",
               "--set", "trajectory.max_segments=5", "-o", str(out))
    assert r.exit_code == 1, r.output
    assert "1 of 2 points have no result" in r.stderr and "trajectory.sample_time=0.05: optimize" in r.stderr
    art = read_artifact(out, "sweep")  # the point that has a result is kept, with the failure beside it
    np.testing.assert_array_equal(art["ok"], [[False], [True]])
    assert np.isfinite(art["mc_mean_cost"][1, 0])


# -- options checked before any work -------------------------------------------


@pytest.mark.parametrize("methods, says", [("", "give at least one"), ("digital,digital", "digital is given twice"),
                                           ("digital,lqr", "unknown method 'lqr'"), (" , ", "give at least one")])
def test_methods_are_checked_before_any_work(tmp_path, methods, says):
    out = tmp_path / "s.h5"
    r = _sweep(LTI, "--sample-times", "0.2", "--methods", methods, "-o", str(out))
    assert r.exit_code == 2 and "--methods" in r.output and says in r.output, r.output
    assert not any(tmp_path.iterdir())  # nothing computed, nothing written
    assert parse_methods("emulated, digital") == ("emulated", "digital")


@pytest.mark.parametrize("args, says", [
    (["--sample-times", "0.2", "--shard", "3/2"], "--shard: expected I/K with 1 <= I <= K"),
    (["--sample-times", "0.2", "--scheduler", "local:0"], "--scheduler: expected local:W"),
    (["--sample-times", "0.2", "--scheduler", "local:2", "-j", "2"], "choose one"),
    (["--sample-times", "0.2", "--grid", "trajectory.sample_time=0.3"], "swept twice"),
    ([], "give the points to sweep"),
    (["--sample-times", "0.2,-1"], "positive finite"),
    (["--grid", "trajectory.u_max=[1.0],[-1.0]"], "u_max=[-1.0]"),  # every point's config, before any work
    (["--grid", "simulation.runs=64,128"], "give --runs"),
    (["--grid", "design.method=digital,discrete"], "design.method cannot be swept: give --methods"),
    (["--sample-times", "0.2", "--scheduler", "foo"], "--scheduler: expected a scheduler address"),
    (["--grid", "trajectory.sample_time=0.05,abc"], "'abc' is not a TOML value; a string among other values needs quotes"),
    (["--sample-times", "0.05,,0.07"], "an empty value (two commas in a row"),
    (["--sample-times", ""], "expected T1,T2,... with at least one value"),  # not dask's ValueError
    (["--sample-times", "0.2", "--scheduler", "tcp://host"], "PROTOCOL://HOST:PORT"),
])
def test_bad_options_are_usage_errors_before_any_work(tmp_path, args, says):
    r = _sweep(LTI, *args, "--runs", "64", "-o", str(tmp_path / "s.h5"))
    assert r.exit_code == 2 and says in " ".join(r.output.split()) and "Traceback" not in r.output, r.output
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("args, cpus, started, says", [
    (["-j", "1000", "--sample-times", "0.25", "--methods", "digital"], 8, "in process",
     "sweep: --jobs 1000 capped to 1 worker: the sweep has 1 (point, method) result to compute"),
    (["-j", "40", "--sample-times", "0.2,0.25,0.4", "--methods", "digital,emulated"], 2, "pool 2",
     "sweep: --jobs 40 capped to 2 workers: 2 CPUs are usable"),
    (["--scheduler", "local:16", "--sample-times", "0.2,0.25", "--methods", "digital"], 8, "dask local:2",
     "sweep: --scheduler local:16 capped to 2 workers: the sweep has 2 (point, method) results to compute"),
    (["-j", "2", "--sample-times", "0.2,0.25", "--methods", "digital"], 2, "pool 2", None),
])
def test_workers_are_capped_to_the_results_to_compute_and_the_usable_cpus(tmp_path, monkeypatch, args, cpus,
                                                                         started, says):
    from dlqg_cli.sweep import engine

    seen = []

    class Pool(engine.Engine):  # runs in this process: what matters is how many workers were asked for
        def __init__(self, workers):
            seen.append(f"pool {workers}")
            self.workers = workers

    class Dask(engine.Engine):
        def __init__(self, scheduler):
            seen.append(f"dask {scheduler}")

    monkeypatch.setattr(engine, "usable_cpus", lambda: cpus, raising=False)
    monkeypatch.setattr(engine, "_PoolEngine", Pool)
    monkeypatch.setattr(engine, "_DaskEngine", Dask)
    r = _sweep(LTI, *args, "--runs", "64", "-o", str(tmp_path / "s.h5"))
    assert r.exit_code == 0, r.output
    assert seen == ([] if started == "in process" else [started])
    capped = [line for line in r.stderr.splitlines() if "capped" in line]
    assert capped == ([says] if says else [])


@pytest.mark.slow
def test_a_file_of_the_user_s_where_the_table_or_figure_would_go_is_never_replaced(tmp_path):
    out = tmp_path / "notes.h5"
    for beside in (out.with_suffix(".md"), out.with_suffix(".png")):
        beside.write_text("my own notes\n")
        r = _sweep(LTI, "--sample-times", "0.25", "--runs", "64", "--methods", "digital", "-o", str(out))
        assert r.exit_code == 2 and f"{beside}: exists and is not a dlqg sweep's" in r.stderr, r.output
        assert beside.read_text() == "my own notes\n" and not out.exists()  # refused before any work
        beside.unlink()
    r = _sweep(LTI, "--sample-times", "0.25", "--runs", "64", "--methods", "digital", "-o", str(out))
    assert r.exit_code == 0, r.output
    out.with_suffix(".md").unlink()  # the figure beside the sweep artifact is still known as the sweep's
    r = _sweep(LTI, "--sample-times", "0.25", "--runs", "64", "--methods", "digital", "-o", str(out))
    assert r.exit_code == 0, r.output  # a sweep replaces its own table and figure
    shard = tmp_path / "shard.h5"
    assert _sweep(LTI, "--sample-times", "0.25", "--runs", "64", "--methods", "digital", "-o", str(shard)).exit_code == 0
    merged = tmp_path / "merged.h5"
    merged.with_suffix(".png").write_text("a picture of mine\n")
    r = runner.invoke(app, ["sweep-merge", str(shard), "-o", str(merged)])
    assert r.exit_code == 2 and "merged.png: exists and is not a dlqg sweep's figure" in r.stderr, r.output


@pytest.mark.slow
def test_a_resumed_subset_keeps_the_checkpoint_of_the_rest(tmp_path, base):
    # a checkpoint of the whole grid, resumed for one shard or fewer methods: the others'
    # results must survive for their own --resume (they were deleted with the checkpoint)
    out = tmp_path / "s.h5"
    ck = _partial_checkpoint(base, out, [0, 1, 2], marker=777.0)  # all 6 (point, method) results done
    for subset in (["--shard", "2/2"], ["--methods", "digital"]):
        r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, *subset, "--resume", "-o", str(out))
        assert r.exit_code == 0 and f"{ck} is kept: it holds" in r.stderr, r.output
        assert len(list(ck.glob("p*.json"))) == 6
    r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "--resume", "-o", str(out))  # the whole sweep
    assert r.exit_code == 0 and "is kept" not in r.stderr and not ck.exists(), r.output
    assert (read_artifact(out, "sweep")["mc_mean_cost"] == 777.0).all()  # all from the checkpoint


def test_runs_default_to_simulation_runs(tmp_path):
    out = tmp_path / "s.h5"
    r = _sweep(LTI, "--sample-times", "0.25", "--methods", "digital", "--set", "simulation.runs=70", "-o", str(out))
    assert r.exit_code == 0, r.output
    assert read_artifact(out, "sweep").attrs["runs"] == 70
    assert "(70 runs per point and method)" in out.with_suffix(".md").read_text()


# -- where the outputs go ------------------------------------------------------


def test_output_naming_a_directory_is_refused_with_the_file_to_use(tmp_path):
    # as for every stage: -o DIR/ is refused, not guessed (a guess would write DIR, DIR.md and DIR.png)
    r = _sweep(LTI, "--sample-times", "0.25", *FAST, "-o", f"{tmp_path / 'd'}/")
    assert r.exit_code == 2 and "names a directory" in r.stderr and f"-o {tmp_path / 'd'}/sweep.h5" in r.stderr
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("name", ["x.md", "y.png", "Y.PNG"])
def test_output_naming_the_table_or_figure_is_refused(tmp_path, name):
    r = _sweep(LTI, "--sample-times", "0.25", *FAST, "-o", str(tmp_path / name))
    assert r.exit_code == 2 and "not its" in r.stderr and str(tmp_path / name) in r.stderr
    assert not any(tmp_path.iterdir())


def test_output_that_is_the_config_is_refused(tmp_path):
    cfg = tmp_path / "c.toml"
    shutil.copy(LTI, cfg)
    before = cfg.read_bytes()
    r = _sweep(str(cfg), "--sample-times", "0.25", *FAST, "-o", str(cfg))
    assert r.exit_code == 2 and "is also an input" in r.stderr
    (tmp_path / "link.h5").symlink_to(cfg)
    r = _sweep(str(cfg), "--sample-times", "0.25", *FAST, "-o", str(tmp_path / "link.h5"))
    assert r.exit_code == 2 and "is also an input" in r.stderr
    (tmp_path / "t.md").symlink_to(cfg)  # the table beside -o t.h5 would overwrite the config
    r = _sweep(str(cfg), "--sample-times", "0.25", *FAST, "-o", str(tmp_path / "t.h5"))
    assert r.exit_code == 2 and "is also an input" in r.stderr and "t.md" in r.stderr
    assert cfg.read_bytes() == before


@pytest.mark.slow
def test_progress_is_one_plain_line_per_point_when_stderr_is_not_a_terminal(base, tmp_path):
    r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "-o", str(tmp_path / "s.h5"))
    lines = [line for line in r.stderr.splitlines() if line.startswith("sweep: point ")]
    # the point's place in the grid, and (in this process, points finish in order) how far the run is
    assert [line.split()[2] for line in lines] == ["1/3", "2/3", "3/3"], r.stderr
    assert [line.endswith(f"({k} of 3 done)") for k, line in enumerate(lines, 1)] == [True] * 3, r.stderr
    assert all("digital " in line and "emulated " in line for line in lines)


# -- shards ----------------------------------------------------------------------


@pytest.mark.slow
def test_shards_merge_into_the_unsharded_sweep_bit_for_bit(tmp_path, base):
    shards = []
    for i in (1, 2):
        shards.append(tmp_path / f"s{i}.h5")
        r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "--shard", f"{i}/2", "-o", str(shards[-1]))
        assert r.exit_code == 0, r.output
    np.testing.assert_array_equal(read_artifact(shards[0], "sweep")["point"], [0, 2])
    np.testing.assert_array_equal(read_artifact(shards[1], "sweep")["point"], [1])
    empty = tmp_path / "s4.h5"  # more shards than points: an empty shard is no error
    r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "--shard", "4/4", "-o", str(empty))
    assert r.exit_code == 0 and read_artifact(empty, "sweep")["point"].size == 0, r.output
    merged = tmp_path / "merged.h5"
    r = runner.invoke(app, ["sweep-merge", str(shards[1]), str(shards[0]), "-o", str(merged)])
    assert r.exit_code == 0, r.output
    assert_same_sweep(merged, base)
    # refusals: a shard missing, a shard twice, a shard of another config or grid
    r = runner.invoke(app, ["sweep-merge", str(shards[0]), "-o", str(tmp_path / "m.h5")])
    assert r.exit_code == 2 and "shard 2/2 is missing" in r.stderr
    r = runner.invoke(app, ["sweep-merge", str(shards[0]), str(shards[0]), "-o", str(tmp_path / "m.h5")])
    assert r.exit_code == 3 and "is shard 1/2 again" in r.stderr
    for extra, what in ((["--set", "cost.R0=[0.2]"], "config"), (["--sample-times", "0.2,0.25,0.5"], "grid")):
        other = tmp_path / "other.h5"
        args = ["--sample-times", "0.2,0.25,0.4"] if "--sample-times" not in extra else []
        r = _sweep(LTI, *args, *extra, *FAST, "--shard", "2/2", "-o", str(other))
        assert r.exit_code == 0, r.output
        r = runner.invoke(app, ["sweep-merge", str(shards[0]), str(other), "-o", str(tmp_path / "m.h5")])
        assert r.exit_code == 3 and f"{other}: is a shard of another sweep" in r.stderr and what in r.stderr
    assert not (tmp_path / "m.h5").exists()


# -- checkpoints and --resume ----------------------------------------------------


def _partial_checkpoint(base: Path, out: Path, points: list[int], marker: float) -> Path:
    """The checkpoint a sweep to ``out`` leaves after ``points``, with a marker as their MC mean."""
    r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "--shard", "1/1", "-o", str(out))
    assert r.exit_code == 0
    ck = checkpoint_dir(out)
    assert not ck.exists()  # removed once the artifact holds everything
    # rebuild the checkpoint the run had before its last points, from what it wrote
    from dlqg_cli.sweep import config_identity
    from dlqg_cli.sweep.checkpoint import Checkpoint
    from dlqg_cli.sweep.output import read_sweep

    table, _ = read_sweep(out)
    import tomllib

    data = tomllib.loads(Path(LTI).read_text())
    c = Checkpoint(out, {"config_toml": config_identity(data), "grid": table.grid.to_json(), "runs": 64, "seed": 0})
    c.start()
    for (i, m), rec in table.results.items():
        if i in points:
            rec.mc_mean = marker
            c.save(rec)
    out.unlink()
    return ck


@pytest.mark.slow
def test_resume_recomputes_nothing_that_is_done(tmp_path, base):
    out = tmp_path / "s.h5"
    _partial_checkpoint(base, out, [0, 2], marker=12345.0)
    (checkpoint_dir(out) / ".p000001.digital.json.dead.tmp").write_text("{half")  # a kill -9 during a write
    r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "--resume", "-o", str(out))
    assert r.exit_code == 0, r.output
    assert "resuming, 4 of 6 (point, method) results already done" in r.stderr
    mc = read_artifact(out, "sweep")["mc_mean_cost"]
    assert (mc[[0, 2]] == 12345.0).all()  # taken from the checkpoint, not recomputed
    np.testing.assert_array_equal(mc[1], read_artifact(base, "sweep")["mc_mean_cost"][1])
    assert not checkpoint_dir(out).exists()


@pytest.mark.slow
def test_resume_after_a_finished_sweep_recomputes_nothing(tmp_path, base):
    from dlqg_cli.sweep.output import read_sweep, write_sweep

    out = tmp_path / "s.h5"
    table, _ = read_sweep(base)
    table.results[(0, table.methods[0])].mc_mean = 12345.0  # a marker: recomputed numbers would not have it
    write_sweep(table, out, figure=False)  # (written, not edited in place: its digests must match)
    r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "--resume", "-o", str(out))
    assert r.exit_code == 0 and "resuming, 6 of 6" in r.stderr, r.output
    assert read_artifact(out, "sweep")["mc_mean_cost"][0, 0] == 12345.0


@pytest.mark.slow
def test_a_checkpoint_without_resume_is_refused(tmp_path, base):
    out = tmp_path / "s.h5"
    ck = _partial_checkpoint(base, out, [0], marker=1.0)
    r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "-o", str(out))
    assert r.exit_code == 2 and f"{ck}: holds the results of an unfinished sweep: pass --resume" in r.stderr


@pytest.mark.slow
def test_a_checkpoint_of_another_config_or_version_is_refused_with_exit_3(tmp_path, base):
    out = tmp_path / "s.h5"
    ck = _partial_checkpoint(base, out, [0], marker=1.0)
    r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "--resume", "-o", str(out), "--set", "cost.R0=[0.2]")
    assert r.exit_code == 3 and f"error: {ck}: was made under another config (cost.R0" in r.stderr, r.stderr
    r = _sweep(LTI, "--sample-times", "0.2,0.4", *FAST, "--resume", "-o", str(out))
    assert r.exit_code == 3 and "was made with another grid" in r.stderr
    r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "--runs", "65", "--resume", "-o", str(out))
    assert r.exit_code == 3 and "was made with runs = 64" in r.stderr
    manifest = json.loads((ck / "manifest.json").read_text())
    (ck / "manifest.json").write_text(json.dumps(manifest | {"dlqg_version": "0.0.1"}))
    r = _sweep(LTI, "--sample-times", "0.2,0.25,0.4", *FAST, "--resume", "-o", str(out))
    assert r.exit_code == 3 and "was made by dlqg 0.0.1" in r.stderr
    assert not out.exists()


def test_resume_over_a_finished_sweep_of_another_grid_runs_or_config_is_refused_with_exit_3(tmp_path, base):
    out = tmp_path / "s.h5"
    shutil.copy(base, out)
    before = out.read_bytes()
    for args, says in [(["--sample-times", "0.2,0.4", *FAST], "was made with another grid"),
                       (["--sample-times", "0.2,0.25,0.4", *FAST, "--runs", "65"], "was made with runs = 64"),
                       (["--sample-times", "0.2,0.25,0.4", *FAST, "--seed", "7"], "was made with seed = "),
                       (["--sample-times", "0.2,0.25,0.4", *FAST, "--set", "cost.R0=[0.2]"],
                        "was made under another config (cost.R0")]:
        r = _sweep(LTI, *args, "--resume", "-o", str(out))
        assert r.exit_code == 3 and f"error: {out}: {says}" in r.stderr, r.output
        assert out.read_bytes() == before  # neither recomputed nor replaced
        assert not checkpoint_dir(out).exists()


@pytest.mark.slow
def test_the_artifact_reads_back_exactly(base):
    from dlqg_cli.sweep.output import read_sweep

    table, _ = read_sweep(base)
    with h5py.File(base) as f:
        assert [table.results[(i, "digital")].mc_mean for i in table.points] == list(f["mc_mean_cost"][:, 0])


def test_the_readme_sweep_commands_run_as_printed():
    # an elided list such as `--sample-times 0.03,0.04,...,0.1` would not parse: run each as printed
    import re
    import shlex

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    blocks = "\n".join(re.findall(r"```(?:sh|yaml)\n(.*?)\n```", readme, flags=re.S))
    commands = [line.split("dlqg ", 1)[1] for line in blocks.splitlines() if "dlqg sweep " in line]
    assert len(commands) >= 3, commands
    for text in commands:
        args = shlex.split(text.replace("${{ matrix.shard }}", "2"))
        r = runner.invoke(app, [*args, "--dry-run"])
        assert r.exit_code == 0, (text, r.output)
        assert r.stderr.count("sweep: point ") >= 2 and "error" not in r.stderr, r.stderr


@pytest.mark.slow
def test_a_long_stage_logs_a_plain_line_every_few_seconds_when_stderr_is_not_a_terminal(tmp_path, monkeypatch):
    from dlqg_cli.cli.console import progress_bar

    monkeypatch.setattr(progress_bar, "LOG_EVERY", 0.0)  # every update, instead of every 5 s
    d = tmp_path
    for args in (["optimize", LTI, "-o", str(d / "t.h5")], ["linearize", LTI, str(d / "t.h5"), "-o", str(d / "l.h5")],
                 ["design", LTI, str(d / "l.h5"), "-o", str(d / "c.h5")]):
        assert runner.invoke(app, args).exit_code == 0
    r = runner.invoke(app, ["simulate", LTI, str(d / "c.h5"), "-o", str(d / "s.h5"), "--runs", "3000",
                            "--set", "simulation.chunk_size=1000"])
    assert r.exit_code == 0, r.output
    lines = [line for line in r.stderr.splitlines() if line.startswith("simulate: ") and "/3000" in line]
    assert lines[-2:] == ["simulate: 2048/3000", "simulate: 3000/3000"], r.stderr
    assert "\x1b[" not in r.stderr  # plain text: no terminal control codes in a log


def test_ci_installs_the_extra_the_dask_tests_need():
    root = Path(__file__).resolve().parent.parent
    assert "'.[test,distributed,robots]'" in (root / ".ci" / "run").read_text()
    assert "'.[test,distributed,robots]'" in (root / "README.md").read_text().split("```sh")[2]  # the test command


def test_ctrl_c_while_the_artifact_is_written_keeps_the_checkpoint_and_says_so(tmp_path, monkeypatch):
    import dlqg_cli.sweep as sweep_pkg

    def interrupted(*args, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(sweep_pkg, "write_sweep", interrupted)  # Ctrl-C once every result is computed
    out = tmp_path / "s.h5"
    r = _sweep(LTI, "--sample-times", "0.25", "--runs", "64", "--methods", "digital", "-o", str(out))
    assert r.exit_code == 130, r.output
    assert r.stderr.splitlines()[-1] == (f"error: interrupted; all 1 (point, method) results are kept in "
                                         f"{checkpoint_dir(out)}: rerun with --resume to finish")
    assert len(list(checkpoint_dir(out).glob("p*.json"))) == 1 and not out.exists()


def test_a_checkpoint_is_refused_once_a_urdf_it_was_made_from_changed(tmp_path, config_path):
    import shutil
    import tomllib

    from dlqg_cli.sweep import SweepSpec, make_grid, parse_grid_option, sweep_identity
    from dlqg_cli.sweep.checkpoint import Checkpoint

    pytest.importorskip("pinocchio")
    src = config_path("ibm7535_urdf")
    shutil.copytree(src.parent / "robots", tmp_path / "robots")
    spec = SweepSpec(data=tomllib.loads(src.read_text()), source=str(src), base_dir=str(tmp_path),
                     grid=make_grid([parse_grid_option("trajectory.sample_time=0.07,0.08")]), methods=("digital",),
                     runs=8, seed=0)
    identity = sweep_identity(spec, [0, 1])
    assert list(identity["model_files"]) == ["model.urdf = robots/ibm7535.urdf"]
    out = tmp_path / "sweep.h5"
    Checkpoint(out, identity).start()
    Checkpoint(out, sweep_identity(spec, [0, 1])).check()  # the same files: resumable
    urdf = tmp_path / "robots" / "ibm7535.urdf"
    urdf.write_text(urdf.read_text().replace('<mass value="21.0"/>', '<mass value="22.0"/>'))
    changed = sweep_identity(spec, [0, 1])
    assert changed["model_files"] != identity["model_files"]
    with pytest.raises(ArtifactError, match=r"model.urdf = robots/ibm7535.urdf with sha256 .* \(it changed since\)"):
        Checkpoint(out, changed).check()
