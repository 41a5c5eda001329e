"""Real processes: kill -9 at random moments then --resume, Ctrl-C to the process group.

These run `dlqg sweep` as a subprocess in its own session, so a signal goes to
the parent and its workers at once, as a terminal or a CI runner sends it.
"""

from __future__ import annotations

import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.sweep import checkpoint_dir
from dlqg_cli.sweep.engine import usable_cpus
from sweep_helpers import LTI, assert_same_sweep

ARGS = ["--sample-times", "0.2,0.25,0.4", "--runs", "64", "--methods", "digital,discrete,emulated"]


def _start(out: Path, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "dlqg_cli", "sweep", LTI, *ARGS, "-o", str(out), *extra]
    # whatever the processes put in the system's temporary directory goes to one of the test's own
    scratch = out.parent.parent / "tmp"
    scratch.mkdir(exist_ok=True)
    # a new session: the signal reaches the parent and its workers, as from a terminal; SIGINT
    # restored to its default, since a shell starts background jobs with SIGINT ignored
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "TMPDIR": str(scratch)},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _scratch_left(out: Path) -> list[str]:
    """What the sweep processes left in the test's temporary directory (a worker needs none)."""
    return [p.name for p in (out.parent.parent / "tmp").iterdir()]


def _records(out: Path) -> int:
    return len(list(checkpoint_dir(out).glob("p*.json")))


def _kill_9(proc: subprocess.Popen, out: Path, *, after: float = math.inf, records: int | None = None) -> None:
    """SIGKILL the whole sweep after ``after`` seconds, or once ``records`` results are checkpointed."""
    deadline = time.monotonic() + after
    while proc.poll() is None and time.monotonic() < deadline and (records is None or _records(out) < records):
        time.sleep(0.005)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate()


@pytest.mark.slow
def test_kill_9_at_random_moments_then_resume_gives_the_uninterrupted_table(tmp_path):
    reference = tmp_path / "ref" / "sweep.h5"
    r = CliRunner().invoke(app, ["sweep", LTI, *ARGS, "-o", str(reference)])
    assert r.exit_code == 0, r.output
    out = tmp_path / "killed" / "sweep.h5"
    rng = random.Random()  # a new draw each run: over many CI runs every moment gets hit
    seen = []
    for attempt in range(4):
        # alternate the engines: a resumed table must not depend on which one ran which point;
        # alternate random progress (amid the work) with random times (start-up, writing, any moment)
        proc = _start(out, *(["--resume"] if attempt else []), *(["-j", "2"] if attempt % 2 else []))
        if attempt % 2 or _records(out) >= 8:
            _kill_9(proc, out, after=rng.uniform(0.2, 8.0))
        else:
            _kill_9(proc, out, records=rng.randint(_records(out) + 1, 8))
        seen.append(_records(out))
    proc = _start(out, "--resume")
    _, err = proc.communicate()
    assert proc.returncode == 0, err
    assert any(0 < n < 9 for n in seen), seen  # the loop really interrupted the work
    assert_same_sweep(out, reference)
    assert not checkpoint_dir(out).exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temporary left behind
    assert not _scratch_left(out)  # nor what the killed workers had in flight


@pytest.mark.slow
def test_ctrl_c_stops_a_parallel_sweep_at_once_keeping_what_is_finished(tmp_path):
    out = tmp_path / "sweep.h5"
    # 20000 runs per method (~1.5 s each): what is still running would take many seconds to finish
    proc = _start(out, "--runs", "20000", "-j", "2")
    ck = checkpoint_dir(out)
    deadline = time.monotonic() + 120
    while not list(ck.glob("p*.json")) and time.monotonic() < deadline:  # wait for a first finished result
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    sent = time.monotonic()
    _, err = proc.communicate(timeout=60)
    stopped = time.monotonic() - sent
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert lines[-1].startswith("error: interrupted; ") and "--resume" in lines[-1]
    assert "Traceback" not in err and "KeyboardInterrupt" not in err and "Exception ignored" not in err
    assert not [line for line in lines if not line.startswith("sweep: ")][:-1], err  # one error line only
    assert list(ck.glob("p*.json"))  # finished results are kept for --resume
    # not a timing test (see benchmarks/bench_sweep.py): only that it did not wait for the running points
    assert stopped < 10, stopped
    for _ in range(100):  # multiprocessing's resource tracker exits once it sees the parent gone
        left = subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True).stdout.split()
        if not left:
            break
        time.sleep(0.05)
    assert not left, f"worker processes left running: {left}"
    assert not _scratch_left(out)  # the terminated workers left nothing in the temporary directory


@pytest.mark.slow
def test_sigterm_from_a_ci_runner_stops_a_parallel_sweep_as_ctrl_c_does(tmp_path):
    out = tmp_path / "sweep.h5"
    proc = _start(out, "--runs", "20000", "-j", "2")
    ck = checkpoint_dir(out)
    deadline = time.monotonic() + 120
    while not list(ck.glob("p*.json")) and time.monotonic() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGTERM)  # what a runner sends a cancelled or timed-out job
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err  # 143, as a shell reports it
    assert err.strip().splitlines()[-1].startswith("error: interrupted; ") and "Traceback" not in err, err
    assert list(ck.glob("p*.json"))  # finished results kept for --resume
    for _ in range(100):
        left = subprocess.run(["pgrep", "-g", str(proc.pid)], capture_output=True, text=True).stdout.split()
        if not left:
            break
        time.sleep(0.05)
    assert not left, f"worker processes left running: {left}"
    assert not _scratch_left(out)



def _group(pgid: int) -> list[str]:
    return subprocess.run(["pgrep", "-g", str(pgid)], capture_output=True, text=True).stdout.split()


@pytest.mark.slow
@pytest.mark.skipif(usable_cpus() < 2, reason="-j 2 is capped to the one usable CPU: no pool")
def test_pool_workers_exit_when_the_sweep_is_killed_9(tmp_path):
    out = tmp_path / "sweep.h5"
    proc = _start(out, "--runs", "20000", "-j", "2")  # each (point, method) runs for seconds
    try:
        deadline = time.monotonic() + 120
        while not list(checkpoint_dir(out).glob("p*.json")) and time.monotonic() < deadline:
            time.sleep(0.05)  # a first result: the workers are at work
        workers = [p for p in _group(proc.pid) if p != str(proc.pid)]
        assert len(workers) >= 2, workers  # two workers (and multiprocessing's resource tracker)
        os.kill(proc.pid, signal.SIGKILL)  # the parent only, as the OOM killer or a crash would
        proc.wait()  # (not communicate: workers left running would hold its pipes open)
        deadline = time.monotonic() + 10  # measured ~2 s (the kernel kills the workers at once on Linux)
        while _group(proc.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _group(proc.pid), f"worker processes left running after their parent died: {_group(proc.pid)}"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # whatever is left, so a failure leaves no orphans
        except ProcessLookupError:
            pass
        proc.stdout.close()
        proc.stderr.close()
