"""Ctrl-C and SIGTERM: exit 130 (143), old outputs intact, nothing temporary left, wherever the signal lands.

Python drops a ``KeyboardInterrupt`` raised inside a weakref callback or a
``__del__`` ("Exception ignored in ..."): the tests deliver the signal there,
deterministically, and check that the command still stops before replacing
anything.
"""

from __future__ import annotations

import signal
import weakref
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app

runner = CliRunner()
# the injected interrupt is dropped by Python with an "Exception ignored" report, which pytest relays as a warning
pytestmark = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
LTI = "configs/lti_double_integrator.toml"


def deliver_where_swallowed(signum: int = signal.SIGINT) -> None:
    """Deliver ``signum`` to this process while a weakref callback runs: its handler's exception is dropped."""

    class Target:
        pass

    target = Target()
    ref = weakref.ref(target, lambda _: signal.raise_signal(signum))  # noqa: F841 - kept alive until the del
    del target


def _files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


@pytest.fixture(scope="module")
def stages(tmp_path_factory):
    d = tmp_path_factory.mktemp("stages")
    for args in (["optimize", LTI, "-o", str(d / "trajectory.h5")],
                 ["linearize", LTI, str(d / "trajectory.h5"), "-o", str(d / "linear.h5")]):
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output
    return d


def test_the_injection_is_swallowed_by_python_itself():
    # the premise of the tests below: without the command line's handling, the interrupt vanishes
    deliver_where_swallowed()  # raises nothing (pytest's own SIGINT handler is Python's default one)


def test_a_swallowed_ctrl_c_in_a_stage_exits_130_and_keeps_the_old_output(stages, tmp_path, monkeypatch):
    import dlqg_cli.pipeline as pipeline

    out = tmp_path / "linear.h5"
    out.write_bytes((stages / "linear.h5").read_bytes())
    before = _files(tmp_path)
    real = pipeline.linearize_file

    carried_on = []

    def interrupted(*args, **kw):
        import time

        deliver_where_swallowed()
        for _ in range(500):  # work of the stage, up to 5 s: the interrupt, delivered again, stops it here
            time.sleep(0.01)
        carried_on.append(True)  # the real stage carried on to here, and replaced the output
        return real(*args, **kw)

    monkeypatch.setattr(pipeline, "linearize_file", interrupted)
    r = runner.invoke(app, ["linearize", LTI, str(stages / "trajectory.h5"), "-o", str(out)])
    assert r.exit_code == 130, r.output
    assert r.output.strip().splitlines()[-1] == "error: interrupted"
    assert "Exception ignored" not in r.output  # nor Python's report of the dropped exception
    assert not carried_on  # stopped soon: delivered again where it can be raised
    assert _files(tmp_path) == before  # the old file, and no temporary beside it


def test_a_ctrl_c_swallowed_by_a_catch_all_still_stops_before_the_commit(stages, tmp_path, monkeypatch):
    import dlqg_cli.pipeline as pipeline

    out = tmp_path / "linear.h5"
    out.write_bytes((stages / "linear.h5").read_bytes())
    before = _files(tmp_path)
    real = pipeline.linearize_file

    def interrupted(*args, **kw):
        try:
            signal.raise_signal(signal.SIGINT)
        except BaseException:  # a library's catch-all
            pass
        return real(*args, **kw)

    monkeypatch.setattr(pipeline, "linearize_file", interrupted)
    r = runner.invoke(app, ["linearize", LTI, str(stages / "trajectory.h5"), "-o", str(out)])
    assert r.exit_code == 130, r.output
    assert _files(tmp_path) == before


