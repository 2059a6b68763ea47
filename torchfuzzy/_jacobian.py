"""Jacobians from reverse-mode autograd alone: the derivative of a vector-Jacobian product in its
cotangent.

For a residual function r(p), the product g(u) = Jᵀu is linear in the cotangent u, so its
derivative in u along a basis vector e_i of the parameters is the column J e_i. One reverse pass
that keeps its graph gives g, and one more per parameter, batched by ``vmap``, gives J: two
reverse passes against forward mode's one, and no forward-mode autograd at all. The reason is
torch's forward mode: the tangent an operand lacks (a data tensor, a Python number) becomes an
efficient zero tensor, whose kernels compute shapes through Python meta functions: every such
operation runs Python, and the first imports ``torch._dynamo`` (1.2 s, a fifth of a cold
``torchfuzzy demo``; BENCHMARKS.md).

A custom autograd Function whose backward is differentiable only in its cotangent (the free-run
recursion: its second derivatives in the parameters are not implemented) asks
:func:`cotangents_only` whether that is all that is wanted: it is inside :func:`jacobian`.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Callable, Iterator

import torch
from torch import Tensor

__all__ = ["cotangents_only", "derivative", "jacobian", "second_order_error"]

_COTANGENTS_ONLY: contextvars.ContextVar[bool] = contextvars.ContextVar(
    "torchfuzzy_cotangents_only", default=False
)


def cotangents_only() -> bool:
    """Whether the backward passes now running are only differentiated in their cotangents."""
    return _COTANGENTS_ONLY.get()


@contextlib.contextmanager
def _only_cotangents() -> Iterator[None]:
    token = _COTANGENTS_ONLY.set(True)
    try:
        yield
    finally:
        _COTANGENTS_ONLY.reset(token)


def second_order_error(what: str) -> RuntimeError:
    """The error of a backward asked for second derivatives in the parameters."""
    return RuntimeError(
        f"second derivatives of {what} in its parameters are not implemented (a Hessian, or a "
        "gradient differentiated again); its Jacobian is: torchfuzzy.optim.residual_jacobian "
        "or torch.func.jacfwd"
    )


def jacobian(fn: Callable[[Tensor], Tensor], x: Tensor) -> Tensor:
    """∂fn/∂x ``(n_out, n_in)`` of ``fn`` ``(n_in,)`` → ``(n_out,)`` at ``x``, detached.

    Outputs that do not depend on ``x`` get zero rows; ``x`` itself is not modified.
    """
    p = x.detach().requires_grad_(True)
    with torch.enable_grad(), _only_cotangents():
        r = fn(p)
        if not r.requires_grad:
            return r.new_zeros(r.numel(), p.numel()).detach()
        u = torch.zeros_like(r, requires_grad=True)
        # Scalars to differentiate, not grad_outputs: torch checks those through sympy's
        # symbolic shapes, whose first import costs 0.4 s.
        (g,) = torch.autograd.grad((r * u).sum(), p, create_graph=True, allow_unused=True)
        if g is None or not g.requires_grad:  # r does not depend on p
            return r.new_zeros(r.numel(), p.numel()).detach()

        def column(e: Tensor) -> Tensor:
            (c,) = torch.autograd.grad((g * e).sum(), u, retain_graph=True, allow_unused=True)
            return torch.zeros_like(u) if c is None else c

        basis = torch.eye(p.numel(), dtype=g.dtype, device=g.device)
        try:
            cols = torch.func.vmap(column)(basis)
        except RuntimeError:  # a backward that vmap cannot batch: one pass per parameter
            cols = torch.stack([column(e) for e in basis])
    return cols.reshape(p.numel(), -1).T.detach()


def derivative(fn: Callable[[Tensor], Tensor], alpha: Tensor) -> tuple[Tensor, Tensor]:
    """``(fn(alpha), ∂fn/∂alpha)`` for a 0-d ``alpha``, both detached: two reverse passes, or
    one forward-mode pass under a ``torch.func`` transform (where autograd.grad is refused)."""
    if torch._C._are_functorch_transforms_active():
        value, slope = torch.func.jvp(fn, (alpha,), (torch.ones_like(alpha),))
        return value.detach(), slope.detach()
    a = alpha.detach().requires_grad_(True)
    with torch.enable_grad(), _only_cotangents():
        value = fn(a)
        if not value.requires_grad:
            return value.detach(), torch.zeros_like(value)
        u = torch.zeros_like(value, requires_grad=True)
        (g,) = torch.autograd.grad((value * u).sum(), a, create_graph=True)
        (slope,) = torch.autograd.grad(g, u, allow_unused=True)
    return value.detach(), torch.zeros_like(value) if slope is None else slope.detach()
