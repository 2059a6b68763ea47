"""The free-run recursion as one autograd Function, with the adjoint and tangent recursions as its
backward and forward-mode rules (:func:`recursion`, used by :mod:`torchfuzzy.simulate`).

Autograd's record of the step-by-step loop holds a dozen small nodes per step, and replaying them
backwards costs more than the forward. The loop is the recursion

    d(j) = Σ_i w_i y(j-i)                          (Δ^α of the output, h^(-α) inside w)
    out(k) = offset(k) + x(k) @ S,   x(k) = [z(k-na), …, z(k-1)]
    y(k) = softmax(out_logit(k)) · out_local(k)                               (k >= T0)

where z(j) = [d(j) d(j), d(j) d(j-1), …, d(j) d(j-P+1), d(j)] holds each difference after its
products with the P - 1 before it (P = ``slots``: 1, the squares only, which the Gaussian
memberships need; up to na adds the products of two fed-back lags, a bilinear feedback). S's
row of a product that reaches before the window (z(k-na+q)'s entry m > q) must be zero: the
derivatives follow the na lags of the window only.

and its derivative is again a recursion, linear and with the same long memory: once the forward
has run, the gain of y(k) on each of its fed-back differences, ``gain(k) = ∂y(k)/∂d(k-na..k-1)``,
is one vectorised product. The backward is then the reverse-time recursion

    ȳ(k) = g(k) + Σ_{m>=k} w_{m-k} d̄(m),     d̄(k-na..k-1) += gain(k) ȳ(k),

and the forward-mode rule (``jacfwd``, which LM uses) the forward-time one

    ẏ(k) = c(k) + gain(k) · ḋ(k-na..k-1),    ḋ(j) = Σ_i w_i ẏ(j-i) + known(j),

each two or three ops per step, so that a free run with its gradient costs a few forward runs and
``jacfwd`` costs one run of a batch of tangents. Every sum over all inputs and parameters (the
gradients of ``offset``, ``S``, ``w`` and the warm-up) is one product or FFT after the loop.

Time is cut into blocks of L steps. The far past's part of each difference, Σ_{i>=L} w_i y(k-i),
only reads samples before the block and is one FFT product per block; the last L samples enter
through one dot product with a sliding window, so a step costs O(L) and writes straight into
preallocated buffers. The per-step calls, not the arithmetic, are the cost on a CPU: the step
loops (:mod:`torchfuzzy._recursion_steps`) run a single experiment's on numpy views of the
buffers there, and torch ops on every other device and for batches.

Shape:
    ``offset`` ``(B, H, 2n)``; ``S`` ``(na (P + 1), 2n)`` or ``(B, na (P + 1), 2n)``, rows in
    window order (``x(k)`` above); warm-up ``y_init`` ``(B, T0)`` with T0 >= na; ``w`` ``(N,)`` or
    ``(B, N)`` with N = T0 + H. The result is the whole output history ``(B, N)``, the warm-up
    first. na >= 1 (without output lags there is nothing to recur on).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch
from torch import Tensor

from ._recursion_steps import adjoint_steps, forward_steps, tangent_steps
from .functional import _next_fast_len

__all__ = ["default_block", "recursion"]

OnBlock = Callable[[Tensor, int], None]


def default_block(n: int) -> int:
    """Steps per block for a history of ``n`` samples: about √n (an FFT per block against O(L)
    work per step), at least 32."""
    return max(32, math.isqrt(n))


def recursion(
    offset: Tensor,
    S: Tensor,
    y_init: Tensor,
    w: Tensor,
    n_rules: int,
    block: int,
    on_block: OnBlock | None = None,
    slots: int = 1,
) -> Tensor:
    """Run the recursion: the output history ``(B, T0 + H)``, differentiable (reverse and
    forward mode, under ``vmap`` too) with respect to ``offset``, ``S``, ``y_init`` and ``w``.

    ``on_block(y_block, first)`` is called on each block's outputs ``(B, ≤ L)`` as soon as they
    exist (the divergence test); it may raise to stop the run. ``slots`` is P of z(j) (module
    docstring): 1, or na for the products of the lags.
    """
    return _Recursion.apply(offset, S, y_init, w, n_rules, block, on_block, slots)[0]


class _Layout:
    """Sizes shared by the three recursions."""

    def __init__(self, T0: int, H: int, block: int) -> None:
        self.N = T0 + H
        self.L = max(1, min(block, self.N))
        # Linear convolutions of length-N signals by circular ones: no wrap reaches index N.
        self.nfft = _next_fast_len(2 * self.N)
        self.starts = list(range(T0, self.N, self.L))


def _conv(x: Tensor, w_hat: Tensor, nfft: int, n: int) -> Tensor:
    """The first ``n`` samples of the causal convolution of ``x`` (last dim) with the filter
    whose spectrum is ``w_hat``."""
    return torch.fft.irfft(torch.fft.rfft(x, n=nfft) * w_hat, n=nfft)[..., :n]


def _split_weights(w: Tensor, lay: _Layout) -> tuple[Tensor, _FarPast]:
    """``(near, far)``: the lags below L reversed (dotted with the window of the last L samples,
    oldest first) and the convolution with the lags from L on."""
    L = lay.L
    near = torch.nn.functional.pad(w[..., :L], (0, max(0, L - w.shape[-1]))).flip(-1)
    far = w[..., : lay.N].clone()
    far[..., :L] = 0
    return near, _FarPast(far)


class _FarPast:
    """Causal convolution with fixed weights, its spectra kept per FFT size: a block reads the
    convolution up to its last step only, so its FFT need not span the whole run."""

    def __init__(self, weights: Tensor) -> None:
        self.weights = weights
        self.spectra: dict[int, Tensor] = {}

    def __call__(self, x: Tensor, n: int) -> Tensor:
        """The first ``n`` samples of the convolution of ``x`` (``x.shape[-1] <= n``)."""
        nfft = 1 << max(n - 1, 0).bit_length()  # few sizes, each transform reused
        if nfft not in self.spectra:
            self.spectra[nfft] = torch.fft.rfft(self.weights, n=nfft)
        return _conv(x, self.spectra[nfft], nfft, n)

    def repeat(self, r: int) -> _FarPast:
        return _FarPast(self.weights.repeat(r, 1))


def _cheap_views(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Run ``fn`` under inference mode, where the thousands of per-step views of its buffers
    cost half as much, and hand back ordinary tensors (clones)."""

    def wrapper(*args: Any) -> Any:
        with torch.inference_mode():
            out = fn(*args)
        if isinstance(out, tuple):
            return tuple(None if t is None else t.clone() for t in out)
        return out.clone()

    return wrapper


