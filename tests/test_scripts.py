"""The scripts and the command line as smoke tests: tiny settings, then check what they wrote."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType, SimpleNamespace
from typing import Any

import numpy as np
import pytest
import torch

import torchfuzzy
from torchfuzzy.cli import main

from . import strict_json

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(f"_script_{name}", SCRIPTS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def check_experiment_metrics(path: Path, name: str) -> dict:
    metrics = strict_json.load(path)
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
    # beside the paper's settings, what identify's defaults get on the same split (issue 10)
    beside = metrics["beside"]
    assert "default identify" in printed
    assert metrics["settings"]["na"] == 3 and beside["n_rules"] >= 1
    assert beside["settings"] == {"max_iter": 2, "sim_max_iter": 1, "max_rules": 4}  # --quick
    assert beside["test"]["simulation"]["fit"] is not None or beside["test"]["simulation"][
        "diverged"]
    load_script("academic_example").main(["--quick", "--no-default", "--out", str(out)])
    assert "beside" not in json.loads((out / "metrics.json").read_text())


def test_robot_arm_script(tmp_path, robot_arm_path, capsys):
    out = tmp_path / "robot"
    load_script("robot_arm").main([str(robot_arm_path), "--quick", "--out", str(out)])
    metrics = check_experiment_metrics(out / "metrics.json", "robot_arm")
    assert metrics["n_train"] == metrics["n_test"] == 512
    assert metrics["settings"]["na"] == 3 and metrics["settings"]["nb"] == 5
    printed = capsys.readouterr().out
    assert "error range" in printed and "default identify" in printed
    assert metrics["beside"]["structure"]["na"] >= 1 and "alpha" in metrics["beside"]


def test_cli_demo_quick(tmp_path, capsys):
    # demo treats an earlier run in --out as fit does: refused, replaced with --force.
    out = tmp_path / "demo"
    out.mkdir()
    (out / "metrics.json").write_text("{}")
    assert main(["demo", "--quick", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "already exists" in err and "--force" in err
    assert (out / "metrics.json").read_text() == "{}"
    proc = subprocess.run(
        [sys.executable, "-m", "torchfuzzy", "demo", "--quick", "--out", str(out), "--force"],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    check_experiment_metrics(out / "metrics.json", "academic_example")
    assert "torchfuzzy demo" in proc.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    se = metrics["alpha_uncertainty"]["se"]
    shown = f"α̂ = {metrics['alpha']:.4f}" + ("" if se is None else f" ± {se:.4f}")
    assert shown + (" (true 0.6)" if se is None else " (standard error; true 0.6)") in proc.stdout


def test_clustering_study_quick(tmp_path):
    out = tmp_path / "clustering"
    metrics = load_script("clustering_study").main(["--quick", "--out", str(out)])
    on_disk = strict_json.load(out / "metrics.json")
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
    rows = strict_json.load(out / "results.json")
    assert [r["T"] for r in rows] == [1000]
    assert rows[0]["forward_s"] > 0 and rows[0]["max_rel_err_vs_loop"] < 1e-12
    assert "answers agree to 1e-12: True" in (out / "results.txt").read_text()


QUICK_CASE = "hammerstein_tanh_a0.3_steps_s1"


def _run_bench_accuracy(
    tmp_path: Path, methods: list[str], bench: Any = None
) -> tuple[dict, str]:
    bench = bench or load_script("bench_accuracy")
    out = tmp_path / "accuracy"
    returned = bench.main(["--quick", "--only", QUICK_CASE, "--seeds", "1", "--methods", *methods,
                           "--data", str(tmp_path / "no_recordings"), "--out", str(out)])
    on_disk = strict_json.load(out / "results.json")
    assert on_disk == returned
    assert (out / "results.md").read_text().startswith("| case | method | test fit % |")
    return on_disk, (out / "results.md").read_text()


def test_bench_accuracy_quick_numpy_and_fuzzy(tmp_path, capsys):
    # No peer packages needed: the ARX search is numpy, the fuzzy rows are torchfuzzy.
    doc, table = _run_bench_accuracy(tmp_path, ["arx", "fuzzy", "fuzzy_1rule", "fuzzy_refit"])
    (case,) = doc["cases"]
    assert case["name"] == QUICK_CASE and case["kind"] == "synthetic"
    assert case["true_alpha"] == 0.3 and case["n_train"] == case["n_test"] == 120
    rows = {r["method"]: r for r in case["methods"]}
    assert list(rows) == ["arx", "fuzzy", "fuzzy_1rule", "fuzzy_refit"]
    # the refit changes no choice of the defaults, only the parameters of what they chose
    assert rows["fuzzy_refit"]["choice"] == rows["fuzzy"]["choice"]
    assert rows["fuzzy_refit"]["rules"] == rows["fuzzy"]["rules"]
    arx = rows["arx"]
    # A linear model of a saturating fractional system: good, not perfect.
    assert arx["status"] == "ok" and 0.0 < arx["fit"] < 100.0 and arx["rmse"] > 0.0
    assert arx["candidates"] == 18 and set(arx["choice"]) == {"na", "nb", "constant"}
    assert arx["holdout_rmse"] > 0.0 and arx["fit_seconds"] > 0.0
    for name in ("fuzzy", "fuzzy_1rule", "fuzzy_refit"):
        row = rows[name]
        assert row["status"] in ("ok", "diverged"), row
        assert 0.0 < row["alpha"] < 1.5 and row["fit_seconds"] > 0.0
        if row["status"] == "ok":
            assert row["fit"] <= 100.0 and row["rmse"] > 0.0 and row["diverged"] is False
        else:
            assert row["fit"] is None and row["diverged"] is True
    assert rows["fuzzy_1rule"]["rules"] == 1 and rows["fuzzy"]["rules"] >= 1
    for name in ("fuzzy", "fuzzy_1rule"):  # α̂'s standard error, and whether it holds the truth
        row = rows[name]
        if row["alpha_se"] is not None:
            lo, hi = row["alpha_ci95"]
            assert lo < row["alpha"] < hi and row["alpha_se"] > 0
            assert row["true_alpha_in_ci95"] == (lo <= 0.3 <= hi)
            assert f"| {row['alpha']:.3f} ± {row['alpha_se']:.3f} |" in table
    summary = case["summary"]
    assert summary["best_peer"] == "arx" and summary["best_peer_fit"] == arx["fit"]
    assert summary["fuzzy_beats_best_peer"] in ("yes", "no", "no (diverged)")
    meta = doc["meta"]
    assert "--quick" in meta["command"] and meta["date_utc"].endswith("Z")
    assert meta["versions"]["torch"] and meta["cpu_count"] >= 1
    printed = capsys.readouterr().out
    assert printed.strip() == table.strip()
    assert (f"| {QUICK_CASE} | arx | {arx['fit']:.1f} | {arx['rmse']:.4g} | "
            f"{arx['fit_noise_free']:.1f} | no |") in printed
    # A known system: each row is also scored against the noise-free output, and the case has
    # the true system's own score. With output noise of 1 % of the variance that is about 90 %.
    ceiling = summary["noise_ceiling_fit"]
    assert 85.0 < ceiling < 95.0
    assert f"| {summary['fuzzy_fit']:.1f} | {summary['fuzzy_beats_best_peer']} | {ceiling:.1f} |" \
        in printed or summary["fuzzy_fit"] is None
    for row in rows.values():
        if row["status"] == "ok":
            assert row["fit_noise_free"] <= 100.0 and row["rmse_noise_free"] > 0.0


def test_bench_accuracy_warms_every_method_up_before_the_first_case(tmp_path, monkeypatch):
    """What a process pays once (torch.func's first Jacobian imports sympy) is paid by a warm-up
    run of each method, so the first case's fit time is not inflated by it; the warm-up is not
    a row of the results."""
    bench = load_script("bench_accuracy")
    calls = []
    real = bench.run_method

    def recorded(method, case, grid):
        calls.append((case.name, method))
        return real(method, case, grid)

    monkeypatch.setattr(bench, "run_method", recorded)
    doc, _ = _run_bench_accuracy(tmp_path, ["arx", "fuzzy_1rule"], bench)
    assert calls == [("warm_up", "arx"), ("warm_up", "fuzzy_1rule"),
                     (QUICK_CASE, "arx"), (QUICK_CASE, "fuzzy_1rule")]
    assert [c["name"] for c in doc["cases"]] == [QUICK_CASE]
    assert doc["meta"]["warm_up_seconds"] > 0.0


def test_bench_accuracy_repeat_times_every_method_in_rounds(tmp_path):
    """--repeat 2: each row's fit time is the median of its two runs, the runs agree (identify
    is deterministic), and the summary gives the features / none ratio of those medians."""
    bench = load_script("bench_accuracy")
    out = tmp_path / "accuracy"
    doc = bench.main(["--quick", "--only", QUICK_CASE, "--seeds", "1", "--repeat", "2",
                      "--methods", "fuzzy", "fuzzy_plain",
                      "--data", str(tmp_path / "no_recordings"), "--out", str(out)])
    (case,) = doc["cases"]
    rows = {r["method"]: r for r in case["methods"]}
    for row in rows.values():
        runs = row["fit_seconds_runs"]
        assert len(runs) == 2 and all(t > 0 for t in runs)
        assert row["fit_seconds"] == pytest.approx((runs[0] + runs[1]) / 2)
        assert row["repeats_agree"] is True
    ratio = case["summary"]["features_time_ratio"]
    assert ratio == pytest.approx(rows["fuzzy"]["fit_seconds"]
                                  / rows["fuzzy_plain"]["fit_seconds"])
    assert f"| {ratio:.2f} |" in (out / "results.md").read_text()
    with pytest.raises(SystemExit):
        bench.main(["--repeat", "0"])


def test_bench_accuracy_sets_the_synthetic_length(tmp_path):
    """--n: every synthetic case has that many samples, half of them for training; a length
    below MIN_SYNTHETIC_N is refused."""
    bench = load_script("bench_accuracy")
    doc = bench.main(["--quick", "--only", QUICK_CASE, "--seeds", "1", "--n", "300",
                      "--methods", "arx", "--data", str(tmp_path / "no_recordings"),
                      "--out", str(tmp_path / "accuracy")])
    (case,) = doc["cases"]
    assert (case["n"], case["n_train"], case["n_test"]) == (300, 150, 150)
    with pytest.raises(SystemExit):
        bench.main(["--n", str(bench.MIN_SYNTHETIC_N - 1)])


def test_bench_accuracy_merge_repeats():
    bench = load_script("bench_accuracy")
    runs = [{"method": "fuzzy", "status": "ok", "fit": 80.0, "rmse": 0.1, "fit_seconds": s}
            for s in (3.0, 1.0, 2.0)]
    row = bench.merge_repeats(runs)
    assert row["fit_seconds"] == 2.0 and row["fit_seconds_runs"] == [3.0, 1.0, 2.0]
    assert row["repeats_agree"] is True and row["fit"] == 80.0
    runs[1] = {**runs[1], "fit": 79.0}
    assert bench.merge_repeats(runs)["repeats_agree"] is False
    single = bench.merge_repeats(runs[:1])  # one run: the row as it was
    assert single == runs[0] and "fit_seconds_runs" not in single


def test_bench_accuracy_peers_skip_when_not_installed(monkeypatch):
    bench = load_script("bench_accuracy")
    monkeypatch.setattr(bench, "_installed", lambda package: False)
    case = bench.synthetic_cases([1], 240)[1]
    for method, package in bench.PEER_PACKAGES.items():
        row = bench.run_method(method, case, bench.QUICK)
        assert row["status"] == "skipped" and package in row["reason"]
        assert "[bench]" in row["reason"]  # says how to get it


def test_bench_accuracy_quick_peers(tmp_path):
    pytest.importorskip("sysidentpy")
    pytest.importorskip("nfoursid")
    doc, _ = _run_bench_accuracy(tmp_path, ["frols_deg1", "frols_deg2", "n4sid"])
    rows = {r["method"]: r for r in doc["cases"][0]["methods"]}
    for name, row in rows.items():
        assert row["status"] in ("ok", "diverged"), row  # an "error" here is a bug in the runner
        assert row["candidates"] == (4 if name.startswith("frols") else 3)
    assert set(rows["n4sid"]["choice"]) == {"block_rows", "order"}


def test_bench_accuracy_scores_the_true_system_at_the_noise_ceiling():
    """The true output scores 100 % against itself and, against the measured one, the noise
    ceiling; a recording (no known system) has none."""
    bench = load_script("bench_accuracy")
    case = bench.synthetic_cases([1], 240)[0]
    n = bench.split_half(len(case.y))
    y, y0 = case.y[n:], case.y0[n:]
    expected = 100.0 * (1.0 - np.linalg.norm(y - y0) / np.linalg.norm(y - y.mean()))
    assert bench.noise_ceiling(case) == pytest.approx(expected, rel=1e-12)
    assert bench.scores(case.y0[n:], case.y0[n:])[0] == pytest.approx(100.0)
    recording = bench.Case("r", "recording", case.u, case.y, {})
    assert recording.y0 is None and bench.noise_ceiling(recording) is None


def test_bench_accuracy_names_the_antecedent_it_kept():
    """A fuzzy row says which φ columns schedule its rules when "auto" kept other than all of
    φ (a NARX nonlinear in Δ^α y(k-1)), and nothing when it kept all of them."""
    from torchfuzzy import fractional_narx

    bench = load_script("bench_accuracy")
    u, y, _ = fractional_narx(1000, alpha=0.5, seed=1)
    u, y = u[:, None].numpy(), y.numpy()
    row = bench.run_fuzzy(u[:500], y[:500], u[500:], na=2, nb=2, nk=1)
    assert row["choice"]["antecedent"].startswith("Δy(k-1)")
    row = bench.run_fuzzy(u[:500], y[:500], u[500:], na=2, nb=2, nk=1, antecedent=None)
    assert "antecedent" not in row["choice"]


def test_bench_accuracy_fuzzy_orders_gives_a_known_system_its_own_orders():
    """fuzzy_orders fixes the orders and delay at the known system's own (every synthetic case
    holds them) and chooses the rest as the defaults do; a recording has none: a skipped row."""
    bench = load_script("bench_accuracy")
    cases = bench.synthetic_cases([1], 240)
    assert all(c.info["true_orders"] == {"na": 2, "nb": 2, "nk": 1} for c in cases)
    case = next(c for c in cases if c.name == QUICK_CASE)
    row = bench.run_method("fuzzy_orders", case, bench.QUICK)
    assert row["status"] in ("ok", "diverged"), row
    assert (row["choice"]["na"], row["choice"]["nb"], row["choice"]["nk"]) == (2, (2,), (1,))
    recording = bench.Case("rec", "recording", case.u, case.y, {})
    assert bench.run_method("fuzzy_orders", recording, bench.QUICK) == {
        "method": "fuzzy_orders", "status": "skipped", "reason": "no known orders (a recording)"}


def test_bench_accuracy_protocol_pieces():
    bench = load_script("bench_accuracy")
    assert bench.split_half(801) == 400 and bench.split_half(1024) == 512  # middle row to test
    y_train = np.array([1.0, 3.0])  # centre 2, half-width 1: the bound is |ŷ - 2| <= 100
    assert not bench.diverged(np.array([102.0, -98.0]), y_train)
    assert bench.diverged(np.array([0.0, 102.5]), y_train)
    assert bench.diverged(np.array([0.0, np.nan]), y_train)
    bad = bench.out_of_bounds(np.array([0.0, 1.0, np.inf, -99.0]), y_train)
    assert bad.tolist() == [False, False, True, True]
    # The ARX free run of a noise-free ARX system is the system itself.
    rng = np.random.default_rng(0)
    u = rng.standard_normal((400, 2))
    y = np.zeros(400)
    for k in range(2, 400):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + 0.7 * u[k - 1, 0] - 0.3 * u[k - 1, 1] + 0.1
    simulate = bench.arx_fit(u[:300], y[:300], {"na": 2, "nb": 1, "constant": True})
    np.testing.assert_allclose(simulate(u[:300], y[:300], u[300:]), y[300:], atol=1e-9)
    simulate, info = bench.select_and_fit(u[:300], y[:300], bench.arx_candidates(range(1, 3)),
                                          bench.arx_fit)
    assert info["choice"]["constant"] is True and info["holdout_rmse"] < 1e-9


def test_bench_accuracy_failures_are_rows(monkeypatch):
    bench = load_script("bench_accuracy")
    case = bench.synthetic_cases([1], 240)[1]

    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError("singular")

    monkeypatch.setattr(bench, "arx_fit", broken)
    monkeypatch.setattr(bench.torchfuzzy, "identify", broken)
    arx = bench.run_method("arx", case, bench.QUICK)
    assert arx["status"] == "error" and "no candidate ran" in arx["reason"]
    assert "LinAlgError: singular" in arx["reason"]
    fuzzy = bench.run_method("fuzzy", case, bench.QUICK)
    assert fuzzy["status"] == "error" and fuzzy["reason"] == "LinAlgError: singular"
    assert bench.summarise([arx, fuzzy])["fuzzy_beats_best_peer"] == "n/a"


def test_bench_structure_tiny(tmp_path):
    """The three ways of the search time one recording and choose the same structure."""
    from torchfuzzy import fractional_narx

    u, y, _ = fractional_narx(240, alpha=0.5, seed=1)
    data = tmp_path / "daisy"
    data.mkdir()
    np.savetxt(data / "narx.txt", np.stack([u.numpy(), y.numpy()], axis=1))
    out = tmp_path / "bench"
    results = load_script("bench_structure").main(["--repeats", "1", "--data", str(data),
                                                   "--out", str(out)])
    row = results["narx"]
    assert len(row["batched"]) == len(row["per_alpha"]) == len(row["own"]) == 1
    assert row["ratio"]["batched"] == 1.0 and row["ratio"]["own"] > 0
    assert row["same_choice"] is True
    assert json.loads((out / "results.json").read_text()) == results
    assert "narx" in (out / "results.txt").read_text()


def test_bench_cli_tiny(tmp_path):
    out = tmp_path / "bench"
    results = load_script("bench_cli").main(["--help-runs", "1", "--demo-runs", "0",
                                             "--out", str(out)])
    assert set(results) == {"torchfuzzy --help", "import torch"}
    assert all(len(t) == 1 and t[0] > 0 for t in results.values())
    assert json.loads((out / "results.json").read_text()) == results
    assert "torchfuzzy --help" in (out / "results.txt").read_text()


def test_bench_cli_against_a_baseline(tmp_path):
    """--baseline times each run twice, from the other checkout and from this one, and refuses
    a folder that is not a checkout."""
    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "bench"
    bench = load_script("bench_cli")
    results = bench.main(["--help-runs", "2", "--demo-runs", "0", "--baseline", str(root),
                          "--out", str(out)])
    for times in results.values():
        assert len(times["baseline"]) == len(times["this"]) == 2
        assert all(t > 0 for t in times["baseline"] + times["this"])
    assert "ratio" in (out / "results.txt").read_text()
    with pytest.raises(SystemExit):
        bench.main(["--baseline", str(tmp_path), "--out", str(out)])


def test_bench_cli_imports_the_baselines_package(tmp_path):
    """A baseline run imports torchfuzzy from the baseline checkout, even when the bench
    itself is started from inside this checkout (python -m would otherwise take the working
    directory's package)."""
    fake = tmp_path / "old" / "torchfuzzy"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("")
    (fake / "__main__.py").write_text("raise SystemExit(7)\n")
    bench = load_script("bench_cli")
    with pytest.raises(RuntimeError, match="exited 7"):
        bench.wall_time(["-m", "torchfuzzy", "--help"], fake.parent)
    assert bench.wall_time(["-m", "torchfuzzy", "--help"], Path(__file__).resolve().parents[1]) > 0


def test_bench_scale_tiny(tmp_path, capsys):
    out = tmp_path / "bench"
    args = ["--lengths", "300", "--timeout", "600", "--out", str(out)]
    doc = load_script("bench_scale").main(args)
    assert strict_json.load(out / "metrics.json")["runs"] == json.loads(json.dumps(doc["runs"]))
    (row,) = doc["runs"]
    assert row["status"] == "ok" and row["n"] == 300, row
    assert 0.0 < row["alpha"] < 1.5 and row["rules"] >= 1
    assert row["fit_s"] > 0 and row["process_s"] >= row["fit_s"] and row["peak_rss_mib"] > 50
    assert math.isfinite(row["test_fit_percent"])
    assert doc["time_ratio_1e6_1e5"] is None  # only with both lengths
    assert "peak RSS MiB" in capsys.readouterr().out


def test_bench_scale_kills_a_run_past_its_timeout():
    row = load_script("bench_scale").run_one(300, 1, timeout=0.5)
    assert row["status"].startswith("killed") and "fit_s" not in row
    assert row["peak_rss_mib"] > 0  # the killed child's own peak, from wait4


def test_check_cuda_dry_run_on_the_cpu(tmp_path, capsys):
    """The prepared GPU check runs end to end on any device and writes what it measured."""
    check = load_script("check_cuda")
    assert check.main(["--device", "cpu", "--length", "300", "--repeats", "1",
                       "--fit-samples", "200", "--out", str(tmp_path)]) == 0
    results = strict_json.load(tmp_path / "results.json")
    assert results["device"] == "cpu" and [r["mode"] for r in results["simulate"]] == [
        "no-grad", "grad"]
    for row in results["simulate"]:
        assert row["recursion_s"] > 0 and row["loop_s"] > 0
        assert row["recursion_max_abs_diff_vs_cpu"] == 0.0  # the same device and kernel
        assert row["loop_max_abs_diff_vs_cpu"] < 1e-12
    cpu, again = results["fit"]
    assert cpu["alpha"] == again["alpha"] and cpu["n_rules"] == again["n_rules"]
    assert "test fit" in capsys.readouterr().out


def test_check_cuda_without_a_gpu_says_so(tmp_path, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present: the check would run")
    assert load_script("check_cuda").main(["--out", str(tmp_path)]) == 2
    assert "no CUDA device" in capsys.readouterr().err


def test_bench_distributed_tiny(tmp_path):
    """Two processes against one on small recordings: equal results, and the bytes sent per
    LM iteration do not grow with the number of samples (only normal equations travel)."""
    out = tmp_path / "bench"
    args = ["--recordings", "2", "--samples", "300", "600", "--procs", "1", "2", "--timeout",
            "600", "--set", "na=2", "nb=2", "nk=1", "rules=2", "guard=false", "max_iter=3",
            "sim_max_iter=2", "input_features=none",  # one model size at both lengths: the
            # traffic depends on it
            "--out", str(out)]
    # a subprocess, as a user runs it: spawned workers import the script as __main__'s module
    done = subprocess.run([sys.executable, str(SCRIPTS / "bench_distributed.py"), *args],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    rows = strict_json.load(out / "metrics.json")["rows"]
    assert [(r["samples"], r["procs"], r["status"]) for r in rows] == [
        (300, 1, "ok"), (300, 2, "ok"), (600, 1, "ok"), (600, 2, "ok")
    ]
    one, two = rows[1], rows[3]
    assert one["max_rel_diff_vs_first"] <= 1e-9 and two["max_rel_diff_vs_first"] <= 1e-9
    assert rows[0]["total_bytes"] == 0 and one["total_bytes"] > 0
    # no collective in the stages carries samples: the largest is the same at both lengths
    assert one["stages_largest_payload"] == two["stages_largest_payload"] > 0
    assert one["per_iteration_bytes"]["prediction"] > 0
    assert "B/LM it pred" in done.stdout


def test_bench_units_quick(tmp_path, robot_arm_path):
    """The units study on the robot arm: every method and units row, strict JSON, and the fit
    around the training means the same in every units (the property the study measures)."""
    out = tmp_path / "units"
    doc = load_script("bench_units").main(
        ["--data", str(robot_arm_path.parent), "--only", "robot_arm", "--quick", "--out", str(out)]
    )
    assert strict_json.load(out / "metrics.json")["results"] == json.loads(
        json.dumps(doc["results"])
    )
    assert doc["meta"]["command"].startswith("python scripts/bench_units.py --data")
    rows = {r["method"]: r for r in doc["results"]}
    assert set(rows) == {"fuzzy (default)", "fuzzy offset=auto", "arx"}
    default = rows["fuzzy (default)"]
    fits = [u["fit"] for u in default["units"].values()]
    assert len(fits) == 4 and all(math.isfinite(f) for f in fits)
    assert default["spread"] <= 1e-6 * max(1.0, abs(fits[0])), fits
    assert "| robot_arm | fuzzy (default) |" in (out / "results.md").read_text()


def test_alpha_spread_tiny(tmp_path):
    """Two seeds: every setting reported; where the class holds the system exactly and nothing
    perturbs it (no noise, around the units' zero where it rests) α̂ is the true order."""
    out = tmp_path / "spread"
    results = load_script("alpha_spread").main(["--seeds", "1-2", "--n", "300",
                                               "--out", str(out)])
    assert set(results) == {"paper noise / mean", "paper noise / none", "no noise / mean",
                            "no noise / none"}
    exact = results["no noise / none"]
    assert exact["n_seeds"] == 2 and exact["within"] == 2
    assert all(abs(a - 0.6) < 1e-4 for a in exact["alpha"].values())
    noisy = results["paper noise / mean"]  # each fit's standard error, where the noise is
    assert noisy["n_se"] == 2 and 0 < noisy["mean_se"] < 0.2
    assert json.loads((out / "metrics.json").read_text())["results"] == results
    assert "no noise" in (out / "results.txt").read_text()


def test_alpha_spread_of_the_default_pipeline_passes_identify_nothing(tmp_path, monkeypatch):
    """--structure default: identify with its own defaults (the operating point its own "auto"),
    once per seed and noise level, and the report says so."""
    script = load_script("alpha_spread")
    calls = []

    def identify(u, y, **settings):
        calls.append(settings)
        alpha = 0.6 + 0.001 * len(calls)
        spread = {"se": 0.001, "ci95": [alpha - 0.002, alpha + 0.002]}
        return SimpleNamespace(alpha=torch.tensor(alpha)), SimpleNamespace(
            alpha_uncertainty=spread)

    monkeypatch.setattr(script.torchfuzzy, "identify", identify)
    out = tmp_path / "spread"
    results = script.main(["--structure", "default", "--seeds", "1-2", "--n", "200",
                           "--out", str(out)])
    assert calls == [{"offset": "auto", "progress": False}] * 4
    calls.clear()
    script.main(["--structure", "default", "--refit", "--seeds", "1", "--n", "200",
                 "--out", str(tmp_path / "refit")])
    assert calls == [{"offset": "auto", "progress": False, "refit": True}] * 2
    assert set(results) == {"paper noise / auto", "no noise / auto"}
    assert results["paper noise / auto"]["within"] == 2  # 0.601, 0.602 within 0.03
    assert results["no noise / auto"]["within"] == 2  # 0.603, 0.604 within 0.01
    # the intervals 0.601 ± 0.002 and 0.602 ± 0.002 hold 0.6; 0.603 and 0.604's do not
    assert results["paper noise / auto"]["covered"] == 2
    assert results["no noise / auto"]["covered"] == 0
    assert results["no noise / auto"]["mean_se"] == pytest.approx(0.001)
    meta = json.loads((out / "metrics.json").read_text())["meta"]
    assert meta["structure"] == "identify's defaults"


def test_arx_ceiling_reaches_a_noise_free_arx_system_and_reports_excitation(tmp_path):
    """A noise-free ARX recording (na 2, nb 2, delay 1): the ceiling fits it to rounding at a
    structure that holds it; the test half's square wave is seen as new excitation (two levels
    in training, broadband power in the test), the JSON is strict and the table names it."""
    rng = np.random.default_rng(0)
    n = 400
    # training: two levels, each held for 20 samples; test: a square wave at Nyquist
    held = np.repeat(np.where(rng.random(n // 40) > 0.5, 0.5, -0.5), 20)
    u = np.concatenate([held, np.where(np.arange(n // 2) % 2 == 0, 1.0, -1.0)])
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + 0.7 * u[k - 1] + 0.3 * u[k - 2]
    data = tmp_path / "daisy"
    data.mkdir()
    np.savetxt(data / "toy.txt", np.stack([u, y], axis=1))
    out = tmp_path / "ceiling"
    doc = load_script("arx_ceiling").main(["--data", str(data), "--max-order", "3",
                                           "--out", str(out)])
    assert strict_json.load(out / "metrics.json")["results"] == json.loads(
        json.dumps(doc["results"])
    )
    (row,) = doc["results"]
    best = row["ceiling"]
    assert best["fit"] > 100.0 - 1e-6
    assert best["na"] >= 2 and best["nk"] <= 1 and best["nk"] + best["nb"] >= 2
    assert best["structures"] == 2 * (3 + 1) * 3 * 3
    (inp,) = row["excitation"]
    assert inp["train"]["levels"] == 2 and inp["test"]["levels"] == 2
    assert inp["test"]["high_frequency_share"] > 0.9 > inp["train"]["high_frequency_share"]
    assert row["arx_peer"]["fit"] is not None
    assert "| toy | 100.00 |" in (out / "results.md").read_text()


def test_arx_ceiling_refuses_a_folder_without_recordings(tmp_path):
    with pytest.raises(SystemExit, match="no recordings"):
        load_script("arx_ceiling").main(["--data", str(tmp_path), "--out", str(tmp_path / "o")])


def test_bench_fit_time_against_a_baseline_checkout(tmp_path):
    """This checkout as its own baseline, one quick round: each run imports the tree it was
    meant for, on the same data, and returns the same model, so the table says ``same``."""
    out = tmp_path / "ft"
    root = SCRIPTS.parent
    doc = load_script("bench_fit_time").main(
        ["--baseline", str(root), "--only", "narx_a0.5_noise_s1", "--rounds", "1", "--quick",
         "--out", str(out)]
    )
    (row,) = doc["results"]
    assert row["same"] and row["ratio"] > 0
    for key in ("baseline", "tree"):
        (run,) = row["runs"][key]
        assert Path(run["torchfuzzy"]) == root and run["status"] == "ok" and run["seconds"] > 0
    assert strict_json.load(out / "metrics.json")["results"][0]["same"]
    assert "| narx_a0.5_noise_s1 |" in (out / "results.md").read_text()


def test_bench_fit_time_refuses_a_baseline_that_is_not_a_checkout(tmp_path, capsys):
    with pytest.raises(SystemExit):
        load_script("bench_fit_time").main(["--baseline", str(tmp_path), "--out", str(tmp_path)])
    assert "is not a checkout" in capsys.readouterr().err


def test_academic_sensitivity_scores_the_true_system_and_its_alpha_band(tmp_path):
    """At δ = 0 the score is the true system's own (the noise ceiling, computed here from the
    generator); seed 1's input drives the system with α = 0.63 out of its basin within 1000
    samples (a None, not a number); the band is the run of grid points around 0 that hold."""
    script = load_script("academic_sensitivity")
    out = tmp_path / "sens"
    results = script.main(["--seeds", "1", "--deltas=-0.01,0.03", "--out", str(out)])
    fits = results["1"]["fit"]
    _, y, y0 = torchfuzzy.academic_example(1000, 1)
    assert fits["0"] == pytest.approx(float(torchfuzzy.fit_percent(y[500:], y0[500:])))
    assert results["1"]["ceiling"] == fits["0"]
    assert fits["0.03"] is None and fits["-0.01"] < fits["0"]
    assert strict_json.load(out / "metrics.json")["results"] == results
    assert "diverged" in (out / "results.md").read_text()
    assert script.band({"-0.01": 80.0, "0": 85.0, "0.01": 86.0, "0.02": None}, 85.0) == [0.0, 0.01]
    assert script.band({"-0.01": 90.0, "0": 84.0}, 85.0) == []
    with pytest.raises(SystemExit):
        script.main(["--deltas=0.7", "--out", str(out)])
