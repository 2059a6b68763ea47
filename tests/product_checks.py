"""Checks shared by the output- and input-products tests: a random rule base with the products,
its persistence and export, and the recursion's gradients against autograd's loop."""

from __future__ import annotations

import torch

from torchfuzzy import FractionalTSModel
from torchfuzzy import simulate as sim
from torchfuzzy.export import FreeRunSimulator, OneStepPredictor

F64 = torch.float64


def random_rule_base(
    seed: int, n_inputs: int = 1, nb: int | tuple[int, ...] = 2, **products: bool
) -> tuple[FractionalTSModel, torch.Tensor, torch.Tensor]:
    """Three rules on random data with the given products, θ drawn at random:
    ``(model, u, y)``."""
    g = torch.Generator().manual_seed(seed)
    model = FractionalTSModel(n_inputs, 2, nb, alpha=0.7, bias=True, **products)
    u = torch.randn(2, 120, n_inputs, generator=g, dtype=F64)
    y = 0.3 * torch.randn(2, 120, 1, generator=g, dtype=F64)
    model.fit_standardization(u, y)
    model.set_rules(
        torch.randn(3, model.n_antecedents, generator=g, dtype=F64),
        torch.rand(3, generator=g, dtype=F64) + 1.0,
    )
    with torch.no_grad():
        model.consequent.theta.normal_(0.0, 0.15, generator=g)
    return model, u, y


def assert_saved_loaded_and_exported_alike(model, u, y, path) -> FractionalTSModel:
    """Saved and loaded, the model simulates and predicts bit for bit as before; the exported
    one-step predictor and free-run simulator agree with it. Returns the loaded model."""
    model.save(path)
    loaded = FractionalTSModel.load(path)
    assert loaded.n_regressors == model.n_regressors
    with torch.no_grad():
        torch.testing.assert_close(loaded.simulate(u), model.simulate(u), rtol=0, atol=0)
        torch.testing.assert_close(loaded(u, y), model(u, y), rtol=0, atol=0)
        torch.testing.assert_close(OneStepPredictor(model)(u, y), model(u, y))
        warm = model.max_lag + 4
        torch.testing.assert_close(
            FreeRunSimulator(model)(u[:, warm:], y[:, :warm], u[:, :warm]),
            model.simulate(u[:, warm:], y_init=y[:, :warm], u_init=u[:, :warm]),
        )
    return loaded


def assert_kernel_gradients_are_the_loops(model, u, monkeypatch) -> None:
    """model.simulate's gradients (α, widths, θ, u) from the recursion's adjoint are those of
    autograd's record of the step-by-step loop."""
    u = u.clone().requires_grad_()

    def grads():
        model.zero_grad(set_to_none=True)
        u.grad = None
        model.simulate(u).square().sum().backward()
        return [model.gl.raw_alpha.grad, model.scheduler.raw_widths.grad,
                model.consequent.theta.grad, u.grad]

    kernel = grads()
    monkeypatch.setattr(sim, "_RECURSION", False)
    for got, want in zip(kernel, grads()):
        torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)
