"""torch.export of the one-step predictor and of the free run: same numbers, saved and reloaded."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from torchfuzzy import FractionalTSModel, NotFittedError, academic_example
from torchfuzzy.export import (
    FreeRunSimulator,
    OneStepPredictor,
    export_predictor,
    export_simulator,
    min_dynamic_length,
)

CONFIGS = {
    "siso": {"n_inputs": 1, "na": 2, "nb": 2},
    "miso_bias_memory": {"n_inputs": 2, "na": 1, "nb": (2, 1), "nk": (1, 0), "bias": True,
                         "per_dimension_width": True, "h": 0.5, "memory": 40},
    # input features ride along in the model's buffers (issue 11)
    "poly_features": {"n_inputs": 1, "na": 2, "nb": 2, "input_features": "poly"},
    "partition_miso": {"n_inputs": 2, "na": 1, "nb": (2, 1), "nk": (1, 0),
                       "input_features": "partition", "feature_sets": 3},
    # the output products' columns and the traceable loop's window of their products
    "output_products": {"n_inputs": 1, "na": 3, "nb": 2, "bias": True, "output_products": True},
    # an order for the output and one per input, an input's features at its own
    "separate_orders": {"n_inputs": 2, "na": 2, "nb": (2, 1), "nk": (1, 0),
                        "separate_orders": True, "alpha": (0.5, 0.8, 0.3),
                        "input_features": "poly", "feature_degree": 2},
}


# Orders, delays and input counts (issue 13: na = nb = 3 failed); each value of na ∈ {0, 1, 3, 5},
# nb ∈ {1, 3, 5}, nk ∈ {0, 1, 2} and 1 or 2 inputs at least once, max_lag from 0 to 6, set by
# the output lags or by an input.
ORDERS = [
    {"n_inputs": 1, "na": 3, "nb": 3, "nk": 1},
    {"n_inputs": 1, "na": 0, "nb": 1, "nk": 0},
    {"n_inputs": 1, "na": 1, "nb": 1, "nk": 1},
    {"n_inputs": 1, "na": 5, "nb": 5, "nk": 2},
    {"n_inputs": 1, "na": 0, "nb": 3, "nk": 2},
    {"n_inputs": 2, "na": 3, "nb": (1, 5), "nk": (0, 2)},
    {"n_inputs": 2, "na": 5, "nb": 3, "nk": 1},
]


def _orders_id(settings: dict) -> str:
    return "-".join(f"{k}{v}".replace(" ", "") for k, v in settings.items())


def make_model(config: str | dict, device: torch.device, n_rules: int = 3) -> tuple:
    """A fitted model without the optimiser: k-means-free centres, LS consequents."""
    settings = CONFIGS[config] if isinstance(config, str) else config
    u, y, _ = academic_example(200, seed=2)
    u = torch.stack([u, u * u], -1) if settings["n_inputs"] == 2 else u[:, None]
    u, y = u[None].to(device), y[None, :, None].to(device)
    model = FractionalTSModel(**{"alpha": 0.6, **settings}).to(device)
    model.fit_standardization(u, y)
    gen = torch.Generator().manual_seed(0)
    centers = torch.randn(n_rules, model.n_antecedents, generator=gen, dtype=torch.float64)
    model.set_rules(centers.to(device), widths=1.5)
    model.fit_consequents(u, y)
    return model.requires_grad_(False), u, y


@pytest.mark.parametrize("config", list(CONFIGS))
def test_static_predictor_is_bit_identical_and_reloads(
    config: str, device: torch.device, tmp_path: Path
) -> None:
    model, u, y = make_model(config, device)
    program = export_predictor(model, u, y, dynamic=False)
    expected = model(u, y)
    assert torch.equal(program.module()(u, y), expected)
    path = tmp_path / "predictor.pt2"
    torch.export.save(program, path)
    assert torch.equal(torch.export.load(path).module()(u, y), expected)


@pytest.mark.parametrize("config", list(CONFIGS))
def test_dynamic_predictor_any_batch_and_length(
    config: str, device: torch.device, tmp_path: Path
) -> None:
    model, u, y = make_model(config, device)
    program = export_predictor(model, u[:, :100], y[:, :100])
    path = tmp_path / "predictor.pt2"
    torch.export.save(program, path)
    loaded = torch.export.load(path).module()
    gen = torch.Generator().manual_seed(1)
    for batch, length in ((1, 200), (3, 57), (2, 313)):
        uu = torch.randn(batch, length, model.n_inputs, generator=gen, dtype=torch.float64)
        yy = torch.randn(batch, length, 1, generator=gen, dtype=torch.float64)
        uu, yy = uu.to(device), yy.to(device)
        expected = model(uu, yy)
        got = loaded(uu, yy)
        assert got.shape == expected.shape == (batch, length - model.max_lag, 1)
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-12)
    # The unchecked wrapper is the same function (before export).
    torch.testing.assert_close(OneStepPredictor(model)(u, y), model(u, y), rtol=0, atol=1e-12)


@pytest.mark.parametrize("config", list(CONFIGS))
def test_simulator_is_bit_identical_and_reloads(
    config: str, device: torch.device, tmp_path: Path
) -> None:
    model, u, y = make_model(config, device)
    w, horizon = 6, 40
    args = (u[:, w:w + horizon], y[:, :w], u[:, :w])
    expected = model.simulate(*args)
    assert torch.equal(FreeRunSimulator(model)(*args), expected)
    program = export_simulator(model, *args)
    exported = program.module()(*args)
    # The program holds the traceable loop, eager runs the recursion kernel: the same sums in
    # another order.
    torch.testing.assert_close(exported, expected, rtol=0, atol=1e-12)
    path = tmp_path / "simulator.pt2"
    torch.export.save(program, path)
    assert torch.equal(torch.export.load(path).module()(*args), exported)


@pytest.mark.parametrize("settings", ORDERS, ids=_orders_id)
def test_export_orders_grid(settings: dict, device: torch.device) -> None:
    """Every order exports: the dynamic predictor at its shortest and a long length, batch 1 and
    3, and the free run (short horizon: it is unrolled), against the eager model."""
    model, u, y = make_model(settings, device)
    shortest = min_dynamic_length(model)
    predictor = export_predictor(model, u[:, :50], y[:, :50]).module()
    gen = torch.Generator().manual_seed(3)
    for batch, length in ((1, shortest), (3, 131)):
        uu = torch.randn(batch, length, model.n_inputs, generator=gen, dtype=torch.float64)
        yy = torch.randn(batch, length, 1, generator=gen, dtype=torch.float64)
        uu, yy = uu.to(device), yy.to(device)
        got, expected = predictor(uu, yy), model(uu, yy)
        assert got.shape == expected.shape == (batch, length - model.max_lag, 1)
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match=f"at least {shortest} samples"):
        export_predictor(model, u[:, : shortest - 1], y[:, : shortest - 1])
    w = max(model.max_lag, 1)
    args = (u[:, w : w + 5], y[:, :w], u[:, :w])
    simulator = export_simulator(model, *args).module()
    torch.testing.assert_close(simulator(*args), model.simulate(*args), rtol=0, atol=1e-12)


def test_export_rejects_bad_input(device: torch.device) -> None:
    model, u, y = make_model("siso", device)
    with pytest.raises(NotFittedError, match="no rules"):
        export_predictor(FractionalTSModel(), u, y)
    with pytest.raises(ValueError, match="at least"):
        export_predictor(model, u[:, :3], y[:, :3])
    with pytest.raises(ValueError, match="input channel"):
        export_predictor(model, torch.cat([u, u], -1), y)
    with pytest.raises(ValueError, match="example_u must have shape"):
        export_simulator(model, u[:, :10, :0], y[:, :5], u[:, :5])
