"""Separate (non-commensurate) orders: Δ^{α_y} y and Δ^{α_j} u_j in one model.

Oracles: a plain-Python recursion with its own GL sums, one order for y and one per input (the
fractional ARX every rule of ``arx_model`` holds); the commensurate model itself, which
``split_orders`` must leave unchanged; finite differences for the windowed free run's
derivatives in the orders.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchfuzzy import FractionalTSModel, fractional_regressor, gl_difference
from torchfuzzy.identification import alpha_profile
from torchfuzzy.identification.simulation import window_free_run
from torchfuzzy.simulate import free_run

from .arx import F64, arx_model, signals


def _gl_w(alpha: float, n: int) -> list[float]:
    w = [1.0]
    for i in range(1, n):
        w.append(w[-1] * (i - 1 - alpha) / i)
    return w


def _reference(a, b, orders, u, y_init, nk):
    """Free run of y(k) = -Σ a_i Δ^{α_y} y(k-i) + Σ_j Σ_l b_jl Δ^{α_j} u_j(k-nk-l), orders
    ``(α_y, α_1, …)``; u ``(N, m)`` includes the warm-up, y_init ``(T0,)``."""
    N, m = u.shape
    wy = _gl_w(orders[0], N)
    du = np.array([[sum(w * u[k - i, j] for i, w in enumerate(_gl_w(orders[j + 1], k + 1)))
                    for j in range(m)] for k in range(N)])
    y = list(y_init)
    dy = [sum(wy[i] * y[k - i] for i in range(k + 1)) for k in range(len(y))]
    for k in range(len(y_init), N):
        v = -sum(ai * dy[k - i] for i, ai in enumerate(a, start=1))
        v += sum(bj * du[k - nk - lag, j] for j in range(m) for lag, bj in enumerate(b[j]))
        y.append(v)
        dy.append(sum(wy[i] * y[k - i] for i in range(k + 1)))
    return np.array(y[len(y_init):])


def _separate(model: FractionalTSModel, orders) -> FractionalTSModel:
    model.split_orders()
    model.alpha = torch.tensor(orders, dtype=F64)
    return model


def test_split_orders_is_the_same_model_and_join_returns_to_it():
    model = arx_model(3, [0.4, -0.2], [[1.0, 0.3], [0.5]], n_inputs=2, alpha=0.55)
    u, y = signals(2, 120, 2)
    one_step, free = model(u, y), model.simulate(u[:, 40:], y_init=y[:, :40], u_init=u[:, :40])
    model.split_orders()
    assert model.separate_orders and model.alpha.shape == (3,)
    torch.testing.assert_close(model.alpha, torch.full((3,), 0.55, dtype=F64))
    torch.testing.assert_close(model(u, y), one_step, rtol=0, atol=0)
    torch.testing.assert_close(
        model.simulate(u[:, 40:], y_init=y[:, :40], u_init=u[:, :40]), free, rtol=0, atol=0
    )
    with pytest.raises(ValueError, match="separate already"):
        model.split_orders()
    model.join_orders()
    assert not model.separate_orders and model.alpha.shape == ()
    torch.testing.assert_close(model(u, y), one_step, rtol=0, atol=0)
    with pytest.raises(ValueError, match="commensurate already"):
        model.join_orders()


@pytest.mark.parametrize("n_rules", [1, 3])
def test_free_run_and_one_step_match_the_plain_recursion(n_rules):
    orders = (0.3, 0.8, 1.2)
    a, b, nk = [0.5, -0.1], [[0.8, 0.2], [-0.4]], 1
    model = _separate(arx_model(n_rules, a, b, n_inputs=2, nk=nk), orders)
    u, y = signals(1, 70, 2, seed=3)
    got = model.simulate(u[:, 20:], y_init=y[:, :20], u_init=u[:, :20])[0, :, 0]
    want = _reference(a, b, orders, u[0].numpy(), y[0, :20, 0].numpy(), nk)
    np.testing.assert_allclose(got.detach().numpy(), want, rtol=1e-10, atol=1e-10)
    # one step: φ from the measured y, Δ^{α_y} of it and Δ^{α_j} of each input
    dy = gl_difference(y[0, :, 0], orders[0])
    du = [gl_difference(u[0, :, j], orders[j + 1]) for j in range(2)]
    k = torch.arange(model.max_lag, 70)
    want_one = -(a[0] * dy[k - 1] + a[1] * dy[k - 2]) + b[0][0] * du[0][k - 1] \
        + b[0][1] * du[0][k - 2] + b[1][0] * du[1][k - 1]
    torch.testing.assert_close(model(u, y)[0, :, 0], want_one, rtol=1e-10, atol=1e-10)


def test_features_share_their_input_order():
    model = FractionalTSModel(2, na=1, nb=2, nk=1, n_rules=1, separate_orders=True,
                              input_features="poly", feature_degree=2)
    assert model.gl.groups == (0, 1, 1, 2, 2) and model.alpha.shape == (3,)


def test_gradients_of_the_orders():
    """The free run's derivative in each order, reverse and forward mode, against central
    differences; the windowed free run (one derivative per channel, ``_of_alpha``) gives the
    same runs and the same derivatives."""
    model = _separate(arx_model(2, [0.3], [[0.7], [0.4, 0.1]], n_inputs=2), (0.4, 0.7, 0.9))
    model.fit_standardization(*signals(1, 200, 2, seed=1))
    u, y = signals(1, 90, 2, seed=5)
    windows, width = [(0, 30), (0, 55)], 20
    # the windows are the free runs from their starts
    for i, (_, t) in enumerate(windows):
        direct = free_run(model, u[:, t:t + width], y_init=y[:, :t], u_init=u[:, :t])
        torch.testing.assert_close(window_free_run(model, u, y, windows, width)[i], direct[0])

    def f(raw):
        return _windowed(model, raw, u, y, windows, width)

    raw0 = model.gl.raw_alpha.detach().clone()
    jac_rev = torch.autograd.functional.jacobian(f, raw0)
    jac_fwd = torch.func.jacfwd(f)(raw0)
    eps = 1e-6
    fd = torch.stack([(f(raw0 + eps * e) - f(raw0 - eps * e)) / (2 * eps)
                      for e in torch.eye(3, dtype=F64)], dim=-1)
    torch.testing.assert_close(jac_rev, fd, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(jac_fwd, fd, rtol=1e-5, atol=1e-7)
    assert bool((fd.abs().amax(dim=(0, 1, 2)) > 0).all())  # every order moves the runs


def _windowed(model, raw, u, y, windows, width):
    return torch.func.functional_call(
        _Windows(model, u, y, windows, width), {"model.gl.raw_alpha": raw}, ()
    )


class _Windows(torch.nn.Module):
    def __init__(self, model, u, y, windows, width):
        super().__init__()
        self.model, self.args = model, (u, y, windows, width)

    def forward(self):
        return window_free_run(self.model, *self.args)


def test_saved_and_rebuilt_with_their_orders(tmp_path):
    model = _separate(arx_model(2, [0.2], [[0.6]]), (0.35, 0.75))
    path = tmp_path / "m.pt"
    model.save(path)
    loaded = FractionalTSModel.load(path)
    assert loaded.separate_orders and loaded.settings()["separate_orders"]
    torch.testing.assert_close(loaded.alpha, model.alpha, rtol=0, atol=0)
    u, y = signals(1, 60, 1)
    torch.testing.assert_close(loaded(u, y), model(u, y), rtol=0, atol=0)
    table = model.rules().to_markdown()
    assert table.startswith("Fractional orders: α_y = 0.35, α_u = (0.75)")


def test_the_alpha_profile_moves_the_output_order():
    """With separate orders alpha_profile's grid is α_y, the inputs' orders held: each point's
    one-step cost on the fitted rows is the least-squares residual of φ at (a, α_u), built by
    fractional_regressor."""
    model = _separate(arx_model(1, [0.3], [[0.7]]), (0.4, 0.8))
    u, y = signals(1, 200, 1, seed=2)
    got = alpha_profile(model, u, y, [0.2, 0.6])
    n_fit = round((200 - model.max_lag) * 0.75)
    for a, row in zip((0.2, 0.6), got):
        phi, target = fractional_regressor(u, y, (a, 0.8), 1, 1, 1)
        theta = torch.linalg.lstsq(phi[0, :n_fit], target[0, :n_fit]).solution
        want = float((target[0, :n_fit] - phi[0, :n_fit] @ theta).square().mean())
        assert row["alpha"] == a and row["fit"] == pytest.approx(want, rel=1e-6)
    torch.testing.assert_close(model.alpha, torch.tensor([0.4, 0.8], dtype=F64))  # unchanged
