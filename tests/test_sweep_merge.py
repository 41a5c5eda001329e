"""`dlqg sweep-merge` refuses shards changed after they were written, and shards of other sweeps.

A shard records the digest of each dataset and of the attributes its records
depend on; a value changed in place (the same shape and dtype, finite,
plausible) is refused naming the file and the dataset, by the CLI (exit 3,
one line), by :func:`merge_shards` and by ``--resume`` over a finished sweep.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.errors import ArtifactError, ConfigError
from dlqg_cli.sweep import merge_shards
from dlqg_cli.sweep.output import ChangedArtifactError, read_sweep
from sweep_helpers import LTI

runner = CliRunner()
TIMES = ["--sample-times", "0.2,0.25,0.4"]
FAST = ["--runs", "16", "--methods", "digital"]  # the least work that still has every dataset
CHANGED = "does not match its recorded digest (the file was changed after it was written)"


def _sweep(out: Path, *args: str) -> Path:
    r = runner.invoke(app, ["sweep", LTI, *args, "-o", str(out)])
    assert r.exit_code == 0, r.output
    return out


def _merge(*shards: Path, out: Path):
    return runner.invoke(app, ["sweep-merge", *map(str, shards), "-o", str(out)])


@pytest.fixture(scope="module")
def shards(tmp_path_factory) -> list[Path]:
    """Shards 1/2 (points 0 and 2) and 2/2 (point 1) of a three-point sweep, never changed by a test."""
    d = tmp_path_factory.mktemp("shards")
    return [_sweep(d / f"s{i}.h5", *TIMES, *FAST, "--shard", f"{i}/2") for i in (1, 2)]


@pytest.fixture
def copies(shards, tmp_path) -> list[Path]:
    """Copies of the shards for a test to change."""
    return [Path(shutil.copy(s, tmp_path / s.name)) for s in shards]


def _refused(r, path: Path, says: str) -> None:
    assert r.exit_code == 3, r.output
    line = r.stderr.strip()
    assert "\n" not in line and "Traceback" not in r.output, r.stderr  # one line, never a traceback
    assert f"{path}: {says}" in line, line


@pytest.mark.slow
def test_intact_shards_merge(shards, tmp_path):
    r = _merge(*shards, out=tmp_path / "m.h5")
    assert r.exit_code == 0, r.output
    table = merge_shards(shards)
    assert table.points == [0, 1, 2] and table.runs == 16


# in-place changes of one value: finite and absurd, finite and plausible, a flag, a string, a grid value
@pytest.mark.parametrize("name, index, value", [
    ("mc_mean_cost", (0, 0), 1e300),
    ("mc_mean_cost", (0, 0), None),  # None: the stored value times 1.01, well inside its error bars
    ("predicted_cost", (1, 0), 12.3),
    ("mc_standard_error", (0, 0), None),
    ("final_time", (0,), None),
    ("segments", (1,), 7),
    ("ok", (0, 0), False),
    ("reason", (0, 0), "changed"),
    ("grid/trajectory.sample_time", (1,), 0.3),
    ("mc_mean_cost", (0, 0), np.nan),  # a sweep may hold NaN (a failed method), so only the digest sees this
])
def test_a_value_changed_in_place_is_refused_naming_the_file_and_the_dataset(copies, tmp_path, name, index, value):
    with h5py.File(copies[0], "r+") as f:
        ds = f[name]
        shape, dtype = ds.shape, ds.dtype
        ds[index] = ds[index] * 1.01 if value is None else value
        assert ds.shape == shape and ds.dtype == dtype
    out = tmp_path / "m.h5"
    _refused(_merge(*copies, out=out), copies[0], f"dataset '{name}' {CHANGED}")
    assert not out.exists() and not out.with_suffix(".md").exists()
    with pytest.raises(ChangedArtifactError) as err:
        merge_shards(copies)
    assert err.value.path == str(copies[0]) and f"dataset '{name}'" in err.value.message
    assert isinstance(err.value, ArtifactError)  # exit 3, a bad artifact


def test_a_single_bit_flipped_in_a_stored_double_is_refused(copies, tmp_path):
    with h5py.File(copies[1], "r+") as f:
        bits = f["mc_mean_cost"][()].view(np.uint64)
        bits[0, 0] ^= np.uint64(1)  # the last bit of the mantissa: a change of one part in 2**52
        f["mc_mean_cost"][...] = bits.view(np.float64)
    _refused(_merge(*copies, out=tmp_path / "m.h5"), copies[1], f"dataset 'mc_mean_cost' {CHANGED}")


@pytest.mark.parametrize("name, value", [("runs", 17), ("seed", 3), ("methods", ["emulated"]),
                                         ("config_toml", None)])
def test_an_attribute_changed_alike_in_every_shard_is_refused(copies, tmp_path, name, value):
    # the same change in both shards: they still agree with each other, so only the digest sees it
    for path in copies:
        with h5py.File(path, "r+") as f:
            if value is None:  # the config: R0 = [0.1] made [0.2]
                value = f.attrs[name].replace("R0 = [\n    0.1,", "R0 = [\n    0.2,")
                assert value != f.attrs[name]
            f.attrs[name] = value
    _refused(_merge(*copies, out=tmp_path / "m.h5"), copies[0], f"attribute '{name}' {CHANGED}")


def test_two_shards_whose_numbers_were_swapped_are_refused(copies, tmp_path):
    # each still holds its own points, so without the digest the merge would succeed
    for path, shard in zip(copies, ("2/2", "1/2")):
        with h5py.File(path, "r+") as f:
            f.attrs["shard"] = shard
    _refused(_merge(*copies, out=tmp_path / "m.h5"), copies[0], f"attribute 'shard' {CHANGED}")


def test_a_removed_dataset_or_digest_table_is_refused(copies, tmp_path):
    with h5py.File(copies[0], "r+") as f:
        del f["grid/trajectory.sample_time"]  # not required to read the records: only the digests miss it
    _refused(_merge(*copies, out=tmp_path / "m.h5"), copies[0],
             "dataset 'grid/trajectory.sample_time' is missing (the file was changed after it was written)")
    with h5py.File(copies[1], "r+") as f:
        f.attrs["datasets_sha256"] = "json:[1, 2]"
    with pytest.raises(ChangedArtifactError, match="attribute 'datasets_sha256' is not a table of digests"):
        read_sweep(copies[1])
    with h5py.File(copies[1], "r+") as f:
        del f.attrs["datasets_sha256"]  # one table gone (the other kept): changed, not an older dlqg's
    with pytest.raises(ChangedArtifactError, match="attribute 'datasets_sha256' is missing"):
        read_sweep(copies[1])


def test_a_shard_without_digests_is_refused_saying_what_to_re_run(copies, tmp_path):
    with h5py.File(copies[1], "r+") as f:  # as an older dlqg wrote it
        del f.attrs["datasets_sha256"], f.attrs["attributes_sha256"]
    _refused(_merge(*copies, out=tmp_path / "m.h5"), copies[1], "records no digests of its results")
    assert "re-run the `dlqg sweep` that made it (shard 2/2)" in _merge(*copies, out=tmp_path / "m.h5").stderr


def test_recorded_digests_are_sha256_of_name_dtype_shape_and_bytes(shards):
    # pinned independently of the code that writes them: a change of scheme would refuse every existing shard
    with h5py.File(shards[0]) as f:
        recorded = json.loads(f.attrs["datasets_sha256"].removeprefix("json:"))
        value = f["mc_mean_cost"][()]
    h = hashlib.sha256(json.dumps(["mc_mean_cost", value.dtype.str, list(value.shape)]).encode())
    h.update(np.ascontiguousarray(value).tobytes())
    assert recorded["mc_mean_cost"] == h.hexdigest()
    assert set(recorded) == {"point", "segments", "final_time", "predicted_cost", "mc_mean_cost",
                             "mc_standard_error", "ok", "exit_code", "stage", "reason", "seconds",
                             "sigma_reachability", "sigma_reconstructibility", "grid/trajectory.sample_time"}


@pytest.mark.slow
def test_resume_over_a_changed_finished_sweep_is_refused(shards, tmp_path):
    # no checkpoint, a finished artifact: --resume takes its records, so it must check them
    out = tmp_path / "s.h5"
    r = _merge(*shards, out=out)
    assert r.exit_code == 0, r.output
    with h5py.File(out, "r+") as f:
        f["mc_mean_cost"][2, 0] = 12.3
    r = runner.invoke(app, ["sweep", LTI, *TIMES, *FAST, "--resume", "-o", str(out)])
    _refused(r, out, f"dataset 'mc_mean_cost' {CHANGED}")
    with h5py.File(out) as f:
        assert f["mc_mean_cost"][2, 0] == 12.3  # left as it was, for its owner to look at


# -- shards of other sweeps, twice, missing ----------------------------------------


@pytest.mark.parametrize("args, what", [
    (["--runs", "16", "--methods", "digital", "--seed", "1"], "seed"),
    (["--runs", "17", "--methods", "digital"], "runs"),
    (["--runs", "16", "--methods", "emulated"], "methods"),
    (["--runs", "16", "--methods", "digital", "--set", "cost.R0=[0.2]"], "config"),
])
@pytest.mark.slow
def test_a_shard_of_another_sweep_is_refused(shards, tmp_path, args, what):
    other = _sweep(tmp_path / "other.h5", *TIMES, *args, "--shard", "2/2")
    r = _merge(shards[0], other, out=tmp_path / "m.h5")
    _refused(r, other, f"is a shard of another sweep than {shards[0]}: its {what} differs")


@pytest.mark.slow
def test_a_shard_of_another_split_or_grid_is_refused(shards, tmp_path):
    whole = _sweep(tmp_path / "whole.h5", *TIMES, *FAST)
    _refused(_merge(shards[0], whole, out=tmp_path / "m.h5"), whole,
             f"is a shard of another sweep than {shards[0]}: its number of shards differs")
    other = _sweep(tmp_path / "grid.h5", "--sample-times", "0.2,0.25,0.5", *FAST, "--shard", "2/2")
    _refused(_merge(shards[0], other, out=tmp_path / "m.h5"), other,
             f"is a shard of another sweep than {shards[0]}: its grid differs")


def test_the_same_shard_twice_even_as_a_copy_is_refused(shards, tmp_path):
    twin = Path(shutil.copy(shards[0], tmp_path / "twin.h5"))
    _refused(_merge(shards[0], twin, shards[1], out=tmp_path / "m.h5"), twin,
             f"is shard 1/2 again (already given as {shards[0]})")


def test_a_missing_shard_is_refused_naming_it(shards, tmp_path):
    r = _merge(shards[1], out=tmp_path / "m.h5")
    assert r.exit_code == 2 and "shard 1/2 is missing (2 of 3 points)" in r.stderr, r.output
    with pytest.raises(ConfigError, match="shard 1/2 is missing"):
        merge_shards([shards[1]])
    assert not (tmp_path / "m.h5").exists()


# -- checkpoint records ------------------------------------------------------------


def _checkpoint(shards: list[Path], out: Path, points: list[int]) -> list[Path]:
    """The checkpoint a sweep to ``out`` has after ``points`` (rebuilt from the shards' records)."""
    from dlqg_cli.sweep.checkpoint import Checkpoint

    table = merge_shards(shards)
    c = Checkpoint(out, {"config_toml": table.config_toml, "grid": table.grid.to_json(), "runs": 16, "seed": 0})
    c.start()
    for (i, m), rec in table.results.items():
        if i in points:
            c.save(rec)
    return [c.record_path(i, "digital") for i in points]


def test_resume_from_a_changed_checkpoint_record_is_refused_naming_it(shards, tmp_path):
    out = tmp_path / "s.h5"
    record = _checkpoint(shards, out, [0, 2])[1]
    mean = repr(merge_shards(shards).results[(2, "digital")].mc_mean)
    text = record.read_text()
    assert text.count(mean) == 1
    record.write_text(text.replace(mean, "12.3"))  # a plausible cost, in the record's own format
    r = runner.invoke(app, ["sweep", LTI, *TIMES, *FAST, "--resume", "-o", str(out)])
    _refused(r, record, "checkpoint record does not match its recorded digest (the file was changed after it "
                        "was written): remove it to recompute it")
    assert not out.exists() and record.exists()


@pytest.mark.slow
def test_resume_from_an_intact_checkpoint_takes_its_records(shards, tmp_path):
    out = tmp_path / "s.h5"
    _checkpoint(shards, out, [0, 2])
    r = runner.invoke(app, ["sweep", LTI, *TIMES, *FAST, "--resume", "-o", str(out)])
    assert r.exit_code == 0 and "resuming, 2 of 3 (point, method) results already done" in r.stderr, r.output
    resumed, made = merge_shards([out]).results, merge_shards(shards).results
    assert {k: r.numbers() for k, r in resumed.items()} == {k: r.numbers() for k, r in made.items()}
    assert resumed[(0, "digital")].seconds == made[(0, "digital")].seconds  # taken from the record, not re-run


def test_a_checkpoint_record_without_a_digest_is_refused(shards, tmp_path):
    out = tmp_path / "s.h5"
    record = _checkpoint(shards, out, [0])[0]
    record.write_text(json.dumps(json.loads(record.read_text())["result"]))  # as an older dlqg wrote it
    r = runner.invoke(app, ["sweep", LTI, *TIMES, *FAST, "--resume", "-o", str(out)])
    _refused(r, record, "checkpoint record without a digest (written by an older dlqg): remove it to recompute it")
