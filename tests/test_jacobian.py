"""Jacobians from two reverse passes: analytic oracles, torch's forward mode, the fallback without
vmap, and the point of it all: no forward-mode autograd, so no torch._dynamo import."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
import torch

from torchfuzzy._jacobian import derivative, jacobian
from torchfuzzy.optim import residual_jacobian

D = torch.float64


def _curve(p: torch.Tensor) -> torch.Tensor:
    """Mixes parameters with data and Python numbers, as a model's residuals do."""
    t = torch.linspace(0.0, 2.0, 7, dtype=D)
    return torch.cat([p[0] * torch.exp(-p[1] * t) - 0.5, (p[0] ** 2 * p[2]).reshape(1) + 3.0])


def _curve_jacobian(p: torch.Tensor) -> torch.Tensor:
    t = torch.linspace(0.0, 2.0, 7, dtype=D)
    e = torch.exp(-p[1] * t)
    J = torch.zeros(8, 3, dtype=D)
    J[:7, 0], J[:7, 1] = e, -p[0] * t * e
    J[7] = torch.stack([2 * p[0] * p[2], torch.zeros((), dtype=D), p[0] ** 2])
    return J


def test_the_jacobian_is_the_analytic_one_and_forward_modes():
    p = torch.tensor([1.3, 0.7, -0.4], dtype=D)
    J = jacobian(_curve, p)
    torch.testing.assert_close(J, _curve_jacobian(p), rtol=1e-13, atol=1e-15)
    torch.testing.assert_close(J, torch.func.jacfwd(_curve)(p), rtol=1e-13, atol=1e-15)
    assert not J.requires_grad and J.dtype == D
    torch.testing.assert_close(residual_jacobian(_curve, p), J, rtol=0, atol=0)


def test_parameters_and_outputs_that_do_not_meet_give_zeros():
    p = torch.tensor([0.5, 2.0], dtype=D)
    J = jacobian(lambda q: torch.stack([q[0] ** 3, torch.tensor(4.0, dtype=D)]), p)
    torch.testing.assert_close(J, torch.tensor([[0.75, 0.0], [0.0, 0.0]], dtype=D))
    const = jacobian(lambda q: torch.ones(3, dtype=D), p)
    torch.testing.assert_close(const, torch.zeros(3, 2, dtype=D), rtol=0, atol=0)
    # affine: the product Jᵀu no longer depends on the point, only on u
    A = torch.tensor([[1.0, -2.0], [0.5, 3.0], [0.0, 1.0]], dtype=D)
    torch.testing.assert_close(jacobian(lambda q: A @ q + 1.0, p), A, rtol=0, atol=0)


def _branch(x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """2 x h, after a branch on h's value: vmap cannot batch it."""
    return 2 * x * h if bool(h.abs().sum() >= 0) else -2 * x * h


class _Square(torch.autograd.Function):
    """x², whose backward is :class:`_Slope`: differentiable in its cotangent."""

    @staticmethod
    def forward(x):  # type: ignore[override]
        return x * x

    @staticmethod
    def setup_context(ctx, inputs, output):  # type: ignore[override]
        ctx.save_for_backward(inputs[0])

    @staticmethod
    def backward(ctx, g):  # type: ignore[override]
        return _Slope.apply(ctx.saved_tensors[0], g)


class _Slope(torch.autograd.Function):
    """2 x g; its derivative in g branches on the cotangent it is given."""

    @staticmethod
    def forward(x, g):  # type: ignore[override]
        return 2 * x * g

    @staticmethod
    def setup_context(ctx, inputs, output):  # type: ignore[override]
        ctx.save_for_backward(inputs[0])

    @staticmethod
    def backward(ctx, h):  # type: ignore[override]
        return None, _branch(ctx.saved_tensors[0], h)


def test_a_backward_vmap_cannot_batch_falls_back_to_one_pass_per_parameter():
    p = torch.tensor([0.3, -1.2, 2.0], dtype=D)
    with pytest.raises(RuntimeError):  # the premise: vmap refuses that branch
        torch.func.vmap(lambda h: _branch(p, h))(torch.eye(3, dtype=D))
    torch.testing.assert_close(jacobian(_Square.apply, p), torch.diag(2 * p), rtol=0, atol=0)


def test_the_derivative_of_a_scalar_function():
    x = torch.linspace(-1.0, 1.0, 5, dtype=D)
    a = torch.tensor(0.6, dtype=D)
    value, slope = derivative(lambda b: x * b**2 + torch.sin(b), a)
    torch.testing.assert_close(value, x * 0.36 + torch.sin(a), rtol=1e-15, atol=0)
    torch.testing.assert_close(slope, 2 * 0.6 * x + torch.cos(a), rtol=1e-14, atol=1e-15)
    value, slope = derivative(lambda b: x * 2.0, a)
    torch.testing.assert_close(slope, torch.zeros_like(x), rtol=0, atol=0)
    # under a torch.func transform (a user's jacfwd), forward mode gives the same
    got = torch.func.jacfwd(lambda b: derivative(lambda c: x * c**2, b)[1])(a)
    torch.testing.assert_close(got, torch.zeros_like(x), rtol=0, atol=0)  # a constant to it


def test_a_fit_imports_neither_torch_dynamo_nor_sympy():
    """Forward mode's first mixed operation imports torch._dynamo (1.2 s of a cold demo), and
    autograd.grad given grad_outputs imports sympy (0.4 s): both stages' LM, the windowed free
    run included, must fit without either."""
    script = textwrap.dedent(
        """
        import sys, torch
        from torchfuzzy import identify
        from torchfuzzy.datasets import academic_example
        u, y, _ = academic_example(400, seed=1)
        for window in (None, 60):
            model, history = identify(u, y, na=2, nb=2, nk=1, rules=2, alpha0=0.5,
                                      focus="simulation", max_iter=3, sim_max_iter=2,
                                      sim_window=window)
            stages = {r["stage"] for r in history.records}
            assert stages == {"prediction", "simulation"}, stages
        assert "torch._dynamo" not in sys.modules, "forward-mode autograd ran"
        assert "sympy" not in sys.modules, "autograd.grad was given grad_outputs"
        print("ok")
        """
    )
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0 and done.stdout.strip().endswith("ok"), done.stderr[-3000:]
