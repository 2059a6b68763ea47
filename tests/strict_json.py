"""A strict JSON reader: ``NaN``, ``Infinity`` and ``-Infinity`` are errors, as in JavaScript,
jq, Go or Rust readers (Python's ``json`` accepts them)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def _reject(name: str) -> None:
    raise AssertionError(f"not strict JSON: {name}")


def loads(text: str) -> Any:
    return json.loads(text, parse_constant=_reject)


def load(path: Path) -> Any:
    return loads(Path(path).read_text())