@_cheap_views
def _forward(
    offset: Tensor,
    S: Tensor,
    y_init: Tensor,
    w: Tensor,
    n: int,
    block: int,
    on_block: Any,
    slots: int = 1,
) -> Tensor:
    B, H, _ = offset.shape
    T0 = y_init.shape[1]
    lay = _Layout(T0, H, block)
    N, L = lay.N, lay.L
    near, far_past = _split_weights(w, lay)
    # ybuf holds L - 1 zeros (the GL zero history), then y; the window of step k is
    # ybuf[:, k : k + L] = y(k-L+1..k).
    ybuf = offset.new_zeros(B, L - 1 + N)
    y = ybuf[:, L - 1 :]
    y[:, :T0] = y_init
    # z[:, j] = (d(j) d(j), …, d(j) d(j-P+1), d(j)); x(k) is z[:, k-na:k] flattened.
    z = offset.new_zeros(B, N, slots + 1)
    d_warm = _conv(y_init, torch.fft.rfft(w, n=lay.nfft), lay.nfft, T0)
    z[:, :T0, slots] = d_warm
    for m in range(min(slots, T0)):
        z[:, m:T0, m] = d_warm[:, m:] * d_warm[:, : T0 - m]
    # out(k) starts as offset(k) and d(k) as its far past: each step adds to them in place.
    out = offset.transpose(0, 1).clone()
    steps = forward_steps(ybuf, z, out, S, near, T0, n)
    for start in lay.starts:
        stop = min(start + L, N)
        z[:, start:stop, slots] = far_past(y[:, :start], stop)[:, start:]
        steps(start, stop)
        if on_block is not None:
            on_block(y[:, start:stop], start - T0)
    # The derivatives linearise at these very values (a one-rule softmax is exactly 1 here, so a
    # width's derivative is exactly 0, as autograd's; recomputed values would leave noise in it).
    return y, z, out.transpose(0, 1)


