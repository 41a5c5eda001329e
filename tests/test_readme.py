"""The README's promises: its two commands and its config reference stay true."""

from __future__ import annotations

import re
from pathlib import Path

from dlqg_cli.config import reference_markdown

README = Path(__file__).resolve().parent.parent / "README.md"
CI = Path(__file__).resolve().parent.parent / ".ci" / "run"


def _commands() -> list[str]:
    return re.findall(r"```sh\n(.*?)\n```", README.read_text(), flags=re.S)[:2]


def test_config_reference_matches_the_key_table():
    text = README.read_text()
    block = re.search(r"<!-- config-reference:start -->\n(.*?)\n<!-- config-reference:end -->", text, re.S)
    assert block is not None
    assert block.group(1) == reference_markdown(), "regenerate with dlqg_cli.config.reference_markdown()"


def test_readme_opens_with_the_main_job_and_the_test_command():
    run, tests = _commands()
    assert "dlqg run configs/ibm7535_angles.toml" in run
    assert "pytest" in tests


def test_ci_runs_exactly_the_readme_test_command():
    assert _commands()[1] in CI.read_text().splitlines()
