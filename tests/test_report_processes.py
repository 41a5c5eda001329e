"""The report's figure processes and PNG writing: the same files in one process or three, failures and Ctrl-C.

A figure process is forked before the artifacts are read (the console script
does it before parsing its options) and forks a second one. These tests
check that the files are the same either way, that an error in a figure
process is the usual one line with its exit code and leaves no partial file,
that Ctrl-C stops and reaps every process, and that the PNGs hold exactly
the pixels matplotlib drew.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from PIL import Image

from dlqg_cli.config import load_config
from dlqg_cli.pipeline import run_pipeline
from dlqg_cli.report import collect_inputs, start_figure_worker, write_report
from dlqg_cli.report.canvas import new_figure, plain_text_math, save_figure
from dlqg_cli.report.figures import FIGURE_NAMES, figure_plan

LTI = "configs/lti_double_integrator.toml"
ARTIFACTS = ("simulation.h5", "open_loop.h5", "controller.h5", "trajectory.h5")
REPORT_FILES = {*FIGURE_NAMES, "summary.md", "index.md"}


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lti")
    run_pipeline(load_config(LTI, ()), out, runs=32)
    return out


def _files(directory: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


@pytest.mark.slow
def test_the_worker_and_its_second_process_write_the_same_files_as_one_process(run, tmp_path):
    paths = [run / n for n in ARTIFACTS]
    write_report(paths, tmp_path / "one", processes=1)
    write_report(paths, tmp_path / "two", processes=2)  # a worker started here, and its second process
    write_report(paths, tmp_path / "early", worker=start_figure_worker())  # as the command line does
    one = _files(tmp_path / "one")
    assert set(one) == REPORT_FILES
    assert _files(tmp_path / "two") == one and _files(tmp_path / "early") == one


@pytest.mark.slow
def test_a_callers_matplotlib_keeps_its_help_texts(run, tmp_path):
    """Only a process of dlqg's own skips the help texts of matplotlib's artists (prepare_figures)."""
    code = ("import sys; from dlqg_cli.report import write_report; import matplotlib.lines as lines\n"
            "write_report(sys.argv[1:], sys.argv[1] + '.report', processes=1)\n"
            "assert 'Supported properties' in lines.Line2D.set.__doc__, lines.Line2D.set.__doc__")
    proc = subprocess.run([sys.executable, "-c", code, *(str(run / n) for n in ARTIFACTS)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_two_processes_where_two_cpus_are_ours_and_no_other_thread_runs(monkeypatch):
    import threading

    from dlqg_cli.report.processes import default_processes

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    assert default_processes() == 2  # busy or not: two processes were faster at every load measured
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {3}, raising=False)
    assert default_processes() == 1  # `taskset -c 3`, a container of one CPU: the machine's count is not ours
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait)
    thread.start()
    try:
        assert default_processes() == 1  # forking now could copy a lock that thread holds
    finally:
        stop.set()
        thread.join()


def test_a_worker_closed_unused_is_reaped(tmp_path):
    worker = start_figure_worker()
    worker.close()
    worker.close()  # idempotent
    with pytest.raises(ChildProcessError):
        os.waitpid(worker.pid, os.WNOHANG)  # already reaped: no zombie, no orphan


def test_an_input_error_with_a_worker_started_is_raised_and_the_worker_reaped(run, tmp_path):
    from dlqg_cli.errors import ConfigError

    worker = start_figure_worker()
    with pytest.raises(ConfigError, match="no closed-loop simulation"):
        write_report([run / "controller.h5"], tmp_path / "r", worker=worker)
    with pytest.raises(ChildProcessError):
        os.waitpid(worker.pid, os.WNOHANG)
    assert not (tmp_path / "r").exists()


# -- the console script: the figure process forked before parsing ------------------------------

#: Runs `dlqg report` as the console script does, with two figure processes whatever the load,
#: after the patch given in argv[1] (Python source) has been applied.
DRIVER = textwrap.dedent("""
    import sys
    import dlqg_cli.report.processes as processes
    import dlqg_cli.report.figures as figures
    processes.default_processes = lambda: 2
    exec(sys.argv.pop(1))
    from dlqg_cli.cli import main
    sys.argv[0] = "dlqg"
    main()