def _linearisation(
    S: Tensor, y: Tensor, z: Tensor, out: Tensor, T0: int, n: int
) -> tuple[Tensor, Tensor, Tensor]:
    """At a computed run (``y`` ``(B, N)``, its ``z`` and ``out``): the windows ``x(k)``
    ``(B, H, 2 na)``, ``∂y(k)/∂out(k)`` ``(B, H, 2n)`` and the gains
    ``gain(k) = ∂y(k)/∂d(k-na..k-1)`` ``(B, H, na)``, all vectorised over k."""
    B, N = y.shape
    width = z.shape[-1]
    slots, na = width - 1, S.shape[-2] // width
    windows = z.unfold(1, na, 1)[:, T0 - na : N - na]  # (B, H, P + 1, na)
    x = windows.transpose(-1, -2).reshape(B, N - T0, width * na)
    p = torch.softmax(out[..., :n], dim=-1)
    # ∂y/∂out = [p (local - y), p]; ∂out/∂x = S; ∂x/∂d: a product's two factors, d's 1.
    d_out = torch.cat([p * (out[..., n:] - y[:, T0:, None]), p], dim=-1)
    d_x = (d_out @ S.transpose(-1, -2)).view(B, N - T0, na, width)
    lags = windows[:, :, slots]  # d(k-na..k-1)
    gain = d_x[..., slots] + d_x[..., 0] * (2.0 * lags)
    for m in range(1, min(slots, na)):  # window entry (q, m) is d(q) d(q - m), for q >= m
        gain[..., m:] += d_x[..., m:, m] * lags[..., :-m]
        gain[..., :-m] += d_x[..., m:, m] * lags[..., m:]
    return x, d_out, gain


@_cheap_views
def _backward(
    g: Tensor,
    S: Tensor,
    w: Tensor,
    y: Tensor,
    z: Tensor,
    out: Tensor,
    T0: int,
    n: int,
    block: int,
    needs: tuple[bool, ...],
) -> tuple[Tensor | None, ...]:
    """Gradients of ``Σ g · y`` with respect to ``(offset, S, y_init, w)`` (``None`` where not
    needed)."""
    B, N = y.shape
    lay = _Layout(T0, N - T0, block)
    L = lay.L
    x, d_out, gain = _linearisation(S, y, z, out, T0, n)
    near, far_past = _split_weights(w, lay)
    near = near.flip(-1)  # the window now looks ahead: d̄(k..k+L-1)
    # dbuf holds d̄(0..N-1), then L - 1 zeros.
    dbuf = g.new_zeros(B, N + L - 1)
    dbar = dbuf[:, :N]
    ybar = g.new_empty(B, N)
    ybar[:, :T0] = g[:, :T0]
    far = g[:, T0:].clone()
    steps = adjoint_steps(dbuf, ybar, far, gain, near, T0)
    for start in reversed(lay.starts):
        stop = min(start + L, N)
        if stop < N:  # the far future Σ_{m >= k + L} w_{m-k} d̄(m), in reversed time
            future = far_past(dbar[:, stop:].flip(-1), N - start)
            far[:, start - T0 : stop - T0] += future[:, N - stop :].flip(-1)
        steps(start, stop)
    grads: list[Tensor | None] = [None, None, None, None]
    yb = ybar[:, T0:, None]
    if needs[0]:
        grads[0] = d_out * yb
    if needs[1]:
        dS = x.transpose(-1, -2) @ (d_out * yb)
        grads[1] = dS.sum(0) if S.ndim == 2 else dS
    if needs[2]:  # y_init(j) enters every d(m), m >= j
        nfft = lay.nfft
        corr = _conv(dbar.flip(-1), torch.fft.rfft(w, n=nfft), nfft, N).flip(-1)
        grads[2] = g[:, :T0] + corr[:, :T0]
    if needs[3]:  # w̄_i = Σ_m d̄(m) y(m-i)
        nfft = lay.nfft
        spec = torch.fft.rfft(dbar, n=nfft) * torch.fft.rfft(y, n=nfft).conj()
        dw = torch.fft.irfft(spec, n=nfft)[:, :N]
        grads[3] = dw.sum(0) if w.ndim == 1 else dw
    return tuple(grads)


