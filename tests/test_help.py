"""Help and usage: plain usage lines, -h, whole command summaries, tables that survive a pipe."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.config import load_config

runner = CliRunner()
COMMANDS = ("optimize", "linearize", "design", "simulate", "report", "run", "sweep", "config")
LTI = "configs/lti_double_integrator.toml"
ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("name", COMMANDS)
def test_usage_lines_have_no_type_noise_and_h_works(name):
    long = runner.invoke(app, [name, "--help"])
    short = runner.invoke(app, [name, "-h"])
    assert long.exit_code == short.exit_code == 0 and long.output == short.output
    usage = long.output.splitlines()[0]
    assert "{" not in usage and "}" not in usage and "<" not in usage, usage
    assert "<list[" not in long.output and "<path>" not in long.output.split("Options:")[0], long.output


def test_top_level_summaries_are_whole_sentences():
    r = runner.invoke(app, ["-h"])
    assert r.exit_code == 0
    body = r.output.split("Commands:")[1]
    assert "..." not in body, body
    assert "predicted true cost." in " ".join(body.split())  # the end of design's first paragraph


@pytest.mark.slow
def test_piped_tables_are_not_truncated(tmp_path):
    r = runner.invoke(app, ["optimize", "configs/ibm7535_angles.toml", "-o", str(tmp_path / "t.h5")])
    assert r.exit_code == 0, r.output
    # the refined start's name is the widest cell: cut to "bang-bang…" at 80 columns
    assert "…" not in r.stderr and "│ bang-bang>switching>20 │" in r.stderr and "terminal error" in r.stderr, r.stderr


def test_lti_plants_accept_names_and_units(tmp_path):
    text = open(LTI).read().replace(
        "# the states are named x1 (position) and x2 (velocity) by the lti model",
        'state_names = ["position", "velocity"]\nstate_units = ["m", "m/s"]\n'
        'input_names = ["force"]\ninput_units = ["N"]').replace('measured = ["x1"]', 'measured = ["position"]')
    cfg_path = tmp_path / "named.toml"
    cfg_path.write_text(text)
    cfg = load_config(cfg_path)
    model = cfg.design_model()
    assert model.state_names == ("position", "velocity") and model.state_units == ("m", "m/s")
    assert model.input_names == ("force",) and model.input_units == ("N",)
    assert model.output_names == ("position",) and model.output_units == ("m",)
    r = runner.invoke(app, ["optimize", str(cfg_path), "-o", str(tmp_path / "t.h5")])
    assert r.exit_code == 0, r.output
    from dlqg_cli.artifacts import read_artifact

    art = read_artifact(tmp_path / "t.h5", "optimize")
    assert art.attrs["state_names"] == ["position", "velocity"] and art.units["x_nodes"] == ["m", "m/s"]
    # own outputs of a plant without [output]
    plain = open(LTI).read().split("[output]")[0] + 'output_names = ["p1", "p2"]\noutput_units = ["m", "m/s"]\n'
    (tmp_path / "own.toml").write_text(plain)
    assert load_config(tmp_path / "own.toml").design_model().output_names == ("p1", "p2")


@pytest.mark.parametrize("setting, needle", [
    ('model.state_names=["a"]', "model.state_names (from --set): expected an array of 2 strings, got 1"),
    ('model.state_names=["a", "a"]', "names must be distinct"),
    ("model.input_units=[1]", "model.input_units (from --set): expected an array of 1 strings, got array"),
])
def test_bad_lti_labels(setting, needle):
    r = runner.invoke(app, ["config", LTI, "--set", setting])
    assert r.exit_code == 2 and needle in r.stderr, r.output


def test_the_repository_stands_alone():
    readme = (ROOT / "README.md").read_text()
    docs = (ROOT / "docs" / "mathematics.md").read_text()
    assert "docs/mathematics.md" in readme
    for topic in ("### 5.4 The compensator", "### The cost", "## 2. Plant, measurements and noise",
                  "### 5.1 Interval integrals", "### 5.5 The expected cost", "## Errata"):
        assert topic in docs, topic
    # what the README promises about exit codes and temporary files
    assert "130 interrupted" in readme and ".<target>.dlqg-<pid>-<hex>.tmp" in readme


# What a reader of the repository cannot resolve: citations of a specification kept elsewhere,
# paths of the machine it was written on, issue numbers, and the history of the work ("this
# session", "today's main", "main at <hash>", "the code before"). Comments say what and why.
OUTSIDE = re.compile(r"\bSPEC\b|/work/|shared/|(?i:\bissues?[ -]?#?\d+|\bthis session|\btoday's main"
                     r"|\bmain at [0-9a-f]{7}|\bthe code before\b)")
SCANNED = sorted({ROOT / "README.md", ROOT / "pyproject.toml", ROOT / ".ci" / "run",
                  *(ROOT / "docs").rglob("*.md"), *(ROOT / "configs").rglob("*.toml"),
                  *(ROOT / "dlqg_cli").rglob("*.py"), *(ROOT / "tests").rglob("*.py"),
                  *(ROOT / "benchmarks").rglob("*.py")} - {Path(__file__).resolve()})
# being rewritten together with the optimiser; drop a name once its file is clean (the test then XPASSes)
def _outside_references(paths) -> list[str]:
    return [f"{p.relative_to(ROOT)}:{i}: {line.strip()}" for p in paths
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if OUTSIDE.search(line)]


def test_no_history_or_outside_references():
    hits = _outside_references(SCANNED)
    assert not hits, "\n".join(hits)


def test_the_history_check_sees_what_it_must():
    for text in ("see SPEC 5.2", "as in issue 11", "issue-10", "Issues #3", "measured this session",
                 "today's main raised", "main at 4de24f5", "the code before it", "/work/shared/SPEC.md"):
        assert OUTSIDE.search(text), text
    for text in ("SweepSpec", "spec.kind", "a new session", "inspect", "the main loop", "before the subcommand",
                 "tissue 3"):
        assert not OUTSIDE.search(text), text
    assert ROOT / "dlqg_cli" / "hold.py" in SCANNED and ROOT / "benchmarks" / "bench_sweep.py" in SCANNED
