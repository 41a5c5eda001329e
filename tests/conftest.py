"""What the test suite shares: the tiers, the hypothesis profiles and the common cases.

*Tiers.* Tests that take more than a few seconds (statistical, end-to-end, subprocess and
scaling tests) are marked ``slow``: ``pytest -m "not slow"`` is the quick loop and still imports
and exercises every module of ``dlqg_cli``; plain ``pytest`` (CI, the README's command) runs all.

*Workers.* The README's command runs the suite in pytest-xdist workers, one per usable CPU
(``-n auto``: :func:`pytest_xdist_auto_num_workers`), handing out whole groups (``--dist
loadgroup``): each test module is one group, so a module's fixtures are computed in one worker
only, and the modules that send signals, kill processes or wait for them (:data:`ONE_WORKER`)
form a single group, so no two of them run at once. Without ``-n`` the groups mean nothing.

*Hypothesis.* :mod:`hypothesis_profiles` defines ``ci`` and ``dev``; the one chosen by the
environment is loaded here, before the test modules are imported.

*Helper modules.* ``pendulum_case``, ``example_user_model``, ``sim_reference`` and
``sweep_helpers`` sit beside the tests and are imported by plain name: pytest's default
("prepend") import mode puts this directory, the one of this ``conftest.py``, first on
``sys.path`` before it collects any test module. The fixtures below hand out the same cases.
"""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from types import ModuleType
from typing import Callable

import pytest
from hypothesis import settings

from hypothesis_profiles import chosen_profile

settings.load_profile(chosen_profile())

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent

#: Modules whose tests signal, kill or wait on processes with deadlines: one after another, in one worker.
ONE_WORKER = {"test_cli_progress", "test_report_processes", "test_run_atomic", "test_signals",
              "test_standard_streams", "test_sweep_interrupts", "test_write_failures"}


TERMINAL_ENVIRON = ("COLUMNS", "LINES")


@pytest.hookimpl(optionalhook=True)  # a hook of pytest-xdist: without it installed, not called
def pytest_xdist_auto_num_workers(config) -> int:
    """``-n auto``: one worker per CPU this process may use (a container's or ``taskset``'s limit)."""
    from dlqg_cli.sweep.engine import usable_cpus

    return usable_cpus()


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node) -> None:
    """Hand each xdist worker this process's terminal size variables (a worker starts with its own)."""
    node.workerinput["terminal_environ"] = {k: os.environ.get(k) for k in TERMINAL_ENVIRON}


def pytest_configure(config) -> None:
    """In an xdist worker, ``COLUMNS`` and ``LINES`` as the command that started it had them; in
    every process, Ctrl-C as Python's default.

    A worker's environment has ``COLUMNS=80``: the tables of the commands under test would be
    80 wide in a worker and ``PIPE_WIDTH`` wide without ``-n``. A shell without job control
    starts a background job (``pytest ... &``, a CI step run that way) with SIGINT ignored, and
    the commands under test keep an ignored SIGINT ignored, as a background job must: the tests
    that deliver SIGINT, to this process or to the commands they start, need it handled.
    """
    import signal

    for key, value in getattr(config, "workerinput", {}).get("terminal_environ", {}).items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_sessionstart(session) -> None:
    """Under xdist, the command's process compiles numba's big loops before any worker starts.

    On a fresh clone (no cache yet) a worker that compiles them spends about twice the CPU of a
    plain process, half of it system time, and both workers would compile the same loops; here
    they are compiled once into numba's cache, which the workers then load. With the cache
    filled this only loads it (about a second). The loops with explicit signatures compile
    when their module is imported.
    """
    config = session.config
    if getattr(config, "workerinput", None) is None and config.getoption("numprocesses", None):
        import dlqg_cli.models.tree_kernels  # noqa: F401  (the tree dynamics of URDF robots)
        import dlqg_cli.simulate.compiled_engine  # noqa: F401  (the Monte-Carlo loop)


def pytest_collection_modifyitems(config, items) -> None:
    """Each module one xdist group (see *Workers* above), the :data:`ONE_WORKER` modules one together."""
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            module = item.path.stem
            item.add_marker(pytest.mark.xdist_group("one worker" if module in ONE_WORKER else module))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository's root directory."""
    return ROOT


@pytest.fixture(scope="session")
def config_path() -> Callable[[str], Path]:
    """The path of a shipped config by its stem, e.g. ``config_path("lti_double_integrator")``."""
    def path(stem: str) -> Path:
        p = ROOT / "configs" / f"{stem}.toml"
        assert p.is_file(), p
        return p
    return path


@pytest.fixture(scope="session")
def lti_config() -> str:
    """``configs/lti_double_integrator.toml``: the smallest shipped case (the sweep tests' too)."""
    from sweep_helpers import LTI

    return LTI


@pytest.fixture(scope="session")
def pendulum_toml() -> Callable[..., str]:
    """:func:`pendulum_case.pendulum_toml`: the pendulum user model's config text."""
    from pendulum_case import pendulum_toml

    return pendulum_toml


@pytest.fixture(scope="session")
def user_model_file() -> Path:
    """The example user model's source file, to copy where a config should find it."""
    return TESTS / "example_user_model.py"


@pytest.fixture(scope="session")
def user_model() -> ModuleType:
    """The example user model's module (imported as ``example_user_model``)."""
    return importlib.import_module("example_user_model")

