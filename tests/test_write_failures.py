"""A write that the system refuses (a full disk, the ``ulimit -f`` size limit) is one line, exit 2,
the old output intact and no temporary left: never an HDF5 traceback or a crashed interpreter."""

from __future__ import annotations

import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app

runner = CliRunner()
LTI = "configs/lti_double_integrator.toml"
ROOT = Path(__file__).resolve().parents[1]
#: Below every artifact of the LTI example (the smallest, trajectory.h5, is ~14 kB), above what the
#: commands write before them (nothing: the runs set PYTHONDONTWRITEBYTECODE).
LIMIT = 8000


def _tree(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A finished run (its simulate warms the compiled engine's cache, which is not written under the limit)."""
    d = tmp_path_factory.mktemp("done")
    r = runner.invoke(app, ["run", LTI, "--runs", "16", "-o", str(d / "r")])
    assert r.exit_code == 0, r.output
    return d / "r"


def _commands(d: Path, results: Path) -> dict[str, tuple[list[str], Path]]:
    """Each command, and the output it would replace (a copy of the finished run's in ``d``)."""
    return {
        "optimize": (["optimize", LTI, "-o", str(d / "trajectory.h5")], d / "trajectory.h5"),
        "simulate": (["simulate", LTI, str(results / "controller.h5"), "--runs", "16", "-o", str(d / "simulation.h5")],
                     d / "simulation.h5"),
        "run": (["run", LTI, "--runs", "16", "-o", str(d / "r")], d / "r"),
        "sweep": (["sweep", LTI, "--sample-times", "0.2", "--methods", "digital", "--runs", "16",
                   "-o", str(d / "sweep.h5")], d / "sweep.h5"),
    }


def _dlqg(args: list[str], limit: int | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONDONTWRITEBYTECODE="1")

    def limited() -> None:
        if limit is not None:  # Python ignores SIGXFSZ, so the write fails with EFBIG
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))

    return subprocess.run([sys.executable, "-m", "dlqg_cli", *args], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=300, preexec_fn=limited)


def _check_refused(r: subprocess.CompletedProcess, words: str) -> None:
    assert r.returncode == 2, r.stderr[-2000:]
    assert "Traceback" not in r.stderr and "Exception ignored" not in r.stderr, r.stderr[-2000:]
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and words in last and "nothing was replaced" in last, r.stderr
    assert ".tmp" not in last  # names the output, not the temporary it was building
    assert r.stdout == ""


@pytest.mark.slow
@pytest.mark.parametrize("command", ["optimize", "simulate", "run", "sweep"])
def test_the_file_size_limit_is_one_line_and_exit_2(done, tmp_path, command):
    d = tmp_path / "d"
    d.mkdir()
    (d / "r").mkdir()
    for p in done.iterdir():
        shutil.copy(p, d / "r" / p.name)
        shutil.copy(p, d / p.name)
    (d / "sweep.h5").write_bytes(b"an old file of the user's")
    args, _ = _commands(d, done)[command]
    before = _tree(d)
    r = _dlqg(args, limit=LIMIT)
    _check_refused(r, "File too large")
    after = {k: v for k, v in _tree(d).items() if not k.startswith("sweep.h5.checkpoint/")}  # kept for --resume
    assert after == before  # the old output, and no temporary


@pytest.fixture
def tiny_disk(tmp_path):
    """A 256 kB tmpfs (root only), unmounted afterwards."""
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    where = tmp_path / "disk"
    where.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(where)],
                      capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)


@pytest.mark.slow
@pytest.mark.parametrize("command", ["optimize", "simulate", "run"])
def test_a_full_disk_is_one_line_and_exit_2(done, tiny_disk, command):
    d = tiny_disk
    for p in ("trajectory.h5", "simulation.h5"):
        shutil.copy(done / p, d / p)
    (d / "r").mkdir()
    shutil.copy(done / "trajectory.h5", d / "r" / "trajectory.h5")
    args, _ = _commands(d, done)[command]
    st = os.statvfs(d)
    with open(d / "filler", "wb") as f:  # leave 4 kB: less than any artifact
        f.write(b"\0" * max(0, st.f_bavail * st.f_frsize - 4096))
    before = _tree(d)
    r = _dlqg(args)
    _check_refused(r, "No space left on device")
    assert _tree(d) == before
