"""The scripts and the command line as smoke tests: tiny settings, then check what they wrote."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"_script_{name}", SCRIPTS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check_experiment_metrics(path: Path, name: str) -> dict:
    metrics = json.loads(path.read_text())
    assert metrics["name"] == name
    assert 0.0 < metrics["alpha"] < 1.5 and metrics["n_rules"] >= 1
    for part in ("train", "test"):
        for mode in ("prediction", "simulation"):
            m = metrics[part][mode]
            assert {"mse", "rmse", "fit", "error_range"} <= set(m)
            if not m.get("diverged"):
                assert math.isfinite(m["mse"]) and m["fit"] <= 100.0
    assert set(metrics["baselines"]) == {"arx", "fractional_arx"}
    for f in ("model.pt", "rules.md", "rules.csv", "prediction.png", "simulation.png"):
        assert (path.parent / f).is_file(), f
    return metrics


def test_academic_example_script(tmp_path, capsys):
    out = tmp_path / "academic"
    result = load_script("academic_example").main(["--quick", "--out", str(out)])
    metrics = check_experiment_metrics(out / "metrics.json", "academic_example")
    assert metrics["alpha"] == result["alpha"]
    assert metrics["true_alpha"] == 0.6 and metrics["n_train"] == metrics["n_test"] == 500
    printed = capsys.readouterr().out
    assert "fuzzy model" in printed and "metrics.json" in printed


def test_robot_arm_script(tmp_path, robot_arm_path, capsys):
    out = tmp_path / "robot"
    load_script("robot_arm").main([str(robot_arm_path), "--quick", "--out", str(out)])
    metrics = check_experiment_metrics(out / "metrics.json", "robot_arm")
    assert metrics["n_train"] == metrics["n_test"] == 512
    assert metrics["settings"]["na"] == 3 and metrics["settings"]["nb"] == 5
    assert "error range" in capsys.readouterr().out


def test_cli_demo_quick(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [sys.executable, "-m", "torchfuzzy", "demo", "--quick", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    check_experiment_metrics(out / "metrics.json", "academic_example")
    assert "torchfuzzy demo" in proc.stdout


def test_clustering_study_quick(tmp_path):
    out = tmp_path / "clustering"
    metrics = load_script("clustering_study").main(["--quick", "--out", str(out)])
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["skfcm"]["n_clusters"] == metrics["skfcm"]["n_clusters"] >= 1
    assert on_disk["skfcm"]["bit_identical_centres"] is True
    assert on_disk["skfcm"]["n_clusters_spread"] == 0
    assert len(on_disk["random_fcm"]["runs"]) == 3
    assert (out / "clustering_study.png").is_file()


def test_bench_gl_tiny(tmp_path):
    pytest.importorskip("scipy")
    out = tmp_path / "bench"
    result = load_script("bench_gl").main(["--sizes", "1000", "--repeats", "1", "--out", str(out)])
    assert result["agree"] is True
    rows = json.loads((out / "results.json").read_text())
    assert [r["T"] for r in rows] == [1000]
    assert rows[0]["forward_s"] > 0 and rows[0]["max_rel_err_vs_loop"] < 1e-12
    assert "answers agree to 1e-12: True" in (out / "results.txt").read_text()