@_cheap_views
def _tangent(
    S: Tensor,
    w: Tensor,
    y: Tensor,
    z: Tensor,
    out: Tensor,
    n: int,
    block: int,
    t_off: Tensor | None,
    t_S: Tensor | None,
    t_init: Tensor | None,
    t_w: Tensor | None,
) -> Tensor:
    """The directional derivative of the run ``y`` ``(B, N)`` along R tangents at once: each
    tangent argument has a leading ``R`` dim (``None``: zero); returns ``(R, B, N)``."""
    B, N = y.shape
    T0 = N - out.shape[1]
    H = N - T0
    R = next(t.shape[0] for t in (t_off, t_S, t_init, t_w) if t is not None)
    lay = _Layout(T0, H, block)
    L, nfft = lay.L, lay.nfft
    x, d_out, gain = _linearisation(S, y, z, out, T0, n)
    # c(k): what y(k) moves by when d(k-na..k-1) stay put.
    t_out = t_off
    if t_S is not None:  # (R, 2na, 2n) shared or (R, B, 2na, 2n)
        moved = x @ (t_S[:, None] if t_S.ndim == 3 else t_S)
        t_out = moved if t_out is None else t_out + moved
    c = y.new_zeros(R, B, H) if t_out is None else (d_out * t_out).sum(-1)
    ybuf = y.new_zeros(R * B, L - 1 + N)
    ydot = ybuf[:, L - 1 :]
    if t_init is not None:
        ydot[:, :T0] = t_init.reshape(R * B, T0)
    # ḋ(j) starts as what it moves by when the simulated outputs stay put.
    ddot = y.new_zeros(R * B, N)
    if t_w is not None:  # (R, N) shared or (R, B, N)
        tw_hat = torch.fft.rfft(t_w, n=nfft)
        ddot += _conv(y, tw_hat[:, None] if t_w.ndim == 2 else tw_hat, nfft, N).reshape(R * B, N)
    w_hat = torch.fft.rfft(w, n=nfft)
    ddot[:, :T0] += _conv(ydot[:, :T0], w_hat.repeat(R, 1) if w.ndim == 2 else w_hat, nfft, T0)
    near, far_past = _split_weights(w, lay)
    if w.ndim == 2:
        near, far_past = near.repeat(R, 1), far_past.repeat(R)
    steps = tangent_steps(ybuf, ddot, c, gain, near, T0)
    for start in lay.starts:
        stop = min(start + L, N)
        ddot[:, start:stop] += far_past(ydot[:, :start], stop)[:, start:]
        steps(start, stop)
    return ydot.reshape(R, B, N)


class _Recursion(torch.autograd.Function):
    """The recursion with its adjoint (backward), tangent (jvp) and batching (vmap) rules.

    Returns ``(y, z, out)``: the run and, not differentiable, the values the derivatives
    linearise at (``z`` ``(B, N, P + 1)`` the differences and their products, ``out`` ``(B, H, 2n)``
    the logits and local outputs)."""

    @staticmethod
    def forward(offset, S, y_init, w, n_rules, block, on_block, slots):  # type: ignore[override]
        return _forward(offset, S, y_init, w, n_rules, block, on_block, slots)

    @staticmethod
    def setup_context(ctx, inputs, output):  # type: ignore[override]
        _, S, y_init, w, n_rules, block, _, _ = inputs
        y, z, out = output
        ctx.n_rules, ctx.block, ctx.T0 = n_rules, block, y_init.shape[1]
        ctx.mark_non_differentiable(z, out)
        ctx.save_for_backward(S, w, y, z, out)
        ctx.save_for_forward(S, w, y, z, out)

    @staticmethod
    def backward(ctx, g, *_):  # type: ignore[override]
        S, w, y, z, out = ctx.saved_tensors
        needs = tuple(ctx.needs_input_grad[:4])
        grads = _Adjoint.apply(g, S, w, y, z, out, ctx.T0, ctx.n_rules, ctx.block, needs)
        return (*grads, None, None, None, None)

    @staticmethod
    def jvp(ctx, t_off, t_S, t_init, t_w, *_):  # type: ignore[override]
        S, w, y, z, out = ctx.saved_tensors
        t_y = _Tangent.apply(S, w, y, z, out, ctx.n_rules, ctx.block, t_off, t_S, t_init, t_w)
        return t_y, None, None

    @staticmethod
    def vmap(info, in_dims, offset, S, y_init, w, n_rules, block, on_block, slots):  # type: ignore[override]
        tensors, dims = (offset, S, y_init, w), in_dims[:4]
        if all(d is None for d in dims):
            out = _Recursion.apply(*tensors, n_rules, block, on_block, slots)
            return out, (None, None, None)
        # The vmapped dim becomes more experiments: (V, B, …) -> (V·B, …), S and w one per
        # experiment.
        V = info.batch_size
        B = (y_init if dims[2] is None else y_init.movedim(dims[2], 0)[0]).shape[0]
        flat = [_fold(t, d, V, B, core) for t, d, core in zip(tensors, dims, (2, 2, 1, 1))]
        y, z, out = _Recursion.apply(*flat, n_rules, block, on_block, slots)
        return (
            y.view(V, B, *y.shape[1:]),
            z.view(V, B, *z.shape[1:]),
            out.view(V, B, *out.shape[1:]),
        ), (0, 0, 0)


