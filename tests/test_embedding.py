"""The model as a frozen component of larger torch code: gradients with respect to the input."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from types import ModuleType

import torch

from torchfuzzy import FractionalTSModel, academic_example

from . import strict_json

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "mpc_example.py"


def load_script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("mpc_example", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def frozen_model(device: torch.device) -> FractionalTSModel:
    """A fitted (LS consequents, fixed centres) academic model, frozen."""
    u, y, _ = academic_example(200, seed=2)
    u, y = u[None, :, None].to(device), y[None, :, None].to(device)
    model = FractionalTSModel(na=2, nb=2, alpha=0.6).to(device)
    model.fit_standardization(u, y)
    centers = torch.tensor([[-1.0, 0.0, 0.5, -0.5], [1.0, 0.5, -0.5, 0.0],
                            [0.0, -1.0, 0.0, 1.0]], dtype=torch.float64)
    model.set_rules(centers.to(device), widths=1.5).fit_consequents(u, y)
    return model.requires_grad_(False)


def test_mpc_example_quick(tmp_path: Path) -> None:
    result = load_script().main(["--quick", "--out", str(tmp_path), "--device", "cpu"])
    assert math.isfinite(result["max_abs_grad_first"]) and result["max_abs_grad_first"] > 0
    assert result["rmse_after"] < result["rmse_before"]
    assert result["cost_last"] < result["cost_first"]
    assert (tmp_path / "tracking.png").stat().st_size > 0
    assert strict_json.load(tmp_path / "result.json")["iters"] == result["iters"]


def test_gradient_with_respect_to_u(device: torch.device) -> None:
    model = frozen_model(device)
    u = torch.randn(2, 30, 1, dtype=torch.float64, device=device, requires_grad=True)
    model.simulate(u).square().sum().backward()
    assert u.grad is not None and torch.isfinite(u.grad).all() and u.grad.abs().max() > 0
    assert all(p.grad is None for p in model.parameters()), "a frozen model got gradients"
    # Causality: ŷ(k) does not depend on u(k) or later (nk = 1; the FFT leaves rounding noise),
    # and the long memory reaches back to the first sample.
    v = torch.randn(1, 25, 1, dtype=torch.float64, device=device, requires_grad=True)
    (g,) = torch.autograd.grad(model.simulate(v)[0, -2, 0], v)
    assert g[0, -2:].abs().max() < 1e-12 * g.abs().max() and g[0, 0].abs() > 1e-6


def test_gradcheck_with_respect_to_u(device: torch.device) -> None:
    model = frozen_model(device)
    u = torch.randn(1, 12, 1, dtype=torch.float64, device=device, requires_grad=True)
    y_w = torch.randn(1, 4, 1, dtype=torch.float64, device=device)
    u_w = torch.randn(1, 4, 1, dtype=torch.float64, device=device)
    assert torch.autograd.gradcheck(lambda x: model.simulate(x, y_w, u_w), (u,))


def test_tracking_error_decreases(device: torch.device) -> None:
    mpc = load_script()
    model = frozen_model(device)
    r = mpc.reference(40, device=str(device))
    before = mpc.tracking_rmse(model, torch.zeros_like(r), r)
    u, costs, grad0 = mpc.design_input(model, r, iters=40)
    assert math.isfinite(grad0) and u.device == r.device
    assert costs[-1] < costs[0]
    assert mpc.tracking_rmse(model, u, r) < 0.9 * before
