"""evaluate / run_experiment: the SPEC §5 metrics, the metrics.json schema, the written files,
TensorBoard records, reload of model.pt, and divergence reported rather than raised."""

from __future__ import annotations

import hashlib
import json
import math

import PIL.Image
import pytest
import torch

import torchfuzzy.experiment as experiment
from torchfuzzy import (
    FitHistory,
    FractionalTSModel,
    academic_example,
    evaluate,
    format_summary,
    identify,
    read_scalars,
    read_tags,
    run_experiment,
)
from torchfuzzy.experiment import finite_json

from . import strict_json

SETTINGS = {"na": 2, "nb": 2, "nk": 1, "alpha0": 0.5, "rules": 2, "max_iter": 2, "sim_max_iter": 1,
            "offset": "none", "guard": False, "input_features": "none", "progress": False}
METRIC_KEYS = {"mse", "rmse", "fit", "error_range"}
FILES = ("metrics.json", "history.json", "model.pt", "rules.md", "rules.csv", "io.png",
         "prediction.png", "simulation.png", "alpha.png")


@pytest.fixture(scope="module")
def data() -> tuple[torch.Tensor, torch.Tensor]:
    u, y, _ = academic_example(300, seed=1)
    return u, y


@pytest.fixture(scope="module")
def experiment_dir(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("experiment")
    result = run_experiment(*data, out, name="small", settings=SETTINGS, tensorboard=True,
                            extra={"true_alpha": 0.6})
    return out, result


def check_part_metrics(block: dict, *, diverged_allowed: bool = False) -> None:
    for part in ("train", "test"):
        for mode in ("prediction", "simulation"):
            m = block[part][mode]
            assert METRIC_KEYS <= set(m), (part, mode, m)
            if m.get("diverged"):
                assert diverged_allowed and isinstance(m["diverged_at_step"], int)
                continue
            assert m["mse"] >= 0 and math.isfinite(m["mse"])
            assert m["rmse"] == pytest.approx(math.sqrt(m["mse"]))
            assert m["fit"] <= 100.0
            lo, hi = m["error_range"]
            assert lo <= hi
            assert max(abs(lo), abs(hi)) >= m["rmse"] - 1e-12


def test_metrics_json_schema(experiment_dir):
    out, result = experiment_dir
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk == json.loads(json.dumps(result))
    assert on_disk["name"] == "small" and on_disk["true_alpha"] == 0.6
    assert 0.0 < on_disk["alpha"] < 1.5
    assert on_disk["n_rules"] == 2
    # θ (2 rules × 4) + centres (2 × the antecedent's columns) + widths (2) + α
    structure = on_disk["structure"]
    kept = structure["antecedent"]
    assert kept in [a["names"] for a in structure["antecedent_search"]]
    assert on_disk["n_parameters"] == 8 + 2 * len(kept) + 2 + 1
    assert on_disk["fit_seconds"] > 0
    assert on_disk["n_train"] == 150 and on_disk["n_test"] == 150
    check_part_metrics(on_disk)
    baselines = on_disk["baselines"]
    assert set(baselines) == {"arx", "fractional_arx"}
    assert baselines["arx"]["alpha"] == 0.0
    for b in baselines.values():
        assert b["n_rules"] == 1
        check_part_metrics(b, diverged_allowed=True)
    assert baselines["arx"]["n_parameters"] == 4
    assert baselines["fractional_arx"]["n_parameters"] == 5


def test_baselines_are_the_plain_arx_and_the_models_own_features(tmp_path):
    """With input features kept (the default compares them), the ARX baseline is still the
    least-squares ARX of the raw inputs (it is fitted with input_features="none", not the
    default "auto") and the one-rule fractional ARX has the model's basis."""
    from torchfuzzy.datasets import fractional_hammerstein

    u, y, _ = fractional_hammerstein(300, alpha=0.45, nonlinearity="quadratic", noise=0.01,
                                     seed=4)
    settings = {"na": 2, "nb": 2, "nk": 1, "alpha0": 0.45, "rules": 1, "max_iter": 2,
                "sim_max_iter": 1, "progress": False, "input_features": "poly"}
    result = run_experiment(u[:, None], y[:, None], tmp_path / "run", name="features",
                            settings=settings, plots=False)
    model = FractionalTSModel.load(tmp_path / "run" / "model.pt")
    assert model.features is not None and model.features.basis == "poly"
    arx, farx = result["baselines"]["arx"], result["baselines"]["fractional_arx"]
    assert arx["n_parameters"] == 2 + 2  # y- and u-lags of the raw input: no basis
    assert farx["n_parameters"] == model.consequent.theta.numel() + 1  # its θ and α


def test_a_one_rule_model_counts_the_parameters_of_its_fractional_arx(data, tmp_path):
    """One rule's centre and width do not shape the model (its membership is 1): the fuzzy row
    and the one-rule fractional ARX row, the same model, report the same count (14 against 7
    on a newcomer's one-input recording before)."""
    settings = {**SETTINGS, "rules": 1}
    result = run_experiment(*data, tmp_path / "one", name="one", settings=settings, plots=False)
    theta = result["baselines"]["arx"]["n_parameters"]  # na + nb, no α
    assert result["n_parameters"] == theta + 1
    assert result["n_parameters"] == result["baselines"]["fractional_arx"]["n_parameters"]


def test_metrics_agree_with_an_independent_computation(data, experiment_dir):
    out, result = experiment_dir
    model = FractionalTSModel.load(out / "model.pt")
    u, y = data
    k0, n_train = model.max_lag, result["n_train"]
    with torch.no_grad():
        y_hat = model(u, y)[0, :, 0]
    e_tr = y[k0:n_train] - y_hat[: n_train - k0]
    e_te = y[n_train:] - y_hat[n_train - k0:]
    for part, e, yy in (("train", e_tr, y[k0:n_train]), ("test", e_te, y[n_train:])):
        m = result[part]["prediction"]
        assert m["mse"] == pytest.approx(float(e.square().mean()), rel=1e-10)
        fit = 100 * (1 - float(e.norm() / (yy - yy.mean()).norm()))
        assert m["fit"] == pytest.approx(fit, rel=1e-10)
        assert m["error_range"] == pytest.approx([float(e.min()), float(e.max())], rel=1e-10)


def test_written_files_and_reloaded_model(data, experiment_dir):
    out, result = experiment_dir
    for name in FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "io.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "rules.md").read_text()
    assert "| R1 |" in md and "| R2 |" in md and "a_l1" in md
    csv = (out / "rules.csv").read_text().splitlines()
    assert csv[0] == "rule,a_l1,a_l2,b_l1,b_l2" and len(csv) == 3
    history = json.loads((out / "history.json").read_text())
    assert history["n_rules"] == 2 and history["records"]
    model = FractionalTSModel.load(out / "model.pt")
    assert float(model.alpha.detach()) == result["alpha"]
    assert model.n_rules == 2
    # The same fit, redone, predicts bit-identically to the reloaded one.
    u, y = data
    n_train = result["n_train"]
    settings = {k: v for k, v in SETTINGS.items()}
    refit, _ = identify(u[:n_train], y[:n_train], **settings)
    with torch.no_grad():
        assert torch.equal(model(u, y), refit(u, y))
        k0 = model.max_lag
        assert torch.equal(model.simulate(u[k0:], y[:k0], u[:k0]),
                           refit.simulate(u[k0:], y[:k0], u[:k0]))
    metrics, _ = evaluate(model, u, y, n_train)
    for part in ("train", "test"):
        for mode in ("prediction", "simulation"):
            assert metrics[part][mode]["mse"] == result[part][mode]["mse"]


def test_tensorboard_records(experiment_dir):
    out, result = experiment_dir
    tags = read_tags(out / "tensorboard")
    assert {"memberships", "consequents/theta", "widths"} <= set(tags["histograms"])
    assert {f"figures/{n}" for n in ("io", "prediction", "simulation", "alpha")} <= set(
        tags["images"])
    assert "rules" in tags["text"]
    assert tags["hparams"], "no hparams record"
    scalars = read_scalars(out / "tensorboard")
    history = json.loads((out / "history.json").read_text())
    assert len(scalars["alpha"]) == len(history["records"])
    n_pred = sum(r["stage"] == "prediction" for r in history["records"])
    assert len(scalars["J/prediction"]) == n_pred
    assert scalars["hparam/alpha"][0][1] == pytest.approx(result["alpha"], rel=1e-6)
    se = result["alpha_uncertainty"]["se"]
    assert scalars["hparam/alpha_se"][0][1] == pytest.approx(se, rel=1e-6)


def test_evaluate_signals_and_alignment(data):
    u, y = data
    model, _ = identify(u[:150], y[:150], **SETTINGS)
    metrics, signals = evaluate(model, u, y, 150)
    k0 = model.max_lag
    pred, sim = signals["prediction"], signals["simulation"]
    assert pred.shape == sim.shape == (1, 300, 1)
    assert bool(pred[:, :k0].isnan().all()) and bool(pred[:, k0:].isfinite().all())
    assert bool(sim[:, :k0].isnan().all()) and bool(sim[:, k0:].isfinite().all())
    with torch.no_grad():
        # The test free run is warmed up with the whole measured training part.
        expected = model.simulate(u[150:], y[:150], u[:150])
    assert torch.equal(sim[:, 150:], expected)
    check_part_metrics(metrics)
    assert all(metrics[p]["simulation"]["diverged"] is False for p in ("train", "test"))


def unstable_model(u: torch.Tensor, y: torch.Tensor) -> FractionalTSModel:
    """One rule, y(k) = 1.5 Δ^α y(k-1) + u(k-1) at α = 0.1: explodes in free run."""
    model = FractionalTSModel(1, na=1, nb=1, alpha=0.1).double()
    model.fit_standardization(u, y)
    model.set_rules(torch.zeros(1, 2, dtype=torch.float64), 1.0,
                    theta=torch.tensor([[1.5, 1.0]], dtype=torch.float64))
    return model


def test_diverging_free_run_is_reported_not_raised(data):
    u, y = data
    model = unstable_model(u, y)
    metrics, signals = evaluate(model, u, y, 150)
    for part in ("train", "test"):
        m = metrics[part]["simulation"]
        assert m["diverged"] is True
        assert isinstance(m["diverged_at_step"], int) and m["diverged_at_step"] >= 0
        assert m["mse"] is None and m["fit"] is None and m["error_range"] is None
        assert math.isfinite(metrics[part]["prediction"]["mse"])
    assert bool(signals["simulation"].isnan().all())


def test_run_experiment_survives_a_diverging_model(data, tmp_path, monkeypatch):
    u, y = data

    def fake_identify(u_tr, y_tr, **kwargs):
        return unstable_model(u_tr, y_tr), FitHistory(
            records=[{"stage": "prediction", "iteration": 0, "cost": 1.0, "holdout": 1.0,
                      "alpha": 0.1}], n_rules=1)

    monkeypatch.setattr(experiment, "identify", fake_identify)
    result = run_experiment(u, y, tmp_path, name="unstable", settings={"na": 1, "nb": 1},
                            baselines=False)
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    for part in ("train", "test"):
        assert on_disk[part]["simulation"]["diverged"] is True
        assert on_disk[part]["simulation"]["fit"] is None
    assert "baselines" not in on_disk
    summary = format_summary(result)
    assert "diverged" in summary
    assert (tmp_path / "simulation.png").is_file()


def test_format_summary_lists_the_model_and_baselines(experiment_dir):
    _, result = experiment_dir
    text = format_summary(result)
    lines = text.splitlines()
    assert lines[0].startswith("model") and len(lines) == 5
    assert lines[2].startswith("fuzzy model") and f"{result['alpha']:.4f}" in lines[2]
    assert lines[3].startswith("arx") and lines[4].startswith("fractional arx")
    assert f"{result['test']['simulation']['fit']:.2f}" in lines[2]


def test_run_experiment_rejects_bad_arguments(data, tmp_path):
    u, y = data
    with pytest.raises(ValueError, match="train_fraction"):
        run_experiment(u, y, tmp_path, name="x", train_fraction=1.0, settings=SETTINGS)
    with pytest.raises(ValueError, match="same batch size and length"):
        run_experiment(u, y[:-1], tmp_path, name="x", settings=SETTINGS)
    assert not (tmp_path / "metrics.json").exists()


# -- what the files say: strict JSON, one run id ------------------------------------------------
def test_written_files_are_strict_json_and_carry_the_run_id(experiment_dir):
    out, result = experiment_dir
    metrics = strict_json.load(out / "metrics.json")
    history = strict_json.load(out / "history.json")
    assert metrics["run_id"] == history["run_id"] == result["run_id"]
    assert set(metrics["files"]) == set(FILES) - {"metrics.json"}
    for name, digest in metrics["files"].items():
        assert hashlib.sha256((out / name).read_bytes()).hexdigest() == digest, name
    for name in ("io.png", "alpha.png"):
        with PIL.Image.open(out / name) as png:
            assert png.text["Comment"] == f"torchfuzzy run {result['run_id']}"


def test_finite_json_writes_null_and_a_reason():
    nan, inf = float("nan"), float("inf")
    doc = {"a": nan, "b": [1.0, inf], "c": {"d": -inf, "e": 2.0}, "f": (1, 2), "g": None}
    assert finite_json(doc) == {
        "a": None, "a_reason": "not a finite number (nan)",
        "b": [1.0, None], "b_reason": "holds numbers that are not finite",
        "c": {"d": None, "d_reason": "not a finite number (-inf)", "e": 2.0},
        "f": [1, 2], "g": None,
    }
    # A reason the producer gave is kept.
    assert finite_json({"fit": nan, "fit_reason": "constant output"})["fit_reason"] == (
        "constant output")


def _metric_blocks(obj):
    if isinstance(obj, dict):
        if {"mse", "rmse", "fit", "error_range"} <= set(obj):
            yield obj
        for value in obj.values():
            yield from _metric_blocks(value)


@pytest.mark.filterwarnings("ignore:the prediction-stage model diverges:RuntimeWarning")
def test_tiny_numbers_are_refused_before_anything_is_written(data, tmp_path):
    """Data ×1e-310 (subnormal): the squares underflow, so identify says so and what to do, and
    no half run folder is left (issue 16; the metrics themselves stay finite or null with a
    reason on such values: test_metrics)."""
    u, y = data
    out = tmp_path / "tiny"
    with pytest.raises(ValueError, match=r"underflow float64; rescale it"):
        run_experiment(u * 1e-310, y * 1e-310, out, name="tiny", settings=SETTINGS, plots=False)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_figures_name_the_columns_and_state_the_kept_alpha(data, tmp_path, monkeypatch):
    import torchfuzzy.plots as plots

    saved = {}
    monkeypatch.setattr(plots, "save_figure", lambda fig, path, **kw: saved.update({
        path.stem: fig}))
    u, y = data
    result = run_experiment(u, y, tmp_path / "named", name="named", settings=SETTINGS,
                            baselines=False, input_names=["torque"], output_name="accel")
    assert [ax.get_ylabel() for ax in saved["io"].axes] == ["torque", "accel"]
    for name in ("prediction", "simulation"):
        ax_fit, ax_err = saved[name].axes
        assert ax_fit.get_ylabel() == "accel"
        # The first max_lag samples are the measured past, not non-finite estimates.
        assert "non-finite" not in ax_err.get_title(loc="left"), name
    title = saved["alpha"].axes[0].get_title()
    assert title.startswith(f"kept α = {result['alpha']:.6g} at iteration"), title
    assert len(saved["alpha"].axes[1].get_lines()) == 2  # training and held-out J


def test_figures_use_the_recorded_time_axis(data, tmp_path, monkeypatch):
    import torchfuzzy.plots as plots

    saved = {}
    monkeypatch.setattr(plots, "save_figure", lambda fig, path, **kw: saved.update({
        path.stem: fig}))
    time = {"name": "time [s]", "start": 5.0, "end": 0.0, "sampling_time": 0.25}
    run_experiment(*data, tmp_path / "t", name="t", settings=SETTINGS, baselines=False,
                   extra={"data": {"time": time}})
    for name in ("io", "prediction", "simulation"):
        ax = saved[name].axes[-1]
        assert ax.get_xlabel() == "time [s]", name
        assert list(ax.get_lines()[0].get_xdata()[:2]) == [5.0, 5.25], name


def test_baselines_show_progress_where_the_fit_does(data, tmp_path, capsys):
    # The one-rule fractional ARX takes about as long as the fuzzy fit; on a terminal (here:
    # progress=True) it is announced and gets its own bar instead of a silent pause.
    run_experiment(*data, tmp_path, name="x", settings={**SETTINGS, "progress": True},
                   plots=False)
    err = capsys.readouterr().err
    assert "baselines: integer-order ARX, one-rule fractional ARX" in err
    assert err.count("identify") >= 2  # the fuzzy fit's bar, then the baseline's
    run_experiment(*data, tmp_path, name="x", settings=SETTINGS, plots=False)
    assert capsys.readouterr().err == ""
