"""GLDifference: shapes, the bounded learnable order, and gradients."""

from __future__ import annotations

import pytest
import torch

from torchfuzzy import GLDifference, gl_difference


def test_promotes_shapes_and_matches_functional():
    op = GLDifference(0.6)
    x = torch.randn(200, dtype=torch.float64)
    out = op(x)
    assert out.shape == (1, 200, 1)
    torch.testing.assert_close(out[0, :, 0], gl_difference(x, 0.6), rtol=0, atol=1e-13)
    assert op(torch.randn(200, 3, dtype=torch.float64)).shape == (1, 200, 3)
    assert op(torch.randn(4, 50, 2, dtype=torch.float64)).shape == (4, 50, 2)


def test_alpha_property_setter_and_bounds():
    op = GLDifference(0.7, alpha_bounds=(0.2, 1.2))
    assert op.alpha.item() == pytest.approx(0.7, abs=1e-12)
    op.alpha = 1.1
    assert op.alpha.item() == pytest.approx(1.1, abs=1e-12)
    assert op.alpha_bounds == (0.2, 1.2)
    for bad in (0.2, 1.2, 1.5, -1.0):
        with pytest.raises(ValueError, match="alpha: value must lie strictly inside"):
            op.alpha = bad
    with pytest.raises(ValueError, match="alpha"):
        GLDifference(1.6)
    with pytest.raises(ValueError, match="bounds"):
        GLDifference(0.5, alpha_bounds=(1.0, 0.5))


def test_optimiser_cannot_leave_the_bounds():
    op = GLDifference(0.5)
    opt = torch.optim.SGD(op.parameters(), lr=1e3)
    x = torch.randn(1, 100, 1, dtype=torch.float64)
    for _ in range(5):
        opt.zero_grad()
        (-op(x).square().sum()).backward()  # pushes α without limit
        opt.step()
        # The sigmoid may round to the bound itself in floating point, never beyond it.
        assert 0.0 <= op.alpha.item() <= 1.5
    assert op.alpha.item() > 1.4


def test_learn_alpha_false_freezes():
    op = GLDifference(0.5, learn_alpha=False)
    assert not op.raw_alpha.requires_grad
    assert not op(torch.randn(10, dtype=torch.float64)).requires_grad


def test_per_channel_alpha():
    op = GLDifference(torch.tensor([0.3, 0.9, 1.3], dtype=torch.float64), channels=3)
    x = torch.randn(2, 400, 3, dtype=torch.float64)
    out = op(x)
    for c, a in enumerate((0.3, 0.9, 1.3)):
        torch.testing.assert_close(out[..., c], gl_difference(x[..., c], a), rtol=0, atol=1e-12)
    assert op.weights(5).shape == (3, 5)
    with pytest.raises(ValueError, match="3 channel"):
        op(torch.randn(2, 400, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="shape"):
        op.alpha = torch.tensor([0.5, 0.5])


def test_weights_include_sampling_time():
    op = GLDifference(0.4, h=0.1)
    x = torch.randn(1, 300, 1, dtype=torch.float64)
    torch.testing.assert_close(
        op(x)[0, :, 0], gl_difference(x[0, :, 0], 0.4, h=0.1), rtol=0, atol=1e-12
    )
    assert op.weights(1).item() == pytest.approx(0.1**-0.4)


def test_gradcheck_through_raw_alpha():
    op = GLDifference(0.8).double()
    x = torch.randn(1, 60, 2, dtype=torch.float64, requires_grad=True)

    def f(raw, xx):
        with torch.no_grad():
            op.raw_alpha.copy_(raw)
        # Rebuild α from the argument so gradcheck can perturb it.
        return gl_difference(xx, op.alpha_constraint.transform(raw), dim=1)

    raw = op.raw_alpha.detach().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(f, (raw, x))
    out = op(x.detach())
    out.sum().backward()
    assert op.raw_alpha.grad is not None and torch.isfinite(op.raw_alpha.grad)


def test_state_dict_dtype_and_device(device):
    op = GLDifference(0.45, memory=50)
    clone = GLDifference(0.9, memory=50)
    clone.load_state_dict(op.state_dict())
    assert clone.alpha.item() == pytest.approx(0.45)
    op32 = op.to(device=device, dtype=torch.float32)
    x = torch.randn(2, 80, 1, device=device)
    out = op32(x)
    assert out.dtype == torch.float32 and out.device == x.device


def test_bad_construction_arguments():
    with pytest.raises(ValueError, match="unknown method"):
        GLDifference(0.5, method="laplace")
    with pytest.raises(ValueError, match="channels"):
        GLDifference(0.5, channels=0)
    with pytest.raises(ValueError, match="memory"):
        GLDifference(0.5, memory=0)
    with pytest.raises(ValueError, match="h"):
        GLDifference(0.5, h=-1.0)
    with pytest.raises(TypeError, match="floating-point"):
        GLDifference(0.5)(torch.arange(10))


def test_grouped_channels_share_their_order():
    """channel c uses α[groups[c]]: each channel equals gl_difference at its group's order."""
    op = GLDifference(torch.tensor([0.3, 1.1], dtype=torch.float64), groups=(0, 1, 1, 0))
    assert op.channels == 4 and op.n_orders == 2 and op.alpha.shape == (2,)
    x = torch.randn(2, 300, 4, dtype=torch.float64)
    out = op(x)
    for c, a in enumerate((0.3, 1.1, 1.1, 0.3)):
        torch.testing.assert_close(out[..., c], gl_difference(x[..., c], a), rtol=0, atol=1e-12)
    torch.testing.assert_close(op.channel_alpha, torch.tensor([0.3, 1.1, 1.1, 0.3]).double())
    assert op.weights(6).shape == (4, 6)
    torch.testing.assert_close(op.weights(6, channel=1), gl_difference(
        torch.eye(6, dtype=torch.float64)[0], 1.1))  # the impulse response is the weights
    # a subset of the channels, differenced at their own orders
    torch.testing.assert_close(op.difference(x[..., 1:], slice(1, None)), out[..., 1:])
    assert "groups=(0, 1, 1, 0)" in repr(op)


def test_grouped_orders_gradcheck():
    op = GLDifference(torch.tensor([0.4, 0.9], dtype=torch.float64), groups=(0, 1, 1))
    x = torch.randn(1, 40, 3, dtype=torch.float64)

    def f(raw):
        a = op.alpha_constraint.transform(raw)[op._group_index]
        return gl_difference(x, a, dim=1)

    raw = op.raw_alpha.detach().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(f, (raw,))
    op(x).square().sum().backward()
    assert op.raw_alpha.grad.shape == (2,) and bool((op.raw_alpha.grad != 0).all())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"groups": (0, 2)}, "each order used"),
        ({"groups": ()}, "each order used"),
        ({"groups": (1, 1)}, "each order used"),
        ({"groups": (0, 1), "channels": 3}, "groups gives 2 channels"),
    ],
)
def test_bad_groups(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GLDifference(0.5, **kwargs)
