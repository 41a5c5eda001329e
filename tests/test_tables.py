"""The summary tables on stderr: on any console width, no number is cut short or split."""

from __future__ import annotations

import io
import re

import pytest
from rich.console import Console
from rich.table import Table
from typer.testing import CliRunner

from dlqg_cli.cli import app
from dlqg_cli.cli.console import print_table
from sweep_helpers import LTI

ROWS = [("closed loop: predicted cost (linearized, zero gains)", "0.26437817 ± 0.039"),
        ("open loop: final-state error, RMS", "x1 0.15301, x2 0.13212"), ("samples N", "12345678901234")]
_NUMBER = re.compile(r"\d")
_FRAME = "┏┃┡│└"


def _cells(text: str) -> list[list[str]]:
    """The words of each cell of each line of a rendered table (its frame lines only)."""
    return [[c.strip() for c in re.split("[│┃]", line)] for line in text.splitlines() if line[:1] in _FRAME]


def _assert_whole(text: str, values: list[str]) -> None:
    """Every number-bearing word of ``values`` is a whole word of some cell; nothing is cut; no line lacks its edge."""
    assert "…" not in text, text
    words = {w for c in _cells(text) for cell in c for w in cell.split()}
    for value in values:
        for w in value.split():
            if _NUMBER.search(w):
                assert w in words, (w, text)
    for line in text.splitlines():
        if line[:1] in _FRAME:
            assert line.rstrip()[-1] in "┓┃┩│┘", line  # the right edge: nothing cropped


@pytest.mark.parametrize("width", range(8, 121))
def test_a_table_keeps_every_number_whole_at_any_width(width):
    table = Table(title="dlqg report -> /a/long/directory/name", title_justify="left")
    table.add_column("quantity")
    table.add_column("value")
    for row in ROWS:
        table.add_row(*row)
    out = io.StringIO()
    print_table(table, Console(file=out, width=width))
    _assert_whole(out.getvalue(), [v for row in ROWS for v in row])
    lines = out.getvalue().splitlines()
    least = 2 + 14 + 2 + 12 + 3  # the longest words of the two columns, their padding and the frame
    assert max(len(line.rstrip()) for line in lines) <= max(width, least)


def test_a_table_that_fits_is_printed_as_rich_prints_it():
    table = Table(title="t")
    table.add_column("a")
    table.add_row("0.125")
    mine, rich_s = io.StringIO(), io.StringIO()
    print_table(table, Console(file=mine, width=80))
    Console(file=rich_s, width=80).print(table)
    assert mine.getvalue() == rich_s.getvalue()


@pytest.mark.slow
def test_a_narrow_terminal_gets_every_number_of_the_run_summary(tmp_path):
    r = CliRunner().invoke(app, ["run", LTI, "--runs", "64", "-o", str(tmp_path / "run")], env={"COLUMNS": "20"})
    assert r.exit_code == 0, r.output
    md = (tmp_path / "run" / "summary.md").read_text()
    values = [line.split(" | ")[1].rstrip(" |") for line in md.splitlines()
              if line.startswith("| ") and " | " in line and not line.startswith("| ---")][1:]
    assert values
    _assert_whole(r.stderr, values)


@pytest.mark.slow
def test_a_narrow_terminal_gets_every_number_of_the_sweep_table(tmp_path):
    out = tmp_path / "s.h5"
    r = CliRunner().invoke(app, ["sweep", LTI, "--sample-times", "0.2,0.25", "--runs", "64", "--methods",
                                 "digital,emulated", "-o", str(out)], env={"COLUMNS": "20"})
    assert r.exit_code == 0, r.output
    rows = [line.strip("|").split("|") for line in out.with_suffix(".md").read_text().splitlines()
            if line.startswith("| ") and not line.startswith("| ---")][1:]
    assert rows
    _assert_whole(r.stderr, [cell.strip() for row in rows for cell in row])
