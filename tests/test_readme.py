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


def _layout() -> dict[str, str]:
    """The README's Layout block as {path: description}: a name at column 0 is a top-level path, one at
    column 2 lies in the directory above it, deeper lines continue a description."""
    block = re.search(r"## Layout\n\n```\n(.*?)\n```", README.read_text(), re.S)
    assert block is not None, "README.md has no Layout block"
    entries, parent, last = {}, "", None
    for line in block.group(1).splitlines():
        indent = len(line) - len(line.lstrip())
        name, _, what = line.strip().partition(" ")
        if indent == 0:
            parent, last = name, name
        elif indent == 2:
            last = parent + name
        else:
            entries[last] += " " + line.strip()
            continue
        entries[last] = what.strip()
    return entries


def test_the_layout_matches_the_tree():
    root = README.parent
    entries = _layout()
    missing = [p for p in entries if not (root / p).exists()]
    assert not missing, f"README Layout lists paths that do not exist: {missing}"
    package = root / "dlqg_cli"
    modules = {f"dlqg_cli/{p.name}" + ("/" if p.is_dir() else "") for p in package.iterdir()
               if (p.suffix == ".py" and p.name != "__init__.py") or (p.is_dir() and (p / "__init__.py").exists())}
    unlisted = sorted(modules - set(entries))
    assert not unlisted, f"README Layout does not list: {unlisted}"
    assert all(entries[p] for p in entries if p != "dlqg_cli/"), "every Layout entry says what it holds"
