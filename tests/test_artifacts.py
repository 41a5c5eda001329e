"""HDF5 artifacts: provenance, atomic writes and the reader's errors."""

from __future__ import annotations

import datetime as dt
import os
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from dlqg_cli.artifacts import SCHEMA_VERSION, read_artifact, sha256_file, write_artifact
from dlqg_cli.errors import ArtifactError


def _write(path, **kw):
    # a stage without a schema (schema.py): these tests are about the container, not its contents
    data = kw.pop("data", {"t_samples": np.linspace(0, 1, 5), "Phi": np.ones((4, 2, 2))})
    return write_artifact(path, kw.pop("stage", "scratch"), data, config_toml='[model]\nkind = "lti"\n',
                          units={"t_samples": "s"}, dims=(2, 1, 1), **kw)


def test_round_trip_with_provenance(tmp_path):
    first = _write(tmp_path / "a.h5", attrs={"objective": "time", "starts": [{"kind": "bang", "t_f": 1.2}],
                                              "converged": True, "names": ["x1", "x2"]})
    a = read_artifact(first, "scratch", require=["Phi"])
    assert a.attrs["dlqg_stage"] == "scratch" and a.attrs["schema_version"] == SCHEMA_VERSION
    assert a.attrs["starts"] == [{"kind": "bang", "t_f": 1.2}]
    assert a.attrs["names"] == ["x1", "x2"] and a.attrs["converged"] is True
    assert a.units["t_samples"] == ["s"]
    created = dt.datetime.fromisoformat(a.attrs["created"])
    assert created.tzinfo is not None and abs((dt.datetime.now(dt.timezone.utc) - created).total_seconds()) < 60
    np.testing.assert_array_equal(a["Phi"], np.ones((4, 2, 2)))
    second = _write(tmp_path / "b.h5", stage="scratch2", inputs=[a], command="dlqg linearize x")
    b = read_artifact(second, "scratch2")
    assert b.attrs["input_sha256"] == [sha256_file(first)]
    assert b.attrs["input_stages"] == ["scratch"] and b.attrs["command"] == "dlqg linearize x"


def test_large_datasets_are_compressed(tmp_path):
    path = _write(tmp_path / "big.h5", data={"x": np.zeros((100, 100)), "small": np.zeros(3)})
    with h5py.File(path) as f:
        assert f["x"].compression == "gzip" and f["small"].compression is None


def test_failure_half_way_leaves_previous_file_and_no_temporary(tmp_path):
    path = _write(tmp_path / "a.h5")
    before = path.read_bytes()
    # the second dataset cannot be stored: the write fails after the file was opened and filled in part
    bad = {"ok": np.zeros(3), "bad": np.array([object()], dtype=object)}
    with pytest.raises(TypeError, match="bad"):
        _write(path, data=bad)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.h5"]


def test_interrupt_half_way_leaves_no_temporary(tmp_path, monkeypatch):
    calls = []
    real = h5py.Group.create_dataset

    def flaky(self, name, *a, **k):
        calls.append(name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, name, *a, **k)

    monkeypatch.setattr(h5py.Group, "create_dataset", flaky)
    with pytest.raises(KeyboardInterrupt):
        _write(tmp_path / "new.h5")
    assert list(tmp_path.iterdir()) == []


def test_reader_errors_name_the_file(tmp_path):
    good = _write(tmp_path / "good.h5")
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5")
    truncated = tmp_path / "trunc.h5"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    cases = {
        tmp_path / "missing.h5": "no such file",
        tmp_path: "is a directory",
        text: "not an HDF5 file",
        truncated: "truncated or corrupt",
    }
    for path, message in cases.items():
        with pytest.raises(ArtifactError, match=message) as info:
            read_artifact(path, "scratch")
        assert str(path) in str(info.value)
    with pytest.raises(ArtifactError, match=r"is a 'scratch' artifact, expected 'design' \(made by `dlqg design`\)"):
        read_artifact(good, "design")
    with pytest.raises(ArtifactError, match="missing dataset 'Gamma'"):
        read_artifact(good, "scratch", require=["Gamma"])
    with h5py.File(good, "a") as f:
        f.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(ArtifactError, match="newer than this dlqg reads"):
        read_artifact(good, "scratch")
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = 1.0
    with pytest.raises(ArtifactError, match="not a dlqg artifact"):
        read_artifact(foreign, "scratch")


def _dead_pid() -> int:
    import subprocess
    import sys

    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_temporaries_name_their_writer_and_stale_ones_are_removed(tmp_path, monkeypatch):
    from dlqg_cli.artifacts import temporary_name

    # a write in progress shows its pid in the temporary's name
    seen = []
    real = os.replace

    def spy(src, dst):  # the commit of the write: its temporary renamed onto the target
        seen.append(Path(src).name)
        return real(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    _write(tmp_path / "sim.h5")
    monkeypatch.undo()
    assert seen and seen[0].startswith(f".sim.h5.dlqg-{os.getpid()}-") and seen[0].endswith(".tmp")
    # what a kill -9 left: of a dead writer (removed), of a live one (kept), of another target (kept)
    dead = tmp_path / temporary_name(tmp_path / "sim.h5", pid=_dead_pid())
    dead.write_bytes(b"x" * 1000)
    live = tmp_path / temporary_name(tmp_path / "sim.h5", pid=os.getppid())
    live.write_bytes(b"x")
    other = tmp_path / temporary_name(tmp_path / "other.h5", pid=_dead_pid())
    other.write_bytes(b"x")
    foreign = tmp_path / ".sim.h5.notes.tmp"
    foreign.write_text("not ours")
    _write(tmp_path / "sim.h5")
    assert not dead.exists()
    assert live.exists() and other.exists() and foreign.exists()


def test_the_temporary_of_a_killed_writer_left_as_a_zombie_is_removed(tmp_path):
    """A container whose init reaps no orphans keeps a kill -9'd worker as a zombie, which kill(pid, 0) finds."""
    import subprocess
    import sys

    from dlqg_cli.artifacts import remove_stale_temporaries, temporary_name

    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:  # not yet reaped: a zombie once it has exited
            try:
                with open(f"/proc/{proc.pid}/stat", "rb") as f:
                    if b") Z" in f.read():
                        break
            except FileNotFoundError:
                pytest.skip("no /proc: the zombie state cannot be seen")
            time.sleep(0.01)
        else:
            pytest.fail("the child never exited")
        os.kill(proc.pid, 0)  # the premise: a zombie passes the signal probe
        scratch = tmp_path / temporary_name(tmp_path / "dlqg-sweep", pid=proc.pid)
        (scratch / "task-1").mkdir(parents=True)
        assert remove_stale_temporaries(tmp_path / "dlqg-sweep") == [scratch]
        assert not scratch.exists()
    finally:
        proc.wait()