def _fold(t: Tensor, d: int | None, V: int, B: int, core: int) -> Tensor:
    """A vmapped argument as one per experiment: ``(V, [B,] *core dims)`` -> ``(V·B, …)``."""
    t = t.expand(V, *t.shape) if d is None else t.movedim(d, 0)
    if t.ndim == 1 + core:  # shared by the experiments
        t = t[:, None].expand(V, B, *t.shape[1:])
    return t.reshape(V * B, *t.shape[2:])


def _unbatched(in_dims: tuple, what: str) -> None:
    if any(d is not None for d in in_dims):
        raise NotImplementedError(
            f"the {what} of a free run cannot be batched over the model itself; batch the "
            "experiments (the first dim of u) instead"
        )


class _Adjoint(torch.autograd.Function):
    """The adjoint recursion as a Function, so that ``vmap`` over cotangents (``jacrev``) is
    one run of a batch of them, each its own experiment."""

    @staticmethod
    def forward(g, S, w, y, z, out, T0, n_rules, block, needs):  # type: ignore[override]
        return _backward(g, S, w, y, z, out, T0, n_rules, block, needs)

    @staticmethod
    def setup_context(ctx, inputs, output):  # type: ignore[override]
        pass

    @staticmethod
    def vmap(info, in_dims, g, S, w, y, z, out, T0, n_rules, block, needs):  # type: ignore[override]
        _unbatched(in_dims[1:6], "reverse-mode derivative")
        R, B = info.batch_size, y.shape[0]
        g = g.expand(R, *g.shape) if in_dims[0] is None else g.movedim(in_dims[0], 0)
        # R cotangents of B experiments are R·B experiments, S and w one per experiment so that
        # their gradients stay apart.
        rep = [t.expand(R, *t.shape).reshape(R * B, *t.shape[1:]) for t in (y, z, out)]
        S_r = S.expand(R * B, *S.shape[-2:]) if S.ndim == 2 else S.repeat(R, 1, 1)
        w_r = w.expand(R * B, w.shape[-1]) if w.ndim == 1 else w.repeat(R, 1)
        with torch.no_grad():
            grads = _backward(g.reshape(R * B, -1), S_r, w_r, *rep, T0, n_rules, block, needs)
        shaped = []
        for grad, shared in zip(grads, (False, S.ndim == 2, False, w.ndim == 1)):
            if grad is not None:
                grad = grad.view(R, B, *grad.shape[1:])
                grad = grad.sum(1) if shared else grad
            shaped.append(grad)
        return tuple(shaped), tuple(None if t is None else 0 for t in shaped)


class _Tangent(torch.autograd.Function):
    """The tangent recursion as a Function, so that ``vmap`` (``jacfwd``) folds its batch of
    tangents into one run instead of tracing the loop."""

    @staticmethod
    def forward(S, w, y, z, out, n_rules, block, t_off, t_S, t_init, t_w):  # type: ignore[override]
        lift = [None if t is None else t[None] for t in (t_off, t_S, t_init, t_w)]
        return _tangent(S, w, y, z, out, n_rules, block, *lift)[0]

    @staticmethod
    def setup_context(ctx, inputs, output):  # type: ignore[override]
        pass

    @staticmethod
    def vmap(info, in_dims, S, w, y, z, out, n_rules, block, t_off, t_S, t_init, t_w):  # type: ignore[override]
        _unbatched(in_dims[:5], "forward-mode derivative")
        R = info.batch_size
        lift = []
        for t, d in zip((t_off, t_S, t_init, t_w), in_dims[7:]):
            if t is None:
                lift.append(None)
            else:
                lift.append(t.expand(R, *t.shape) if d is None else t.movedim(d, 0))
        with torch.no_grad():  # a derivative, never itself differentiated
            return _tangent(S, w, y, z, out, n_rules, block, *lift), 0
