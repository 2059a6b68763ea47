"""The README's first Python example runs as a newcomer pastes it, without a warning."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_quick_start_runs_without_warnings(tmp_path: Path) -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    code = re.search(r"```python\n(.*?)```", readme, flags=re.S)
    assert code is not None, "README.md has no python example"
    # Every warning is an error: a torch warning (float() of a tensor that requires grad, say)
    # is the first thing a newcomer would read.
    done = subprocess.run(
        [sys.executable, "-W", "error", "-c", code.group(1)],
        cwd=tmp_path, capture_output=True, text=True, timeout=600, check=False,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "model.pt").is_file()
    fit = re.search(r"test free-run fit (-?[0-9.]+) %", done.stdout)
    assert fit is not None, done.stdout
    assert 0.0 < float(fit.group(1)) <= 100.0, done.stdout