""")


def _dlqg_report(run: Path, out: Path, patch: str = "", **kwargs) -> subprocess.Popen:
    args = [sys.executable, "-c", DRIVER, patch, "report", *[str(run / n) for n in ARTIFACTS], "-o", str(out)]
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def _complete_png(path: Path) -> bool:
    data = path.read_bytes()
    return data.startswith(b"\x89PNG\r\n\x1a\n") and data.endswith(b"IEND\xaeB`\x82")


@pytest.mark.slow
def test_the_console_script_writes_the_same_files_as_one_process(run, tmp_path):
    write_report([run / n for n in ARTIFACTS], tmp_path / "one", processes=1)
    proc = _dlqg_report(run, tmp_path / "cli")
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    assert _files(tmp_path / "cli") == _files(tmp_path / "one")
    assert set(stdout.split()) == {str(tmp_path / "cli" / n) for n in REPORT_FILES}


@pytest.mark.parametrize("patch, code, words", [
    # a dlqg error keeps its exit code and message
    ("from dlqg_cli.errors import ArtifactError\n"
     "def fail(*a, **k): raise ArtifactError('x.h5', \"dataset 'L' is wrong\")\n"
     "figures.gains_figure = fail", 3, "error: x.h5: dataset 'L' is wrong"),
    # anything else is an internal error naming the exception, in the other figure process
    ("def fail(*a, **k): 1 / 0\nfigures.inputs_figure = fail", 1, "in a figure process: ZeroDivisionError"),
    # a figure process killed by a signal (as the OOM killer does) sends no word: still an error, not a
    # report with a figure missing; in the worker (cost) and in the process it forked (open_loop)
    ("import os, signal\ndef die(*a, **k): os.kill(os.getpid(), signal.SIGKILL)\nfigures.cost_figure = die", 1,
     "FigureProcessDied: a figure process was killed by signal 9 (SIGKILL)"),
    ("import os, signal\ndef die(*a, **k): os.kill(os.getpid(), signal.SIGKILL)\nfigures.open_loop_figure = die", 1,
     "FigureProcessDied: a figure process was killed by signal 9 (SIGKILL)"),
])
@pytest.mark.slow
def test_an_error_in_a_figure_process_is_one_line_and_its_exit_code_and_no_partial_file(run, tmp_path, patch,
                                                                                         code, words):
    out = tmp_path / "r"
    proc = _dlqg_report(run, out, patch)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == code, stderr
    assert stderr.count("\n") == 1 and stderr.startswith("error: ") and words in stderr, stderr
    assert stdout == ""
    written = {p.name for p in out.iterdir()}
    assert written <= set(FIGURE_NAMES)  # no summary.md or index.md after a failed figure, no temporaries
    assert all(_complete_png(out / name) for name in written)


@pytest.mark.slow
def test_ctrl_c_stops_every_figure_process_and_leaves_no_partial_file(run, tmp_path):
    # two figures, one in each figure process, announce themselves and hang; Ctrl-C goes to the whole group
    marks = tmp_path / "marks"
    marks.mkdir()
    patch = textwrap.dedent(f"""
        import os, time
        def hang(*a, **k):
            (__import__("pathlib").Path({str(marks)!r}) / str(os.getpid())).write_text(str(os.getppid()))
            time.sleep(120)
        figures.cost_figure = hang
        figures.open_loop_figure = hang
    """)
    out = tmp_path / "r"
    proc = _dlqg_report(run, out, patch, start_new_session=True)
    deadline = time.monotonic() + 120  # a generous bound on a loaded machine, not a measurement
    while len(list(marks.iterdir())) < 2 and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    pids = [int(p.name) for p in marks.iterdir()]
    assert len(pids) == 2, proc.communicate()
    parents = {int(p.read_text()) for p in marks.iterdir()}
    assert proc.pid in parents  # the worker is the command's child; the other, the worker's
    for pid in pids:  # the caller's pipes are not held by a figure process: they end with the command
        assert [os.readlink(f"/proc/{pid}/fd/{fd}") for fd in (1, 2)] == [os.devnull, os.devnull]
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130 and stderr.strip() == "error: interrupted", stderr
    for pid in pids:  # reaped by their parents: not even a zombie is left
        assert not Path(f"/proc/{pid}").exists()
    written = {p.name for p in out.iterdir()}
    assert written <= set(FIGURE_NAMES) - {"cost.png", "open_loop.png"}
    assert all(_complete_png(out / name) for name in written)


# -- which commands fork, and when ----------------------------------------------------------------

#: Runs the console script (argv[2:]) with two figure processes whatever the load, appending one JSON line
#: per fork to the file argv[1] (who forked, its Python threads, whether numba was loaded) and one at exit
#: (whether this process imported matplotlib).
FORKS = textwrap.dedent("""
    import json, os, sys, threading
    import dlqg_cli.report.processes as processes
    processes.default_processes = lambda: 2
    log = sys.argv.pop(1)
    def record(**what):
        with open(log, "a") as fh:
            fh.write(json.dumps(what) + "\\n")
    fork = os.fork
    def logged_fork():
        record(pid=os.getpid(), threads=threading.active_count(), numba="numba" in sys.modules)
        return fork()
    os.fork = logged_fork
    import atexit
    atexit.register(lambda: record(exit=os.getpid(), matplotlib="matplotlib" in sys.modules))
    from dlqg_cli.cli import main
    sys.argv[0] = "dlqg"
    main()
