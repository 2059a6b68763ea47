"""The bad-input table: every case raises a clear, typed error, and README.md shows the table
exactly as ``scripts/bad_input_table.py`` renders it now (so the documentation cannot drift)."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from bad_input_table import CASES, main, render, run_cases  # noqa: E402

START, END = "<!-- bad-input-table:start -->", "<!-- bad-input-table:end -->"
CLEAR = (ValueError, TypeError, FileNotFoundError)


@pytest.fixture(scope="module")
def table() -> str:
    return render()


def test_there_are_enough_distinct_cases() -> None:
    descriptions = [d for d, _ in CASES]
    assert len(descriptions) >= 15
    assert len(set(descriptions)) == len(descriptions)


def test_every_case_raises_a_clear_error(tmp_path: Path) -> None:
    for description, err in run_cases(tmp_path):
        assert err is not None, f"{description}: no error was raised"
        assert isinstance(err, CLEAR), f"{description}: {type(err).__name__}: {err}"
        assert str(err).strip(), f"{description}: empty message"


def test_the_table_is_stable(table: str) -> None:
    assert render() == table  # another scratch directory, the same text
    assert "/tmp" not in table and "pytest-" not in table
    lines = table.splitlines()
    assert lines[0] == "| Case | Exception | Message |" and len(lines) == len(CASES) + 2
    for line in lines[2:]:
        assert len(re.findall(r"(?<!\\)\|", line)) == 4, line  # three cells, pipes escaped


def test_the_script_prints_the_table(table: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 0
    assert capsys.readouterr().out == table


def test_readme_shows_the_current_table(table: str) -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert START in readme and END in readme, (
        f"README.md lacks the {START} … {END} markers; paste the output of "
        "'python scripts/bad_input_table.py' between them"
    )
    shown = readme.split(START, 1)[1].split(END, 1)[0]
    assert shown.strip() == table.strip(), (
        "README.md's bad-input table is out of date; replace it with the output of "
        "'python scripts/bad_input_table.py'"
    )
