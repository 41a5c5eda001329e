"""What the test suite shares: the tiers, the hypothesis profiles and the common cases.

*Tiers.* Tests that take more than a few seconds (statistical, end-to-end, subprocess and
scaling tests) are marked ``slow``: ``pytest -m "not slow"`` is the quick loop and still imports
and exercises every module of ``dlqg_cli``; plain ``pytest`` (CI, the README's command) runs all.

*Hypothesis.* :mod:`hypothesis_profiles` defines ``ci`` and ``dev``; the one chosen by the
environment is loaded here, before the test modules are imported.

*Helper modules.* ``pendulum_case``, ``example_user_model``, ``sim_reference`` and
``sweep_helpers`` sit beside the tests and are imported by plain name: pytest's default
("prepend") import mode puts this directory, the one of this ``conftest.py``, first on
``sys.path`` before it collects any test module. The fixtures below hand out the same cases.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from types import ModuleType
from typing import Callable

import pytest
from hypothesis import settings

from hypothesis_profiles import chosen_profile

settings.load_profile(chosen_profile())

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent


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

