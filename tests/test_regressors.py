"""The fractional regressor φ(k, α): alignment, MISO orders, gradients and bad input."""

from __future__ import annotations

import pytest
import torch

from torchfuzzy import fractional_regressor, gl_difference, max_lag, regressor_names


def test_separate_orders_per_channel():
    """(α_y, α_u1, α_u2): each channel's lags at its own order, differentiable in each."""
    torch.manual_seed(1)
    u = torch.randn(1, 40, 2, dtype=torch.float64)
    y = torch.randn(1, 40, 1, dtype=torch.float64)
    orders = torch.tensor([0.3, 0.9, 1.2], dtype=torch.float64, requires_grad=True)
    phi, _ = fractional_regressor(u, y, orders, 1, [1, 1], [1, 0])
    k = torch.arange(1, 40)
    torch.testing.assert_close(phi[0, :, 0], gl_difference(y[0, :, 0], 0.3)[k - 1])
    torch.testing.assert_close(phi[0, :, 1], gl_difference(u[0, :, 0], 0.9)[k - 1])
    torch.testing.assert_close(phi[0, :, 2], gl_difference(u[0, :, 1], 1.2)[k])
    torch.testing.assert_close(fractional_regressor(u, y, [0.3, 0.9, 1.2], 1, [1, 1], [1, 0])[0],
                               phi)
    assert torch.autograd.gradcheck(
        lambda a: fractional_regressor(u, y, a, 1, [1, 1], [1, 0])[0], (orders,)
    )


def test_alignment_against_manual_construction():
    torch.manual_seed(0)
    T = 60
    u = torch.randn(2, T, 2, dtype=torch.float64)
    y = torch.randn(2, T, 1, dtype=torch.float64)
    na, nb, nk = 2, [3, 1], [1, 0]
    phi, target = fractional_regressor(u, y, 0.7, na, nb, nk)
    k0 = max_lag(na, nb, nk)
    assert k0 == 3
    assert phi.shape == (2, T - k0, na + 4) and target.shape == (2, T - k0, 1)
    dy = gl_difference(y[..., 0], 0.7)
    du = [gl_difference(u[..., j], 0.7) for j in range(2)]
    for row, k in enumerate(range(k0, T)):
        expected = [
            dy[:, k - 1],
            dy[:, k - 2],
            du[0][:, k - 1],
            du[0][:, k - 2],
            du[0][:, k - 3],
            du[1][:, k],
        ]
        torch.testing.assert_close(phi[:, row], torch.stack(expected, -1), rtol=0, atol=1e-13)
        torch.testing.assert_close(target[:, row, 0], y[:, k, 0])
    assert regressor_names(na, nb, nk, n_inputs=2) == [
        "Δy(k-1)",
        "Δy(k-2)",
        "Δu1(k-1)",
        "Δu1(k-2)",
        "Δu1(k-3)",
        "Δu2(k)",
    ]


def test_alpha_one_gives_first_differences_and_promotion():
    u = torch.randn(100, dtype=torch.float64)
    y = torch.randn(100, dtype=torch.float64)
    phi, target = fractional_regressor(u, y, 1.0, na=1, nb=2)
    first = lambda x: x - torch.nn.functional.pad(x, (1, 0))[:-1]  # noqa: E731
    dy, du = first(y), first(u)
    torch.testing.assert_close(phi[0, :, 0], dy[1:99], rtol=0, atol=1e-13)
    torch.testing.assert_close(phi[0, :, 1], du[1:99], rtol=0, atol=1e-13)
    torch.testing.assert_close(phi[0, :, 2], du[0:98], rtol=0, atol=1e-13)
    assert target.shape == (1, 98, 1)


def test_differentiable_in_alpha(dtype):
    u = torch.randn(50, dtype=dtype)
    y = torch.randn(50, dtype=dtype)
    alpha = torch.tensor(0.6, dtype=dtype, requires_grad=True)
    phi, _ = fractional_regressor(u, y, alpha, 3, 3)
    assert phi.dtype == dtype
    phi.square().sum().backward()
    assert torch.isfinite(alpha.grad)
    a64 = torch.tensor(0.6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda a: fractional_regressor(u.double(), y.double(), a, 2, 2)[0], (a64,)
    )


class TestBadInput:
    def test_mismatched_lengths_and_batches(self):
        with pytest.raises(ValueError, match="same batch size and length"):
            fractional_regressor(torch.randn(50), torch.randn(49), 0.5, 2, 2)
        with pytest.raises(ValueError, match="same batch size and length"):
            fractional_regressor(torch.randn(2, 50, 1), torch.randn(3, 50, 1), 0.5, 2, 2)

    def test_too_short(self):
        with pytest.raises(ValueError, match="need more than 5"):
            fractional_regressor(torch.randn(5), torch.randn(5), 0.5, 3, 5)

    def test_orders(self):
        with pytest.raises(ValueError, match="na entries must be >= 0"):
            fractional_regressor(torch.randn(50), torch.randn(50), 0.5, -1, 2)
        with pytest.raises(ValueError, match="one entry per input"):
            fractional_regressor(torch.randn(50, 2), torch.randn(50), 0.5, 2, [1, 2, 3])
        with pytest.raises(TypeError, match="nb"):
            fractional_regressor(torch.randn(50), torch.randn(50), 0.5, 2, 2.5)
        with pytest.raises(ValueError, match="empty"):
            fractional_regressor(torch.randn(50), torch.randn(50), 0.5, 0, 0)

    def test_data(self):
        y = torch.randn(50)
        y[10] = float("nan")
        with pytest.raises(ValueError, match=r"y contains 1 non-finite.*\(0, 10, 0\)"):
            fractional_regressor(torch.randn(50), y, 0.5, 2, 2)
        with pytest.raises(TypeError, match="u must be a real floating-point"):
            fractional_regressor(torch.arange(50), torch.randn(50), 0.5, 2, 2)
        with pytest.raises(ValueError, match="1 channel"):
            fractional_regressor(torch.randn(50), torch.randn(50, 2), 0.5, 2, 2)
        with pytest.raises(ValueError, match="alpha must be >= 0"):
            fractional_regressor(torch.randn(50), torch.randn(50), -0.5, 2, 2)
        with pytest.raises(ValueError, match="alpha must be >= 0"):
            fractional_regressor(torch.randn(50), torch.randn(50), (0.5, -0.1), 2, 2)
        with pytest.raises(ValueError, match="or 2 orders"):
            fractional_regressor(torch.randn(50), torch.randn(50), (0.5, 0.6, 0.7), 2, 2)
