"""stdout and stderr closed, or failing: a reader that closed the pipe is a quiet exit 141 (128 + SIGPIPE,
as a shell reports a program the pipe stopped), a stream that fails otherwise one line and exit 2, a stream
closed at start is discarded (as /dev/null): never an internal error."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LTI = "configs/lti_double_integrator.toml"
pytestmark = pytest.mark.slow  # subprocesses


def _dlqg(args: list[str], stdout=subprocess.PIPE, stderr=subprocess.PIPE, close: int | None = None):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "dlqg_cli", *args], stdout=stdout, stderr=stderr, env=env, cwd=ROOT,
                          timeout=300, preexec_fn=(lambda: os.close(close)) if close is not None else None)


def _closed_pipe() -> int:
    read, write = os.pipe()
    os.close(read)  # the reader is gone before dlqg writes: `| head -c 0`, deterministically
    return write


@pytest.mark.parametrize("args", [["config", LTI], ["optimize", "--help"], ["optimize", LTI, "-o", "{out}"]])
def test_a_closed_pipe_on_stdout_is_a_quiet_exit_141(tmp_path, args):
    args = [a.format(out=tmp_path / "t.h5") for a in args]
    write = _closed_pipe()
    try:
        r = _dlqg(args, stdout=write)
    finally:
        os.close(write)
    err = r.stderr.decode()
    assert r.returncode == 141, err
    assert "error:" not in err and "Traceback" not in err and "Exception ignored" not in err, err


def test_a_full_stdout_is_one_line_and_exit_2(tmp_path):
    with open("/dev/full", "w") as full:
        r = _dlqg(["optimize", LTI, "-o", str(tmp_path / "t.h5")], stdout=full)
    err = r.stderr.decode().strip().splitlines()
    assert r.returncode == 2, err
    assert err[-1] == f"error: cannot write to stdout: No space left on device ({tmp_path / 't.h5'} written)"
    assert "Traceback" not in r.stderr.decode()


def test_a_full_stderr_is_exit_2_without_a_traceback_anywhere(tmp_path):
    with open("/dev/full", "w") as full:
        r = _dlqg(["optimize", LTI, "-o", str(tmp_path / "t.h5")], stderr=full)
    assert r.returncode == 2
    assert r.stdout.decode() in ("", f"{tmp_path / 't.h5'}\n")


@pytest.mark.parametrize("fd", [1, 2])
def test_a_stream_closed_at_start_is_discarded_and_the_command_works(tmp_path, fd):
    out = tmp_path / "t.h5"
    r = _dlqg(["optimize", LTI, "-o", str(out)], close=fd)
    assert r.returncode == 0, r.stderr
    assert out.is_file()
    if fd == 2:
        assert r.stdout.decode() == f"{out}\n"
    else:
        assert "error:" not in r.stderr.decode()
    assert {p.name for p in tmp_path.iterdir()} == {"t.h5"}
