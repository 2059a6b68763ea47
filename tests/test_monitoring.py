"""Monitoring: TensorBoard records read back, NullLogger writes nothing, TensorBoard is lazy."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from torchfuzzy.monitoring import (
    Logger,
    NullLogger,
    TensorBoardLogger,
    make_logger,
    read_scalars,
    read_tags,
)
from torchfuzzy.plots import plot_fit


def _accumulator(log_dir):
    from tensorboard.backend.event_processing import event_accumulator as ea

    acc = ea.EventAccumulator(str(log_dir), size_guidance={ea.TENSORS: 0, ea.SCALARS: 0})
    acc.Reload()
    return acc


def test_loggers_satisfy_the_protocol(tmp_path) -> None:
    assert isinstance(NullLogger(), Logger)
    assert isinstance(TensorBoardLogger(tmp_path / "run"), Logger)
    assert isinstance(make_logger(None), NullLogger)
    assert isinstance(make_logger(tmp_path / "run", flush_secs=1), TensorBoardLogger)
    assert not (tmp_path / "run").exists()  # constructing writes nothing


def test_tensorboard_round_trip(tmp_path) -> None:
    run = tmp_path / "academic"
    y = torch.linspace(-1.0, 1.0, 60)
    with TensorBoardLogger(run, flush_secs=1) as log:
        for step in range(4):
            alpha = torch.tensor(0.5 + 0.05 * step)
            log.scalars(step, {"J/train": 1.0 / (step + 1), "alpha": alpha,
                               "lambda": np.float64(10.0**-step)})
        log.scalars(10, {"J/test": 0.25})
        log.histogram("theta", torch.randn(40, requires_grad=True), 3)
        log.figure("fit/test", plot_fit(y, y + 0.01 * torch.randn(60)), 3)
        log.text("notes", "α converged to **0.65**", 0)
        log.hparams(
            {"n_rules": 6, "alpha0": 0.5, "focus": "simulation", "lags": (3, 3), "ridge": None,
             "fit_centres": True, "max_iter": np.int64(20), "alpha_init": torch.tensor(0.4)},
            {"hparam/J_test": torch.tensor(0.0137), "hparam/fit_test": 91.5},
        )

    files = [p.name for p in run.iterdir()]
    assert len(files) == 1 and files[0].startswith("events.out.tfevents")  # one run, no sub-run

    scalars = read_scalars(run)
    assert set(scalars) == {"J/train", "alpha", "lambda", "J/test", "hparam/J_test",
                            "hparam/fit_test"}
    assert [s for s, _ in scalars["J/train"]] == [0, 1, 2, 3]
    np.testing.assert_allclose([v for _, v in scalars["J/train"]], [1, 1 / 2, 1 / 3, 1 / 4],
                               rtol=1e-6)  # TensorBoard stores float32
    np.testing.assert_allclose([v for _, v in scalars["alpha"]], [0.5, 0.55, 0.6, 0.65],
                               rtol=1e-6)
    np.testing.assert_allclose([v for _, v in scalars["lambda"]], [1, 0.1, 0.01, 0.001],
                               rtol=1e-6)
    assert scalars["J/test"] == [(10, 0.25)]
    assert scalars["hparam/J_test"][0][0] == 0
    assert scalars["hparam/J_test"][0][1] == pytest.approx(0.0137, rel=1e-6)

    tags = read_tags(run)
    assert tags["histograms"] == ["theta"]
    assert tags["images"] == ["fit/test"]
    assert tags["text"] == ["notes"]
    assert tags["scalars"] == sorted(scalars)
    assert "_hparams_/session_start_info" in tags["hparams"]

    acc = _accumulator(run)
    hist = acc.Histograms("theta")
    assert [h.step for h in hist] == [3] and hist[0].histogram_value.num == 40
    image = acc.Images("fit/test")[0]
    assert image.step == 3 and image.width > 100 and image.height > 100
    assert image.encoded_image_string[:8] == b"\x89PNG\r\n\x1a\n"
    (text,) = acc.Tensors("notes/text_summary")
    assert text.step == 0 and text.tensor_proto.string_val[0].decode() == "α converged to **0.65**"

    from tensorboard.plugins.hparams import plugin_data_pb2

    content = acc.SummaryMetadata("_hparams_/session_start_info").plugin_data.content
    start = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info
    hp = start.hparams
    assert hp["n_rules"].number_value == 6
    assert hp["focus"].string_value == "simulation"
    assert hp["lags"].string_value == "(3, 3)"
    assert hp["ridge"].string_value == "None"
    assert hp["fit_centres"].string_value == "True"
    assert hp["max_iter"].number_value == 20
    assert hp["alpha_init"].number_value == pytest.approx(0.4)


def test_null_logger_writes_nothing(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with NullLogger() as log:
        log.scalars(0, {"J/train": 1.0})
        log.histogram("theta", torch.randn(5), 0)
        log.figure("fit", plot_fit(torch.randn(10), torch.randn(10)), 0)
        log.text("notes", "nothing", 0)
        log.hparams({"n_rules": 6}, {"hparam/J": 0.1})
        log.flush()
    assert list(tmp_path.iterdir()) == []


def test_closed_logger_refuses_records_and_close_is_idempotent(tmp_path) -> None:
    log = TensorBoardLogger(tmp_path / "run")
    log.flush()  # before any record: nothing to flush, nothing created
    assert not (tmp_path / "run").exists()
    log.scalars(0, {"J/train": 1.0})
    log.close()
    log.close()
    with pytest.raises(RuntimeError, match="closed"):
        log.scalars(1, {"J/train": 0.5})
    assert read_scalars(tmp_path / "run") == {"J/train": [(0, 1.0)]}


def test_bad_records_raise_clear_errors(tmp_path) -> None:
    with TensorBoardLogger(tmp_path / "run") as log:
        with pytest.raises(TypeError, match="step must be an int"):
            log.scalars(1.5, {"J": 1.0})  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="step must be >= 0"):
            log.scalars(-1, {"J": 1.0})
        with pytest.raises(TypeError, match="real number"):
            log.scalars(0, {"J": "low"})  # type: ignore[dict-item]
        with pytest.raises(ValueError, match="must be a scalar"):
            log.scalars(0, {"J": torch.ones(3)})
        with pytest.raises(ValueError, match="no finite values"):
            log.histogram("theta", torch.tensor([float("nan")]), 0)
        with pytest.raises(TypeError, match="Figure"):
            log.figure("fit", "not a figure", 0)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="non-empty string"):
            log.text("", "x", 0)
    with pytest.raises(ValueError, match="flush_secs"):
        TensorBoardLogger(tmp_path / "other", flush_secs=0)


def test_readers_explain_a_missing_run(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_scalars(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match="no TensorBoard event file"):
        read_tags(tmp_path)


def test_importing_monitoring_does_not_import_tensorboard(tmp_path) -> None:
    code = (
        "import sys, torchfuzzy.monitoring as m\n"
        "before = 'tensorboard' in sys.modules\n"
        "m.NullLogger().scalars(0, {'J': 1.0})\n"
        "m.TensorBoardLogger('unused-dir')\n"
        "print(before, 'tensorboard' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=tmp_path)
    assert out.stdout.split() == ["False", "False"]
    assert list(tmp_path.iterdir()) == []
