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
