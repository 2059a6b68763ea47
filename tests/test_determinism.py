"""Determinism: the same data, settings and seed give bit-identical results in two processes.

``torchfuzzy fit`` runs twice, concurrently, in separate interpreters on one generated CSV; the
metrics (α̂, rule count, every error figure), the rule table, the history and the saved tensors
must agree exactly. Only wall-time fields may differ.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch

from torchfuzzy import academic_example

WALL_TIME = {"fit_seconds"}
# Which run wrote a file, and the hashes of files that hold it (history.json) or the wall time.
RUN_IDENTITY = {"run_id", "files"}
FIT = [
    "--na",
    "2",
    "--nb",
    "2",
    "--rules",
    "auto",
    "--max-rules",
    "3",
    "--max-iter",
    "2",
    "--sim-max-iter",
    "1",
    "--seed",
    "7",
    "--no-plots",
    "--no-baselines",
]


def _strip(obj: object) -> object:
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if k not in WALL_TIME | RUN_IDENTITY}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def test_fit_is_bit_identical_across_processes(tmp_path: Path) -> None:
    u, y, _ = academic_example(200, seed=4)
    data = tmp_path / "data.csv"
    data.write_text("u,y\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(u.tolist(), y.tolist())))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONHASHSEED": "random"}
    outs = [tmp_path / f"run{i}" for i in (1, 2)]
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "torchfuzzy", "fit", str(data), "--out", str(o), *FIT],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for o in outs
    ]
    for p in procs:
        _, stderr = p.communicate(timeout=240)
        assert p.returncode == 0, stderr

    m1, m2 = (json.loads((o / "metrics.json").read_text()) for o in outs)
    assert m1["fit_seconds"] >= 0  # the field exists and, with the run's identity, is ignored
    assert m1["run_id"] != m2["run_id"] and m1["files"]["model.pt"] == m2["files"]["model.pt"]
    assert _strip(m1) == _strip(m2)  # floats compared exactly: α̂, rules, every metric
    h1, h2 = (json.loads((o / "history.json").read_text()) for o in outs)
    assert _strip(h1) == _strip(h2)
    assert (outs[0] / "rules.csv").read_text() == (outs[1] / "rules.csv").read_text()
    s1, s2 = (torch.load(o / "model.pt", weights_only=True)["state_dict"] for o in outs)
    assert s1.keys() == s2.keys()
    for k in s1:
        assert torch.equal(s1[k], s2[k]), k
