"""The test suite's own set-up: hypothesis profiles and the fast tier (see conftest.py)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import settings

from hypothesis_profiles import chosen_profile, examples

TESTS = Path(__file__).resolve().parent


@pytest.mark.parametrize("environ, profile", [
    ({}, "dev"), ({"CI": "true"}, "ci"), ({"CI": "1"}, "ci"), ({"CI": "false"}, "dev"), ({"CI": ""}, "dev"),
    ({"HYPOTHESIS_PROFILE": "ci"}, "ci"), ({"CI": "true", "HYPOTHESIS_PROFILE": "dev"}, "dev"),
])
def test_the_environment_chooses_the_profile(environ, profile):
    assert chosen_profile(environ) == profile


def test_dev_runs_a_tenth_of_the_examples_and_ci_all():
    before = settings.get_current_profile_name()
    try:
        settings.load_profile("dev")
        assert [examples(n) for n in (200, 100, 40, 20)] == [20, 10, 5, 5]
        settings.load_profile("ci")
        assert [examples(n) for n in (200, 100, 40, 20)] == [200, 100, 40, 20]
    finally:
        settings.load_profile(before)


def test_the_loaded_profile_is_the_one_the_environment_chose():
    import os

    assert settings.get_current_profile_name() in ("ci", "dev")
    if "HYPOTHESIS_PROFILE" not in os.environ:
        assert settings.get_current_profile_name() == chosen_profile()


def test_no_test_module_edits_sys_path_to_find_the_shared_cases():
    # conftest.py's directory is on sys.path (pytest's prepend import mode): helpers import by name
    offenders = [p.name for p in TESTS.glob("test_*.py")
                 if re.search(r"^\s*sys\.path\.insert\(", p.read_text(), re.M)
                 and p.name != "test_optimize_reliability.py"]  # rewritten with the optimiser
    assert not offenders, offenders


def test_the_modules_kept_in_one_worker_exist():
    from conftest import ONE_WORKER

    # a renamed module would silently leave the group and run beside the others
    assert ONE_WORKER and all((TESTS / f"{name}.py").is_file() for name in ONE_WORKER), ONE_WORKER


def test_every_test_belongs_to_one_xdist_group(request):
    groups = request.node.iter_markers("xdist_group")
    assert [m.args or m.kwargs for m in groups] == [("test_test_tiers",)]


def test_auto_workers_are_the_usable_cpus():
    from conftest import pytest_xdist_auto_num_workers
    from dlqg_cli.sweep.engine import usable_cpus

    assert pytest_xdist_auto_num_workers(None) == usable_cpus() >= 1


def test_a_worker_sees_the_terminal_size_variables_of_the_command(monkeypatch):
    from types import SimpleNamespace

    from conftest import TERMINAL_ENVIRON, pytest_configure, pytest_configure_node

    monkeypatch.setenv("COLUMNS", "123")
    monkeypatch.delenv("LINES", raising=False)
    node = SimpleNamespace(workerinput={})
    pytest_configure_node(node)  # in the command's process
    assert node.workerinput["terminal_environ"] == {"COLUMNS": "123", "LINES": None}
    monkeypatch.setenv("COLUMNS", "80")  # what a worker starts with
    monkeypatch.setenv("LINES", "24")
    pytest_configure(SimpleNamespace(workerinput=node.workerinput))  # in the worker
    import os

    assert {k: os.environ.get(k) for k in TERMINAL_ENVIRON} == {"COLUMNS": "123", "LINES": None}