@pytest.mark.slow
def test_a_swallowed_ctrl_c_in_a_run_exits_130_and_keeps_the_old_results(stages, tmp_path, monkeypatch):
    import dlqg_cli.stages.design as stage

    out = tmp_path / "results"
    r = runner.invoke(app, ["run", LTI, "-o", str(out), "--runs", "16"])
    assert r.exit_code == 0, r.output
    before = _files(out)
    real = stage.design

    def interrupted(*args, **kw):
        deliver_where_swallowed()
        return real(*args, **kw)

    monkeypatch.setattr(stage, "design", interrupted)
    r = runner.invoke(app, ["run", LTI, "-o", str(out), "--runs", "16", "--seed", "5"])
    assert r.exit_code == 130, r.output
    assert r.output.strip().splitlines()[-1] == "error: interrupted"
    assert _files(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results"]


def test_an_interrupt_turned_into_another_error_is_still_an_interrupt(stages, tmp_path, monkeypatch):
    import dlqg_cli.pipeline as pipeline

    from dlqg_cli.errors import NumericalError

    def interrupted(*args, **kw):
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            raise NumericalError("did not converge") from None  # e.g. a solver's catch-all

    monkeypatch.setattr(pipeline, "linearize_file", interrupted)
    r = runner.invoke(app, ["linearize", LTI, str(stages / "trajectory.h5"), "-o", str(tmp_path / "l.h5")])
    assert r.exit_code == 130, r.output
    assert list(tmp_path.iterdir()) == []


# A subprocess that delivers a signal to itself at a chosen point of the real command: while the
# output's temporary exists (the first fsync of a written file) or inside a weakref callback.
_INJECT = """
import os, signal, sys, weakref
signum, where = getattr(signal, sys.argv[1]), sys.argv[2]
del sys.argv[1:3]
sys.argv[0] = "dlqg"
real_fsync = os.fsync

def deliver():
    if where == "swallowed":
        class Target: pass
        target = Target()
        ref = weakref.ref(target, lambda _: signal.raise_signal(signum))
        del target
    else:
        signal.raise_signal(signum)

def fsync(fd):
    os.fsync = real_fsync
    deliver()
    return real_fsync(fd)

os.fsync = fsync
from dlqg_cli.cli import main
main()
"""


def run_signalled(signum: str, where: str, args: list[str], cwd: Path | None = None):
    import os
    import subprocess
    import sys

    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    return subprocess.run([sys.executable, "-c", _INJECT, signum, where, *args], capture_output=True, text=True,
                          timeout=300, env=env, cwd=cwd,
                          preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def _stage_args(stage: str, d: Path) -> tuple[list[str], str]:
    """The command line of ``stage`` over the artifacts in ``d``, and the output it replaces."""
    return {
        "optimize": (["optimize", LTI, "-o", str(d / "trajectory.h5")], "trajectory.h5"),
        "linearize": (["linearize", LTI, str(d / "trajectory.h5"), "-o", str(d / "linear.h5")], "linear.h5"),
        "design": (["design", LTI, str(d / "linear.h5"), "-o", str(d / "controller.h5")], "controller.h5"),
        "simulate": (["simulate", LTI, str(d / "controller.h5"), "--runs", "8", "-o", str(d / "simulation.h5")],
                     "simulation.h5"),
        "run": (["run", LTI, "--runs", "8", "-o", str(d / "results")], "results"),
    }[stage]


@pytest.fixture(scope="module")
def chain(stages, tmp_path_factory):
    d = tmp_path_factory.mktemp("chain")
    for name in ("trajectory.h5", "linear.h5"):
        (d / name).write_bytes((stages / name).read_bytes())
    for stage in ("design", "simulate", "run"):
        r = runner.invoke(app, _stage_args(stage, d)[0])
        assert r.exit_code == 0, r.output
    return d


def _tree(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.mark.slow
@pytest.mark.parametrize("stage", ["optimize", "linearize", "design", "simulate", "run"])
@pytest.mark.parametrize("signum,code", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_signal_while_the_output_is_written_exits_128_plus_it_and_leaves_nothing(chain, tmp_path, stage, signum,
                                                                                     code):
    import shutil

    d = tmp_path / "d"
    shutil.copytree(chain, d)
    before = _tree(d)
    args, _ = _stage_args(stage, d)
    r = run_signalled(signum, "fsync", args)
    assert r.returncode == code, r.stderr
    assert r.stderr.strip().splitlines()[-1] == "error: interrupted", r.stderr
    assert r.stdout == ""
    assert _tree(d) == before and sorted(p.name for p in d.iterdir()) == sorted(chain_names(chain))


def chain_names(d: Path) -> list[str]:
    return [p.name for p in d.iterdir()]


@pytest.mark.slow
@pytest.mark.parametrize("signum,code", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_swallowed_signal_in_a_real_process_exits_128_plus_it(chain, tmp_path, signum, code):
    import shutil

    d = tmp_path / "d"
    shutil.copytree(chain, d)
    before = _tree(d)
    r = run_signalled(signum, "swallowed", _stage_args("run", d)[0])
    assert "Exception ignored" not in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert r.returncode == code, r.stderr
    assert r.stderr.strip().splitlines()[-1] == "error: interrupted"
    assert _tree(d) == before


# The outputs of one command are replaced together or not at all, and the exit code says which.

SWEEP_FAST = ["--sample-times", "0.2,0.25", "--runs", "16", "--methods", "digital"]


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    d = tmp_path_factory.mktemp("shards")
    for i in (1, 2):
        r = runner.invoke(app, ["sweep", LTI, *SWEEP_FAST, "--shard", f"{i}/2", "-o", str(d / f"s{i}.h5")])
        assert r.exit_code == 0, r.output
    return [d / "s1.h5", d / "s2.h5"]


def _previous_sweep(d: Path, shards) -> dict[str, bytes]:
    """An earlier sweep's three outputs in ``d`` (of another grid: shard 1 alone)."""
    from dlqg_cli.sweep.output import TABLE_TITLE

    (d / "sweep.h5").write_bytes(shards[0].read_bytes())
    (d / "sweep.md").write_text(f"{TABLE_TITLE} of an earlier sweep\n")
    (d / "sweep.png").write_bytes(b"\x89PNG\r\n\x1a\n an earlier sweep's figure")
    return _files(d)


def test_an_interrupted_sweep_merge_replaces_none_of_its_outputs(shards, tmp_path, monkeypatch):
    import dlqg_cli.sweep.figure as figure

    before = _previous_sweep(tmp_path, shards)
    real = figure.figure

    def interrupted(*args, **kw):  # the artifact and the table are written by now, the figure not yet
        signal.raise_signal(signal.SIGINT)
        return real(*args, **kw)

    monkeypatch.setattr(figure, "figure", interrupted)
    r = runner.invoke(app, ["sweep-merge", *map(str, shards), "-o", str(tmp_path / "sweep.h5")])
    assert r.exit_code == 130, r.output
    assert r.stderr.strip().splitlines()[-1] == "error: interrupted"
    assert _files(tmp_path) == before  # all three the earlier sweep's, and no temporary


@pytest.mark.parametrize("command", ["sweep-merge", "sweep"])
def test_a_signal_after_the_outputs_are_in_place_lets_the_command_finish(shards, tmp_path, monkeypatch, command):
    import dlqg_cli.sweep as sweep

    before = _previous_sweep(tmp_path, shards)
    real = sweep.summary_lines

    def interrupted(*args, **kw):  # printing the summary: the three outputs are in place
        signal.raise_signal(signal.SIGINT)
        return real(*args, **kw)

    monkeypatch.setattr(sweep, "summary_lines", interrupted)
    args = ([*map(str, shards)] if command == "sweep-merge" else [LTI, *SWEEP_FAST, "--shard", "1/2"])
    r = runner.invoke(app, [command, *args, "-o", str(tmp_path / "sweep.h5")])
    assert r.exit_code == 0, r.output
    assert "warning: interrupted after every output was written: they are complete" in r.stderr
    assert r.stdout.split() == [str(tmp_path / f"sweep.{e}") for e in ("h5", "md", "png")]
    after = _files(tmp_path)
    assert all(after[name] != before[name] for name in before)  # all three new


_DURING_START_UP = """
import importlib.abc, signal, sys

signum = getattr(signal, sys.argv.pop(1))


class Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == "typer":  # the command line's first heavy import
            sys.meta_path.remove(self)
            signal.raise_signal(signum)
        return None


sys.meta_path.insert(0, Finder())
from dlqg_cli.cli import main
main()
"""


@pytest.mark.slow
@pytest.mark.parametrize("signum,code", [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_during_start_up_exits_128_plus_it_in_one_line(tmp_path, signum, code):
    import os
    import subprocess
    import sys

    script = tmp_path / "dlqg"  # the program's name, as its console script has it
    script.write_text(_DURING_START_UP)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    r = subprocess.run([sys.executable, str(script), signum, "optimize", LTI, "-o", str(tmp_path / "t.h5")],
                       capture_output=True, text=True, timeout=120, env=env,
                       preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    assert r.returncode == code, r.stderr
    assert r.stderr == "error: interrupted\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dlqg"]


def test_a_signal_after_a_stages_artifact_is_in_place_lets_it_finish(stages, tmp_path, monkeypatch):
    import dlqg_cli.cli.linearize_cmd as linearize_cmd

    out = tmp_path / "linear.h5"
    out.write_bytes(b"an earlier file")
    real = linearize_cmd.emit

    def interrupted(*args, **kw):  # printing the path: the artifact is in place
        signal.raise_signal(signal.SIGINT)
        return real(*args, **kw)

    monkeypatch.setattr(linearize_cmd, "emit", interrupted)
    r = runner.invoke(app, ["linearize", LTI, str(stages / "trajectory.h5"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "warning: interrupted after every output was written: they are complete" in r.stderr
    assert r.stdout == f"{out}\n" and out.read_bytes() != b"an earlier file"
