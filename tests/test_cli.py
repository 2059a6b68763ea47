"""The command line end to end on a small generated recording: fit → evaluate → simulate."""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

import torchfuzzy.cli as cli
from torchfuzzy import FractionalTSModel, academic_example
from torchfuzzy.cli import build_parser, main

N = 300
FAST = ["--na", "2", "--nb", "2", "--nk", "1", "--alpha0", "0.5", "--rules", "2", "--max-iter", "2",
        "--sim-max-iter", "1", "--offset", "none", "--no-guard"]


def run(argv: list[str]) -> int:
    """``main`` in-process; argparse's own errors raise SystemExit, returned as the code."""
    try:
        return main([str(a) for a in argv])
    except SystemExit as exc:
        return int(exc.code or 0)


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("torchfuzzy: error: "), err
    assert "Traceback" not in err
    return lines[0]


@pytest.fixture(scope="module")
def data_csv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    u, y, _ = academic_example(N, seed=1)
    path = tmp_path_factory.mktemp("data") / "academic.csv"
    rows = ["u,y", *(f"{a!r},{b!r}" for a, b in zip(u.tolist(), y.tolist()))]
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture(scope="module")
def fitted(data_csv: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One fit with plots and baselines (what a user gets), shared by the module."""
    out = tmp_path_factory.mktemp("fit") / "run"
    assert main(["fit", str(data_csv), "--out", str(out), *FAST]) == 0
    return out


def test_fit_writes_every_result(fitted: Path, data_csv: Path) -> None:
    for name in ("model.pt", "metrics.json", "history.json", "rules.md", "rules.csv",
                 "io.png", "prediction.png", "simulation.png", "alpha.png"):
        assert (fitted / name).is_file(), name
    assert not list(fitted.glob(".*tmp*")), "a temporary file was left behind"
    assert [p.name for p in fitted.parent.iterdir()] == ["run"], "no staging folder, no lock"
    metrics = json.loads((fitted / "metrics.json").read_text())
    assert metrics["n_rules"] == 2 and 0 < metrics["alpha"] < 1.5
    spread = metrics["alpha_uncertainty"]  # on the training part
    assert spread["alpha"] == metrics["alpha"] and spread["n_rows"] == N // 2 - 2
    assert (spread["se"] > 0 and spread["reason"] is None) or spread["reason"]
    assert metrics["n_train"] == N // 2 and metrics["n_test"] == N - N // 2
    for part in ("train", "test"):
        for mode in ("prediction", "simulation"):
            assert math.isfinite(metrics[part][mode]["fit"])
    assert set(metrics["baselines"]) == {"arx", "fractional_arx"}
    assert metrics["data"] == {"path": str(data_csv), "inputs": ["u"], "output": "y",
                               "time": None, "n_samples": N}
    assert metrics["settings"]["na"] == 2 and metrics["settings"]["max_iter"] == 2
    model = FractionalTSModel.load(fitted / "model.pt")
    assert model.n_rules == 2 and model.na == 2 and model.nb == (2,)


def test_fit_prints_the_summary(data_csv: Path, tmp_path: Path,
                                capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    argv = ["fit", data_csv, "--out", out, *FAST, "--no-plots", "--no-baselines",
            "--inputs", "u", "--output", "y", "--train-fraction", "0.6"]
    assert run(argv) == 0
    text = capsys.readouterr().out
    assert "fuzzy model" in text and "fit% pred tr" in text and "α̂ =" in text
    # --no-plots --no-baselines: the total claims neither
    assert re.search(r"fit in [0-9.]+ s \([0-9.]+ s in all\)", text)
    assert "tensorboard --logdir" not in text
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_train"] == round(0.6 * N)
    assert not (out / "io.png").exists() and "baselines" not in metrics
    se = metrics["alpha_uncertainty"]["se"]
    assert se is None or f"α̂ = {metrics['alpha']:.4f} ± {se:.4f} (standard error)" in text


def test_fit_prints_every_separate_order(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """--separate-orders: the line gives α̂_y and α̂_u with their standard errors, metrics.json
    every order, and the saved model has them."""
    def gl_weights(alpha: float, n: int) -> np.ndarray:
        return np.cumprod([1.0, *((i - 1 - alpha) / i for i in range(1, n))])

    rng = np.random.default_rng(0)
    n = 600
    u = rng.standard_normal(n)
    w, du = gl_weights(0.3, n), np.convolve(u, gl_weights(0.8, n))[:n]
    y = np.zeros(n)
    for k in range(1, n):  # y(k) = 0.5 Δ^0.3 y(k-1) + 0.8 Δ^0.8 u(k-1) + e
        y[k] = 0.5 * (w[:k] @ y[k - 1 :: -1]) + 0.8 * du[k - 1]
    y += 0.01 * y.std() * rng.standard_normal(n)
    path = tmp_path / "plant.csv"
    np.savetxt(path, np.column_stack([u, y]), delimiter=",", header="u,y", comments="")
    out = tmp_path / "run"
    argv = ["fit", path, "--out", out, "--separate-orders", "--na", "1", "--nb", "1", "--nk",
            "1", "--rules", "1", "--input-features", "none", "--no-plots", "--no-baselines"]
    assert run(argv) == 0
    text = capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    (a_y, a_u), (se_y, se_u) = metrics["orders"], metrics["alpha_uncertainty"]["orders_se"]
    assert abs(a_y - 0.3) < 0.02 and abs(a_u - 0.8) < 0.02 and metrics["alpha"] == a_y
    assert (f"α̂_y = {a_y:.4f} ± {se_y:.4f}, α̂_u = {a_u:.4f} ± {se_u:.4f} (standard error)"
            in text)
    assert metrics["structure"]["separate_orders"] is True
    assert FractionalTSModel.load(out / "model.pt").alpha.tolist() == metrics["orders"]


def test_fit_refuses_to_overwrite_without_force(
    fitted: Path, data_csv: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = (fitted / "model.pt").read_bytes()
    assert run(["fit", data_csv, "--out", fitted, *FAST]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "already exists" in line and "--force" in line
    assert (fitted / "model.pt").read_bytes() == before


def test_fit_force_overwrites(data_csv: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    cheap = [*FAST, "--no-plots", "--no-baselines"]
    assert run(["fit", data_csv, "--out", out, *cheap]) == 0
    (out / "metrics.json").write_text("{}")
    assert run(["fit", data_csv, "--out", out, *cheap]) == 2
    assert run(["fit", data_csv, "--out", out, *cheap, "--force"]) == 0
    assert json.loads((out / "metrics.json").read_text())["n_rules"] == 2


def test_evaluate_json_matches_the_fit_test_metrics(
    fitted: Path, data_csv: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # With the training part as warm-up, evaluate scores exactly the fit's test samples.
    assert run(["evaluate", fitted / "model.pt", data_csv, "--json", "--warmup", N // 2]) == 0
    result = json.loads(capsys.readouterr().out)
    test = json.loads((fitted / "metrics.json").read_text())["test"]
    assert result["warmup"] == N // 2 and result["n_evaluated"] == N - N // 2
    for mode in ("prediction", "simulation"):
        for key in ("mse", "fit"):
            assert result[mode][key] == pytest.approx(test[mode][key], rel=1e-9)
    assert result["simulation"]["diverged"] is False


def test_evaluate_default_warmup_is_max_lag(
    fitted: Path, data_csv: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run(["evaluate", fitted / "model.pt", data_csv, "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["warmup"] == result["max_lag"] == 2
    assert result["n_evaluated"] == N - 2
    assert run(["evaluate", fitted / "model.pt", data_csv]) == 0
    text = capsys.readouterr().out
    assert "prediction" in text and "simulation" in text and f"last {N - 2}" in text


def test_simulate_writes_the_free_run(
    fitted: Path, data_csv: Path, tmp_path: Path
) -> None:
    out = tmp_path / "sim.csv"
    assert run(["simulate", fitted / "model.pt", data_csv, "--out", out, "--warmup", 10]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "k,u,y,y_sim"
    assert len(lines) == N + 1
    table = np.genfromtxt(out, delimiter=",", names=True)
    np.testing.assert_array_equal(table["k"], np.arange(N))
    assert np.isnan(table["y_sim"][:10]).all() and np.isfinite(table["y_sim"][10:]).all()
    model = FractionalTSModel.load(fitted / "model.pt")
    u = torch.from_numpy(table["u"])[None, :, None]
    y = torch.from_numpy(table["y"])[None, :, None]
    with torch.no_grad():
        expected = model.simulate(u[:, 10:], y[:, :10], u[:, :10])[0, :, 0].numpy()
    np.testing.assert_array_equal(table["y_sim"][10:], expected)


def test_simulate_inputs_only_starts_at_rest(
    fitted: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "u.txt"
    data.write_text("\n".join(str(v) for v in np.linspace(-1, 1, 40)) + "\n")
    out = tmp_path / "sim.csv"
    assert run(["simulate", fitted / "model.pt", data, "--out", out]) == 0
    assert "at rest" in capsys.readouterr().out
    lines = out.read_text().splitlines()
    assert lines[0] == "k,u,y_sim" and len(lines) == 41
    assert run(["simulate", fitted / "model.pt", data, "--out", out]) == 2
    assert "--force" in one_error_line(capsys.readouterr().err)
    assert run(["simulate", fitted / "model.pt", data, "--out", out, "--warmup", 5,
                "--force"]) == 2
    assert "measured output" in one_error_line(capsys.readouterr().err)


def test_evaluate_reads_npz(fitted: Path, tmp_path: Path,
                           capsys: pytest.CaptureFixture[str]) -> None:
    u, y, _ = academic_example(80, seed=3)
    path = tmp_path / "new.npz"
    np.savez(path, u=u.numpy(), y=y.numpy())
    assert run(["evaluate", fitted / "model.pt", path, "--inputs", "u", "--output", "y",
                "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_samples"] == 80


@pytest.mark.parametrize("command", ["demo", "fit", "evaluate", "simulate"])
def test_help_describes_every_option(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert run([command, "--help"]) == 0
    text = capsys.readouterr().out
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parser = sub.choices[command]
    for action in parser._actions:
        assert action.help, f"{command}: {action.option_strings or action.dest} has no help"
        for flag in action.option_strings:
            assert flag in text, f"{command} --help does not list {flag}"
        if not action.option_strings:
            assert action.metavar in text


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--inputs", "7"], "column 7 does not exist"),
        (["--output", "torque"], "column 'torque' does not exist"),
        (["--inputs", "u", "--output", "u"], "both an input and the output"),
        (["--inputs", "u,y"], "every column is an input"),
    ],
)
def test_fit_bad_columns(argv: list[str], needle: str, data_csv: Path, tmp_path: Path,
                         capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["fit", data_csv, "--out", tmp_path / "run", *FAST, *argv]) == 2
    assert needle in one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "run" / "model.pt").exists()


@pytest.mark.parametrize(
    "argv",
    [
        ["fit", "data.csv"],  # --out missing
        ["fit", "data.csv", "--out", "o", "--rules", "0"],
        ["fit", "data.csv", "--out", "o", "--train-fraction", "1.5"],
        ["fit", "data.csv", "--out", "o", "--solver", "newton"],
        ["fit", "data.csv", "--out", "o", "--nb", "3,x"],
        ["fit", "data.csv", "--out", "o", "--inputs", "0,,1"],
        ["evaluate", "model.pt"],
        ["simulate", "model.pt", "data.csv"],  # --out missing
        ["frobnicate"],
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv: list[str],
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert run(argv) == 2
    one_error_line(capsys.readouterr().err)


def test_bad_files(fitted: Path, data_csv: Path, tmp_path: Path,
                   capsys: pytest.CaptureFixture[str]) -> None:
    model = fitted / "model.pt"
    bad = tmp_path / "bad.csv"
    lines = data_csv.read_text().splitlines()
    lines[4] = "0.25,abc"
    bad.write_text("\n".join(lines) + "\n")
    cases = [
        (["fit", bad, "--out", tmp_path / "o", *FAST], "line 5, column 2: 'abc' is not a number"),
        (["fit", tmp_path / "missing.csv", "--out", tmp_path / "o"], "no such data file"),
        (["evaluate", model, tmp_path / "missing.csv"], "no such data file"),
        (["evaluate", tmp_path / "missing.pt", data_csv], "no such model file"),
        (["evaluate", data_csv, data_csv], "is not a FractionalTSModel checkpoint"),
        (["evaluate", model, bad], "line 5"),
        (["evaluate", model, data_csv, "--warmup", 1], "--warmup 1"),
        (["evaluate", model, data_csv, "--warmup", N], f"--warmup {N}"),
        (["simulate", model, data_csv, "--out", tmp_path / "s.csv", "--inputs", "0,1",
          "--output", "0"], "both an input and the output"),
    ]
    for argv, needle in cases:
        assert run(argv) == 2, argv
        assert needle in one_error_line(capsys.readouterr().err), argv
    three = tmp_path / "three.csv"
    three.write_text("a,b,c\n" + "\n".join("1.0,2.0,3.0" for _ in range(20)) + "\n")
    assert run(["evaluate", model, three]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "has no column 'u', an input the model was fitted on" in line and "--inputs" in line
    assert run(["evaluate", model, three, "--inputs", "a,b", "--output", "c"]) == 2
    assert "the model has 1 input(s) but 2" in one_error_line(capsys.readouterr().err)


def test_cuda_unavailable_is_a_clear_error(data_csv: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    assert run(["fit", data_csv, "--out", tmp_path / "o", "--device", "cuda"]) == 2
    assert "CUDA is not available" in one_error_line(capsys.readouterr().err)


def test_python_dash_m(fitted: Path, data_csv: Path, tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "torchfuzzy", "evaluate", str(fitted / "model.pt"),
           str(data_csv), "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["n_samples"] == N
    cmd = [sys.executable, "-m", "torchfuzzy", "evaluate", str(fitted / "model.pt"),
           str(tmp_path / "missing.csv")]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2
    assert "no such data file" in one_error_line(done.stderr)


# -- columns: recorded names, the time axis, workspaces ----------------------------------------
def write_csv(path: Path, header: list[str], columns: list[list[float]]) -> Path:
    rows = [",".join(header), *(",".join(repr(v) for v in row) for row in zip(*columns))]
    path.write_text("\n".join(rows) + "\n")
    return path


def tiny_model(path: Path, n_inputs: int, signals: dict | None) -> FractionalTSModel:
    """A one-rule model of the academic data, built without a fit (milliseconds), saved."""
    u, y, _ = academic_example(120, seed=2)
    u = torch.stack([u * (j + 1) for j in range(n_inputs)], dim=-1)
    model = FractionalTSModel(n_inputs, 1, 1, 1, alpha=0.5)
    model.set_rules(torch.zeros(1, model.n_antecedents))
    model.fit_standardization(u, y).fit_consequents(u, y)
    model.signals = signals
    model.save(path)
    return model


def test_fit_records_the_column_names_in_the_model(fitted: Path) -> None:
    model = FractionalTSModel.load(fitted / "model.pt")
    assert model.signals == {"inputs": ["u"], "output": "y", "time": None, "sampling_time": None,
                             "units": {}}


def test_evaluate_and_simulate_find_the_recorded_columns(
    fitted: Path, data_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The same recording, columns reordered and one more: read by name, nothing to choose.
    u, y, _ = academic_example(N, seed=1)
    other = write_csv(tmp_path / "other.csv", ["y", "temperature", "u"],
                      [y.tolist(), [20.0 + 0.01 * k for k in range(N)], u.tolist()])
    model = fitted / "model.pt"
    assert run(["evaluate", model, other, "--json"]) == 0
    moved = json.loads(capsys.readouterr().out)
    assert run(["evaluate", model, data_csv, "--json"]) == 0
    original = json.loads(capsys.readouterr().out)
    assert (moved["inputs"], moved["output"]) == (["u"], "y")
    assert moved["prediction"] == original["prediction"]
    assert run(["simulate", model, other, "--out", tmp_path / "s.csv"]) == 0
    assert (tmp_path / "s.csv").read_text().splitlines()[0] == "k,u,y,y_sim"


def test_simulate_on_time_and_inputs_starts_at_rest_and_keeps_the_time(
    fitted: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    u = np.linspace(-1, 1, 40).tolist()
    data = write_csv(tmp_path / "tu.csv", ["time", "u"], [[0.5 * k for k in range(40)], u])
    out = tmp_path / "sim.csv"
    assert run(["simulate", fitted / "model.pt", data, "--out", out]) == 0
    text = capsys.readouterr().out
    assert "no measured output" in text and "time axis 'time' (step 0.5)" in text
    table = np.genfromtxt(out, delimiter=",", names=True)
    assert table.dtype.names == ("k", "time", "u", "y_sim")
    np.testing.assert_array_equal(table["time"], 0.5 * np.arange(40))
    np.testing.assert_array_equal(table["u"], u)
    assert np.isfinite(table["y_sim"]).all()


def test_simulate_never_takes_the_output_for_an_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Issue 16: a 2-input model on a u,y file took y as u2 and simulated "at rest".
    u, y, _ = academic_example(60, seed=1)
    uy = write_csv(tmp_path / "uy.csv", ["u", "y"], [u.tolist(), y.tolist()])
    headerless = tmp_path / "uy.txt"
    headerless.write_text("\n".join(f"{a!r} {b!r}" for a, b in zip(u.tolist(), y.tolist())))
    out = tmp_path / "sim.csv"
    recorded = {"inputs": ["u1", "u2"], "output": "y", "time": None, "sampling_time": None}
    tiny_model(tmp_path / "named.pt", 2, recorded)
    tiny_model(tmp_path / "old.pt", 2, None)  # saved before models recorded names
    cases = [
        ("named.pt", uy, "has no column 'u1', an input the model was fitted on"),
        ("old.pt", uy, "the model records no column names"),
        ("old.pt", headerless, "the file has no header"),
        ("named.pt", headerless, "the file has no header"),
    ]
    for model, data, needle in cases:
        assert run(["simulate", tmp_path / model, data, "--out", out]) == 2, (model, data)
        line = one_error_line(capsys.readouterr().err)
        assert needle in line and "--inputs" in line, line
        assert not out.exists()
    # Told which columns are the inputs, it does what it is told.
    assert run(["simulate", tmp_path / "old.pt", uy, "--out", out, "--inputs", "u,y"]) == 0


def test_fit_reads_a_time_column_as_the_time_axis(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    u, y, _ = academic_example(N, seed=1)
    data = write_csv(tmp_path / "tuy.csv", ["Time [s]", "voltage", "speed"],
                     [[0.01 * k for k in range(N)], u.tolist(), y.tolist()])
    out = tmp_path / "run"
    argv = ["fit", data, "--out", out, *FAST, "--no-plots", "--no-baselines", "--tensorboard"]
    assert run(argv) == 0
    text = capsys.readouterr().out
    assert "inputs ['voltage'], output 'speed', time axis 'Time [s]' (step 0.01)" in text
    assert f"tensorboard --logdir {out / 'tensorboard'}" in text
    data_record = json.loads((out / "metrics.json").read_text())["data"]
    assert data_record["inputs"] == ["voltage"] and data_record["output"] == "speed"
    assert data_record["time"]["name"] == "Time [s]"
    assert data_record["time"]["sampling_time"] == pytest.approx(0.01)
    assert (data_record["time"]["start"], data_record["time"]["end"]) == (0.0, 0.01 * (N - 1))
    model = FractionalTSModel.load(out / "model.pt")
    assert model.n_inputs == 1
    assert model.signals["time"] == "Time [s]"
    assert model.signals["sampling_time"] == pytest.approx(0.01)
    assert model.signals["units"] == {"Time [s]": "s"}  # the unit a header states (issue 13)


def test_fit_says_which_input_features_it_kept(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from torchfuzzy.datasets import fractional_hammerstein

    u, y, _ = fractional_hammerstein(600, alpha=0.45, nonlinearity="quadratic", noise=0.01,
                                     seed=4)
    data = write_csv(tmp_path / "hammerstein.csv", ["u", "y"], [u.tolist(), y.tolist()])
    fast = ["--rules", "1", "--max-order", "3", "--max-delay", "1", "--no-plots",
            "--no-baselines"]
    assert run(["fit", data, "--out", tmp_path / "auto", *fast]) == 0
    line = next(t for t in capsys.readouterr().out.splitlines() if t.startswith("structure"))
    assert re.search(r", input features (poly|partition of \d sets), operating point", line)
    assert run(["fit", data, "--out", tmp_path / "none", *fast, "--input-features", "none"]) == 0
    line = next(t for t in capsys.readouterr().out.splitlines() if t.startswith("structure"))
    assert "input features" not in line


def test_fit_says_when_the_model_has_output_products(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The structure line names output products where the model has them, and the rule table
    holds their coefficients (p_l1_l2: the academic example's Δy(k-1)·Δy(k-2))."""
    u, y, _ = academic_example(N, seed=2)
    data = write_csv(tmp_path / "academic.csv", ["u", "y"], [u.tolist(), y.tolist()])
    fast = ["--na", "2", "--nb", "2", "--nk", "1", "--rules", "1", "--input-features", "poly",
            "--no-plots", "--no-baselines", "--max-iter", "2", "--sim-max-iter", "1"]
    out = tmp_path / "products"
    assert run(["fit", data, "--out", out, *fast, "--output-products", "yes"]) == 0
    line = next(t for t in capsys.readouterr().out.splitlines() if t.startswith("structure"))
    assert ", input features poly, output products, operating point" in line
    assert "p_l1_l2" in FractionalTSModel.load(out / "model.pt").rules().to_csv()
    assert run(["fit", data, "--out", tmp_path / "plain", *fast, "--no-output-products"]) == 0
    line = next(t for t in capsys.readouterr().out.splitlines() if t.startswith("structure"))
    assert "output products" not in line


def test_the_recorded_time_axis_is_found_wherever_it_stands(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A model fitted with a time axis finds that column by name in new data even where it is
    not the first column (it was read as a signal, or lost, before)."""
    u, y, _ = academic_example(N, seed=1)
    t = [0.01 * k for k in range(N)]
    data = write_csv(tmp_path / "tuy.csv", ["time", "voltage", "speed"],
                     [t, u.tolist(), y.tolist()])
    out = tmp_path / "run"
    assert run(["fit", data, "--out", out, *FAST, "--no-plots", "--no-baselines"]) == 0
    moved = write_csv(tmp_path / "moved.csv", ["voltage", "time", "speed"],
                      [u.tolist(), t, y.tolist()])
    capsys.readouterr()
    assert run(["evaluate", out / "model.pt", moved]) == 0
    assert "time axis 'time' (step 0.01)" in capsys.readouterr().out
    sim = tmp_path / "sim.csv"
    assert run(["simulate", out / "model.pt", moved, "--out", sim]) == 0
    assert "time axis 'time' (step 0.01)" in capsys.readouterr().out
    assert sim.read_text().splitlines()[0] == "k,time,voltage,speed,speed_sim"


def test_uneven_time_and_another_sampling_time_are_warned(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recorded = {"inputs": ["u"], "output": "y", "time": "t", "sampling_time": 0.1}
    tiny_model(tmp_path / "m.pt", 1, recorded)
    u, y, _ = academic_example(50, seed=1)
    uneven = write_csv(tmp_path / "uneven.csv", ["t", "u", "y"],
                       [[k + 0.3 * (k % 2) for k in range(50)], u.tolist(), y.tolist()])
    assert run(["evaluate", tmp_path / "m.pt", uneven, "--json"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("torchfuzzy: warning: ") and "evenly" in err[0]
    slow = write_csv(tmp_path / "slow.csv", ["t", "u", "y"],
                     [[0.2 * k for k in range(50)], u.tolist(), y.tolist()])
    assert run(["evaluate", tmp_path / "m.pt", slow, "--json"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "sampled every 0.2" in err[0] and "0.1 apart" in err[0]


def test_a_workspace_mat_file_with_a_sampling_time_and_parameters(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scipy_io = pytest.importorskip("scipy.io")
    u, y, _ = academic_example(50, seed=1)
    workspace = tmp_path / "workspace.mat"
    scipy_io.savemat(workspace, {"Ts": 0.01, "u": u.numpy()[:, None], "y": y.numpy()[:, None],
                                 "p": np.array([1.0, 2.0, 3.0])})
    tiny_model(tmp_path / "old.pt", 1, None)
    assert run(["evaluate", tmp_path / "old.pt", workspace]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "Ts (1, 1)" in line and "p (1, 3)" in line and "--inputs/--output" in line
    assert run(["evaluate", tmp_path / "old.pt", workspace, "--inputs", "u", "--output", "y",
                "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["n_samples"] == 50
    # A model fitted on those variables finds them by itself.
    recorded = {"inputs": ["u"], "output": "y", "time": None, "sampling_time": None}
    tiny_model(tmp_path / "named.pt", 1, recorded)
    assert run(["evaluate", tmp_path / "named.pt", workspace, "--json"]) == 0


def test_fit_refuses_a_constant_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    u, _, _ = academic_example(N, seed=1)
    data = write_csv(tmp_path / "flat.csv", ["u", "y"], [u.tolist(), [1.5] * N])
    assert run(["fit", data, "--out", tmp_path / "run", *FAST]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "output column 'y' is constant (1.5) on the training part" in line
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("score", ["free_run", "one_step"])
def test_twenty_rows_fit_one_rule_without_an_internal_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], score: str
) -> None:
    """20 rows support one rule: the fit says nothing about SKFCM's max_clusters (it used to
    fail with "max_clusters must be an int >= 2", a name the user never gave)."""
    u, y, _ = academic_example(20, seed=1)
    data = write_csv(tmp_path / "short.csv", ["u", "y"], [u.tolist(), y.tolist()])
    code = run(["fit", data, "--out", tmp_path / "run", "--rule-score", score, "--no-baselines"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "max_clusters" not in captured.out + captured.err
    # the total names only what ran (it claimed the baselines without them)
    assert re.search(r"\([0-9.]+ s in all, with figures\)", captured.out)
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["n_rules"] == 1


# -- messages ----------------------------------------------------------------------------------
def test_warnings_are_one_line(monkeypatch: pytest.MonkeyPatch,
                               capsys: pytest.CaptureFixture[str]) -> None:
    def noisy(args: argparse.Namespace) -> int:
        warnings.warn("the data look odd:\n  check them", UserWarning, stacklevel=1)
        return 0

    monkeypatch.setattr(cli, "_evaluate", noisy)
    before = warnings.showwarning
    assert run(["evaluate", "model.pt", "data.csv"]) == 0
    assert capsys.readouterr().err == "torchfuzzy: warning: the data look odd: check them\n"
    assert warnings.showwarning is before


def test_a_repeated_warning_is_shown_once(monkeypatch: pytest.MonkeyPatch,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    """A fit can warn at every least-squares solve: each text once, then how many were left
    out (a newcomer saw the same line 13 times)."""
    def noisy(args: argparse.Namespace) -> int:
        with warnings.catch_warnings():
            warnings.simplefilter("always")  # as from the many call sites of a fit
            for text in ("ill-conditioned", "ill-conditioned", "odd", "ill-conditioned"):
                warnings.warn(text, UserWarning, stacklevel=1)
        return 0

    monkeypatch.setattr(cli, "_evaluate", noisy)
    assert run(["evaluate", "model.pt", "data.csv"]) == 0
    assert capsys.readouterr().err.splitlines() == [
        "torchfuzzy: warning: ill-conditioned",
        "torchfuzzy: warning: odd",
        "torchfuzzy: warning: 2 repeat(s) of the warning(s) above left out",
    ]


def test_a_diverging_simulation_exits_2_and_names_an_option_that_exists(
    fitted: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "big.txt"
    data.write_text("\n".join(str(v) for v in np.linspace(-1e3, 1e3, 50)) + "\n")
    out = tmp_path / "sim.csv"
    assert run(["simulate", fitted / "model.pt", data, "--out", out]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "diverged" in line and not out.exists()
    options = re.findall(r"--[a-z-]+", line)
    assert options == ["--divergence-factor", "--divergence-factor"]
    args = build_parser().parse_args(["simulate", "m.pt", "d.csv", "--out", "s.csv",
                                      "--divergence-factor", "1e9"])
    assert args.divergence_factor == 1e9
    assert run(["simulate", fitted / "model.pt", data, "--out", out,
                "--divergence-factor", "none"]) == 0


# -- a fast front door -------------------------------------------------------------------------
def python(code: str) -> subprocess.CompletedProcess[str]:
    """Run ``code`` in a fresh interpreter (nothing imported yet); it must succeed."""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    return done


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["simulate", "--help"]])
def test_help_does_not_import_torch(argv: list[str]) -> None:
    code = (
        "import runpy, sys\n"
        f"sys.argv = ['torchfuzzy', *{argv!r}]\n"
        "try:\n"
        "    runpy.run_module('torchfuzzy', run_name='__main__', alter_sys=True)\n"
        "except SystemExit as exit:\n"
        "    assert exit.code == 0, exit.code\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'numpy')),"
        " file=sys.stderr)\n"
    )
    done = python(code)
    assert done.stderr.strip() == "[]"
    assert "torchfuzzy" in done.stdout


def test_the_package_loads_its_names_on_first_use() -> None:
    code = (
        "import sys, torchfuzzy\n"
        "assert 'torch' not in sys.modules\n"
        "assert callable(torchfuzzy.identify) and 'torch' in sys.modules\n"
        "from torchfuzzy import FractionalTSModel, load_io\n"
        "assert all(getattr(torchfuzzy, name) is not None for name in torchfuzzy.__all__)\n"
        "assert torchfuzzy.experiment.PAPER_SETTINGS['nk'] == 1\n"
        "try:\n"
        "    torchfuzzy.no_such_name\n"
        "except AttributeError as err:\n"
        "    assert 'no_such_name' in str(err)\n"
        "else:\n"
        "    raise AssertionError('no AttributeError')\n"
    )
    python(code)


def test_one_sample_a_device_a_pipe_and_a_directory_get_one_clear_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 16: 1 sample gave a RuntimeError traceback; /dev/null and a FIFO, which exist and
    can be read, were 'no such data file'."""
    import os
    import threading

    one = tmp_path / "one.csv"
    one.write_text("u,y\n1,2\n")
    assert run(["fit", one, "--out", tmp_path / "o1"]) == 2
    assert "has 1 sample(s): too few to split" in one_error_line(capsys.readouterr().err)
    assert run(["fit", "/dev/null", "--out", tmp_path / "o2"]) == 2
    assert "/dev/null: no numeric rows found" in one_error_line(capsys.readouterr().err)
    assert run(["fit", tmp_path, "--out", tmp_path / "o3"]) == 2
    assert "is a directory" in one_error_line(capsys.readouterr().err)
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    writer = threading.Thread(target=fifo.write_text, args=("u,y\n1,2\n",))
    writer.start()
    assert run(["fit", fifo, "--out", tmp_path / "o4"]) == 2
    writer.join(timeout=10)
    assert "has 1 sample(s)" in one_error_line(capsys.readouterr().err)  # it was read
    assert not any((tmp_path / f"o{i}").exists() for i in range(1, 5))


def test_a_fit_through_the_cli_does_not_depend_on_the_units(tmp_path: Path) -> None:
    """Issue 16, through the CLI: the output in µ-units moved by 273.15 and the input in
    mega-units moved by 1000 (the structure search, rules and both stages at their defaults,
    small orders) give the same test fit % and α̂ as the original file."""
    u, y, _ = academic_example(200, seed=2)
    fits = []
    for su, sy, cu, cy in ((1.0, 1.0, 0.0, 0.0), (1e6, 1e-6, 1000.0, 273.15)):
        path = tmp_path / f"d{su:g}.csv"
        path.write_text("u,y\n" + "".join(
            f"{a * su + cu!r},{b * sy + cy!r}\n" for a, b in zip(u.tolist(), y.tolist())))
        out = tmp_path / f"o{su:g}"
        assert run(["fit", path, "--out", out, "--max-order", "2", "--max-delay", "1",
                    "--max-iter", "3", "--sim-max-iter", "3", "--no-plots",
                    "--no-baselines"]) == 0
        metrics = json.loads((out / "metrics.json").read_text())
        fits.append((metrics["test"]["simulation"]["fit"], metrics["alpha"]))
    assert fits[1][0] == pytest.approx(fits[0][0], rel=1e-6)
    assert fits[1][1] == pytest.approx(fits[0][1], rel=1e-6, abs=1e-9)


# -- several recordings ------------------------------------------------------------------------
def _write_csv(path: Path, n: int, seed: int, header: str = "u,y") -> Path:
    u, y, _ = academic_example(n, seed=seed)
    rows = [header, *(f"{a!r},{b!r}" + (",0.0" * (header.count(",") - 1))
                      for a, b in zip(u.tolist(), y.tolist()))]
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("recordings")
    return {name: _write_csv(folder / f"{name}.csv", n, seed)
            for name, n, seed in (("a", 260, 1), ("b", 170, 2), ("c", 200, 3))}


@pytest.fixture(scope="module")
def multi_fit(recordings: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("multi") / "run"
    argv = ["fit", recordings["a"], recordings["b"], "--test", recordings["c"], "--out", out,
            *FAST, "--no-plots"]
    assert run(argv) == 0
    return out


def test_fit_on_several_files_scores_each_recording_and_pools_them(
    multi_fit: Path, recordings: dict[str, Path]
) -> None:
    result = json.loads((multi_fit / "metrics.json").read_text())
    per = result["recordings"]
    assert [r["name"] for r in per["train"]] == [str(recordings["a"]), str(recordings["b"])]
    assert [r["n_samples"] for r in per["train"]] == [260, 170]
    assert per["validation"] == [] and result["validation"] is None
    assert result["test"] == {k: v for k, v in per["test"][0].items()
                              if k in ("prediction", "simulation")}
    # pooled train fit %: 100 (1 - ‖e‖ / ‖y - ȳ‖) over both recordings' errors together, each
    # run free from its own first max_lag samples
    model = FractionalTSModel.load(multi_fit / "model.pt")
    k0, ys, es = model.max_lag, [], []
    for name in ("a", "b"):
        data = torch.tensor(np.loadtxt(recordings[name], delimiter=",", skiprows=1))
        u, y = data[None, :, :1], data[None, :, 1:]
        with torch.no_grad():
            y_sim = model.simulate(u[:, k0:], y[:, :k0], u[:, :k0])
        ys.append(y[0, k0:, 0])
        es.append((y[:, k0:] - y_sim)[0, :, 0])
    y, e = torch.cat(ys), torch.cat(es)
    pooled = 100 * (1 - e.norm() / (y - y.mean()).norm())
    assert result["train"]["simulation"]["fit"] == pytest.approx(float(pooled), rel=1e-9)
    assert per["train"][0]["simulation"]["fit"] != pytest.approx(float(pooled), rel=1e-6)


def test_evaluate_scores_a_whole_separate_recording_from_rest(
    multi_fit: Path, recordings: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert run(["evaluate", multi_fit / "model.pt", recordings["c"], "--json",
                "--warmup", 0]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["warmup"] == 0 and result["n_evaluated"] == 200
    model = FractionalTSModel.load(multi_fit / "model.pt")
    data = torch.tensor(np.loadtxt(recordings["c"], delimiter=",", skiprows=1))
    with torch.no_grad():
        y_sim = model.simulate(data[None, :, :1])  # at rest
    y = data[:, 1]
    fit = 100 * (1 - (y - y_sim[0, :, 0]).norm() / (y - y.mean()).norm())
    assert result["simulation"]["fit"] == pytest.approx(float(fit), rel=1e-9)
    assert result["n_predicted"] == 200 - model.max_lag


@pytest.mark.parametrize("flag", ["--test", "--validate"])
def test_fit_refuses_a_recording_with_other_columns(
    flag: str, recordings: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = _write_csv(tmp_path / "other.csv", 100, 4, header="u,y,v")
    argv = ["fit", recordings["a"], recordings["b"], flag, other, "--out", tmp_path / "o", *FAST]
    assert run(argv) == 2
    line = one_error_line(capsys.readouterr().err)
    assert str(other) in line and "same columns" in line


def test_fit_names_the_file_of_a_too_short_recording(
    recordings: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    short = _write_csv(tmp_path / "short.csv", 5, 4)
    argv = ["fit", recordings["a"], short, "--out", tmp_path / "o", *FAST]
    assert run(argv) == 2
    line = one_error_line(capsys.readouterr().err)
    assert f"recording 1 ({short}) has 5 samples" in line


def test_fit_says_when_the_model_depends_on_the_units_zero(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Where --offset auto keeps the units' zero, the fit says that the model would differ in
    other units and names the option that does not; around the training means it says nothing."""
    g = torch.Generator().manual_seed(0)
    u = (3.0 + 4.0 * torch.rand(10, generator=g, dtype=torch.float64)).repeat_interleave(40)
    y = torch.zeros(400, dtype=torch.float64)
    for k in range(1, 400):  # at rest at 0 before the recording: the units' zero is physical
        y[k] = 0.9 * y[k - 1] + 0.3 * u[k - 1]
    y += 0.01 * torch.randn(400, generator=g, dtype=torch.float64)
    data = write_csv(tmp_path / "plant.csv", ["u", "y"], [u.tolist(), y.tolist()])
    fast = ["--max-order", "2", "--max-delay", "1", "--rules", "1", "--max-iter", "3",
            "--sim-max-iter", "2", "--no-plots", "--no-baselines"]
    assert run(["fit", data, "--out", tmp_path / "auto", *fast, "--offset", "auto",
                "--bias", "no"]) == 0
    text = capsys.readouterr().out
    assert "--offset auto kept the units' zero" in text and "--offset mean fits one model" in text
    assert run(["fit", data, "--out", tmp_path / "mean", *fast, "--offset", "mean"]) == 0
    assert "units' zero" not in capsys.readouterr().out


# A short fit whose rule search (where the comparisons with rules are made) is the default's.
RULES_ONLY = ["--max-iter", "2", "--sim-max-iter", "2", "--no-plots", "--no-baselines"]


def _fit_notes(data: Path, out: Path, capsys: pytest.CaptureFixture[str],
               *extra: str) -> tuple[str, dict]:
    """``torchfuzzy fit`` of ``data`` into ``out``: what it printed, and its structure search
    report from metrics.json."""
    assert run(["fit", data, "--out", out, *RULES_ONLY, *extra]) == 0
    text = capsys.readouterr().out
    return text, json.loads((out / "metrics.json").read_text())["structure"]["search"]


def test_fit_says_when_the_rules_took_fewer_lags(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Where the rule base of a smaller structure replaces the linear search's orders, the fit
    says which, on what score, and how to fix the orders; fixed orders say nothing."""
    from torchfuzzy import fractional_narx

    u, y, _ = fractional_narx(1000, alpha=0.5, seed=1)
    data = write_csv(tmp_path / "narx.csv", ["u", "y"], [u.tolist(), y.tolist()])
    text, search = _fit_notes(data, tmp_path / "auto", capsys)
    compared = search["orders_with_rules"]
    kept = compared["kept"]
    assert (kept["na"], kept["nb"]) != (compared["tried"][0]["na"], compared["tried"][0]["nb"])
    assert (f"note: the rule base fits the held-out free run better with fewer lags: "
            f"na={kept['na']} nb={kept['nb']}") in text
    assert "--na/--nb fix the orders" in text
    text, _ = _fit_notes(data, tmp_path / "fixed", capsys, "--na", "2", "--nb", "2", "--nk", "1")
    assert "fewer lags" not in text


def test_fit_says_when_the_rules_took_the_other_constant(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Where the rule base with a constant per rule replaces the structure search's choice, the
    fit says so, on what score, and how to fix it; a fixed constant says nothing."""
    from tests.identification.ident_helpers import saturating_sensor

    u, y = saturating_sensor(600, seed=1)
    data = write_csv(tmp_path / "sensor.csv", ["u", "y"], [u.tolist(), y.tolist()])
    text, search = _fit_notes(data, tmp_path / "auto", capsys)
    compared = search["constant_with_rules"]
    assert compared["kept"] is True and compared["tried"][0]["bias"] is False
    kept = compared["tried"][1]
    assert ("note: the rule base fits the held-out free run better with a constant term per "
            f"rule ({kept['n_rules']} rules, held-out score {kept['score']:.4g}") in text
    assert "--bias yes/no fixes it" in text
    text, _ = _fit_notes(data, tmp_path / "fixed", capsys, "--bias", "no")
    assert "constant term per rule" not in text


def test_fit_says_when_the_rules_refused_the_input_features(
    tmp_path: Path, ph_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """On pH the cubic basis wins the one-rule structure search and loses with rules: the fit
    says so, on what score, and how to keep the basis anyway."""
    text, search = _fit_notes(ph_path, tmp_path / "ph", capsys, "--input-features", "auto")
    plain, cubic = search["features_with_rules"]["tried"]
    assert ("note: --input-features auto: the poly basis won the structure search of the "
            "one-rule model, but the rule base without it fits the held-out free run better "
            f"({plain['n_rules']} rules, held-out score {plain['score']:.4g}, against "
            f"{cubic['n_rules']} rules and {cubic['score']:.4g} with it); --input-features "
            "poly keeps it") in text


def test_the_program_exits_with_mains_code_and_a_frozen_heap(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """``torchfuzzy`` (``cli.run``) exits with main's status, the heap frozen so that the
    interpreter's teardown skips collecting torch's objects; ``main`` alone leaves it alone."""
    import gc

    monkeypatch.setattr(cli, "main", lambda argv=None: 3)
    before = gc.get_freeze_count()
    try:
        with pytest.raises(SystemExit) as exit_:
            cli.run()
        assert exit_.value.code == 3
        assert gc.get_freeze_count() > before
    finally:
        gc.unfreeze()


def test_fit_says_when_the_orders_were_searched_again_at_the_partition_kept(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Where the orders searched again at a finer partition replace those found with three
    sets, the fit names both with their held-out RMSEs; fixed orders say nothing."""
    from torchfuzzy import fractional_hammerstein

    u, y, _ = fractional_hammerstein(1000, alpha=0.8, nonlinearity="saturation",
                                     excitation="filtered_noise", seed=2)
    data = write_csv(tmp_path / "sat.csv", ["u", "y"], [u.tolist(), y.tolist()])
    text, search = _fit_notes(data, tmp_path / "auto", capsys, "--input-features", "partition",
                              "--rules", "1")
    again = search["orders_at_sets"]
    assert again["kept"] and (again["searched"]["na"], again["searched"]["nb"]) == (2, [2])
    assert (f"note: the orders were searched again with the {again['sets']}-set partition: "
            f"na=2 nb=[2] (held-out free-run RMSE {again['searched']['rmse']:.4g} against "
            f"{again['found']['rmse']:.4g} at na=10 nb=[1]") in text
    text, _ = _fit_notes(data, tmp_path / "fixed", capsys, "--input-features", "partition",
                         "--rules", "1", "--na", "10", "--nb", "1", "--nk", "1")
    assert "searched again" not in text


def test_fit_says_when_the_partition_took_more_sets(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """feature_sets="auto" keeping more than three sets is said, with both held-out RMSEs and
    how to fix the count; a fixed count says nothing."""
    from torchfuzzy import fractional_hammerstein

    u, y, _ = fractional_hammerstein(500, alpha=0.8, nonlinearity="saturation",
                                     excitation="filtered_noise", seed=1)
    data = write_csv(tmp_path / "sat.csv", ["u", "y"], [u.tolist(), y.tolist()])
    true = ("--input-features", "partition", "--na", "2", "--nb", "2", "--nk", "1",
            "--rules", "1")
    text, search = _fit_notes(data, tmp_path / "auto", capsys, *true)
    sets = search["feature_sets"]
    assert sets > 3 and search["partition_sets"][0]["sets"] == 3
    assert f"note: --feature-sets auto: the partition kept {sets} sets" in text
    assert "--feature-sets N fixes the count" in text
    text, _ = _fit_notes(data, tmp_path / "fixed", capsys, *true, "--feature-sets", "3")
    assert "--feature-sets auto" not in text