""")


def _forks(tmp_path: Path, *args: str) -> tuple[SimpleNamespace, list[dict], dict]:
    """(returncode, pid, stderr) of the command, its forks, its exit line (see :data:`FORKS`)."""
    log = tmp_path / "forks.jsonl"
    log.unlink(missing_ok=True)
    child = subprocess.Popen([sys.executable, "-c", FORKS, str(log), *args], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    _, stderr = child.communicate(timeout=300)  # a generous bound on a loaded machine, not a measurement
    proc = SimpleNamespace(returncode=child.returncode, pid=child.pid, stderr=stderr)
    lines = [json.loads(line) for line in log.read_text().splitlines()]
    ends = [line for line in lines if line.get("exit") == proc.pid]
    assert len(ends) == 1, (lines, proc.stderr)  # figure processes end with os._exit: no atexit of theirs
    return proc, [line for line in lines if "exit" not in line], ends[0]


@pytest.mark.parametrize("args", [
    ["--help"], ["config", LTI], ["report", "--help"], ["run", "--help"], ["report", "-h"],
    ["simulate", "--help"],
])
@pytest.mark.slow
def test_other_commands_and_help_neither_fork_nor_import_matplotlib(tmp_path, args):
    proc, forks, end = _forks(tmp_path, *args)
    assert proc.returncode == 0, proc.stderr
    assert forks == [] and not end["matplotlib"]


@pytest.mark.slow
def test_a_usage_error_of_report_reaps_the_figure_process_forked_for_it(tmp_path):
    proc, forks, end = _forks(tmp_path, "report", "--no-such-option", "x.h5")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert [f["pid"] for f in forks] == [proc.pid]  # forked before typer parsed; stopped (never handed a report)
    assert not end["matplotlib"]


@pytest.mark.slow
def test_run_forks_its_figure_process_before_any_thread_and_draws_what_one_process_draws(tmp_path):
    out = tmp_path / "run"
    proc, forks, end = _forks(tmp_path, "run", LTI, "--runs", "32", "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    # two forks: the worker, by the command before numba (and its threads) was loaded, with no other thread
    # of Python's; and the second figure process, by the worker
    assert len(forks) == 2 and forks[0] == {"pid": proc.pid, "threads": 1, "numba": False}, forks
    assert forks[1]["pid"] != proc.pid and forks[1]["threads"] == 1
    assert not end["matplotlib"]  # this process only read and checked: the figure processes drew
    write_report([out / n for n in ARTIFACTS], tmp_path / "one", processes=1)
    drawn = {name: data for name, data in _files(out).items() if name.endswith(".png")}
    assert set(drawn) == set(FIGURE_NAMES)
    assert drawn == {name: data for name, data in _files(tmp_path / "one").items() if name.endswith(".png")}


# -- PNGs and tick labels ------------------------------------------------------------------------


def test_a_png_holds_exactly_the_pixels_drawn(tmp_path):
    fig = new_figure(3.0, 2.0)
    ax = fig.subplots()
    ax.plot([0, 1, 2], [0, 1, 0.5], "C0-", lw=1.5, alpha=0.7)
    ax.set_title("σ ± 2")
    save_figure(fig, tmp_path / "f.png")
    drawn = np.asarray(fig.canvas.buffer_rgba())
    with Image.open(tmp_path / "f.png") as image:
        assert image.mode == "RGB" and set(image.info) == {"dpi"}  # no Software text: bytes depend on pixels only
        assert np.array_equal(np.asarray(image), drawn[..., :3])
    assert (drawn[..., 3] == 255).all()  # which is why RGB loses nothing
    see_through = new_figure(3.0, 2.0)
    see_through.patch.set_alpha(0.0)
    save_figure(see_through, tmp_path / "t.png")
    with Image.open(tmp_path / "t.png") as image:
        assert image.mode == "RGBA"  # a figure that is not opaque keeps its alpha channel


@pytest.mark.parametrize("mathtext, plain", [
    (r"$\mathdefault{10^{2}}$", "10²"),
    (r"$\mathdefault{10^{-13}}$", "10⁻¹³"),
    (r"$\mathdefault{2\times10^{3}}$", "2×10³"),
    (r"$\mathdefault{-10^{0}}$", "−10⁰"),
    (r"$\mathdefault{0.5}$", "0.5"),
    ("", ""),
    (r"$\mathdefault{10^{2.50}}$", r"$\mathdefault{10^{2.50}}$"),  # not an integer exponent: left to mathtext
    (r"$\frac{1}{2}$", r"$\frac{1}{2}$"),
])
def test_log_tick_labels_are_plain_text(mathtext, plain):
    assert plain_text_math(mathtext) == plain


def test_the_cost_figure_needs_no_mathtext(run):
    plan = {p.name: p for p in figure_plan(collect_inputs([run / n for n in ARTIFACTS]))}
    fig = plan["cost.png"].draw()
    fig.canvas.draw()
    ax = fig.axes[0]
    assert ax.get_xscale() == "log"
    labels = [t.get_text() for t in ax.get_xticklabels() + ax.get_xticklabels(minor=True) if t.get_text()]
    assert labels and not any("$" in s for s in labels), labels
