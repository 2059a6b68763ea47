"""The Grünwald–Letnikov fractional difference as plain differentiable functions.

    Δ^α x(k) = h^(-α) Σ_{i=0..k} w_i(α) x(k-i),   w_0 = 1,   w_i = w_{i-1} (i - 1 - α) / i

(paper eqs 1–5), with zero initial history: x(k) = 0 for k < 0. The sum runs over the whole past
(long memory) unless a short-memory window ``memory=L`` keeps only i < L.

Two exact evaluations:

- ``"direct"``: a blocked lower-triangular Toeplitz product (O(T·L) work, O(L·B) memory for the
  blocks, BLAS matmuls); best for a short memory window on a long sequence.
- ``"fft"``: a zero-padded real FFT convolution (O(T log T)); best everywhere else. The padding
  to at least T + L - 1 points is what makes it a linear, not circular, convolution.

Both are differentiable in α (the weights are a cumulative product) and in x.
"""

from __future__ import annotations

import functools
import math

import torch
from torch import Tensor

from ._checks import check_finite, check_floating, check_option

__all__ = ["GL_METHODS", "gl_difference", "gl_weights"]

GL_METHODS = ("auto", "direct", "fft")

_BLOCK = 128
# "auto" takes the FFT except for long sequences with a short memory window (L <= one block),
# where the two-block Toeplitz product does less work; on 2 CPU cores the FFT wins everywhere else,
# even at T = 32 (measured by scripts/bench_gl.py).
_AUTO_DIRECT_MIN_T = 32 * _BLOCK


def gl_weights(
    alpha: float | Tensor,
    n: int,
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> Tensor:
    """The first ``n`` Grünwald–Letnikov weights w_0(α) … w_{n-1}(α) (paper eq 3).

    Args:
        alpha: the order; a float or a tensor of any shape (one set of weights per entry).
        n: how many weights.
        dtype, device: used when ``alpha`` is a float (default float64 on the CPU); a tensor
            ``alpha`` keeps its own dtype and device.

    Returns:
        Tensor of shape ``alpha.shape + (n,)``, differentiable with respect to ``alpha``.

    Raises:
        TypeError: ``n`` is not an int, or ``alpha`` is not a real floating-point tensor.
        ValueError: ``n < 0`` or ``alpha`` is not finite.
    """
    if isinstance(n, bool) or not isinstance(n, int):
        raise TypeError(f"n must be an int, got {type(n).__name__}")
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    alpha_t = _alpha_tensor(alpha, dtype=dtype, device=device)
    return _weights(alpha_t, n)


def gl_difference(
    x: Tensor,
    alpha: float | Tensor,
    *,
    dim: int = -1,
    h: float = 1.0,
    memory: int | None = None,
    method: str = "auto",
) -> Tensor:
    """Exact Grünwald–Letnikov difference Δ^α x along ``dim``, zero initial history (eqs 1–5).

    Args:
        x: real floating-point tensor of any shape.
        alpha: order α >= 0 (α = 0 is the identity, α = 1 the backward difference). A float, a
            0-d tensor, or a tensor that broadcasts against ``x`` with ``dim`` removed (for
            example one order per channel).
        dim: the time dimension.
        h: sampling time; the result is scaled by h^(-α).
        memory: short-memory window L (sum over i < L only); ``None`` keeps the whole past.
        method: ``"direct"``, ``"fft"`` or ``"auto"`` (FFT, except a short window on a long
            sequence).

    Returns:
        Tensor with the broadcast shape of ``x`` and ``alpha``, in ``x``'s dtype and device.

    Shape:
        x: ``(..., T, ...)`` with T at ``dim``; output the same.

    Raises:
        TypeError: ``x`` or ``alpha`` is not a real floating-point tensor/number.
        ValueError: non-finite entries (the first is named), α < 0, h <= 0, memory < 1,
            an unknown ``method``, or an ``alpha`` whose shape does not broadcast.
    """
    check_floating(x, "x")
    check_finite(x, "x")
    check_option(method, GL_METHODS, "method")
    if x.ndim == 0:
        raise ValueError("x must have at least one dimension (time)")
    if not -x.ndim <= dim < x.ndim:
        raise ValueError(f"dim={dim} is out of range for x with {x.ndim} dimension(s)")
    if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0):
        raise ValueError(f"h (the sampling time) must be a positive finite number, got {h!r}")
    if memory is not None and (
        isinstance(memory, bool) or not isinstance(memory, int) or memory < 1
    ):
        raise ValueError(f"memory must be None or an int >= 1, got {memory!r}")
    alpha_t = _alpha_tensor(alpha, dtype=x.dtype, device=x.device)
    if bool((alpha_t < 0).any()):
        raise ValueError(
            f"alpha must be >= 0 (fractional sums, alpha < 0, are not supported), got "
            f"{alpha_t.detach().cpu().tolist()}"
        )
    batch_shape = x.movedim(dim, -1).shape[:-1]
    try:
        torch.broadcast_shapes(batch_shape, alpha_t.shape)
    except RuntimeError:
        raise ValueError(
            f"alpha of shape {tuple(alpha_t.shape)} does not broadcast against x's non-time "
            f"dimensions {tuple(batch_shape)}"
        ) from None
    return _gl_difference(x, alpha_t, dim=dim, h=h, memory=memory, method=method)


def _gl_difference(
    x: Tensor,
    alpha: Tensor,
    *,
    dim: int = -1,
    h: float = 1.0,
    memory: int | None = None,
    method: str = "auto",
) -> Tensor:
    """Unchecked :func:`gl_difference` for inner loops; ``alpha`` must be a tensor."""
    xt = x.movedim(dim, -1)
    T = xt.shape[-1]
    n = T if memory is None else min(memory, T)
    if T == 0:
        return x.clone()
    alpha = alpha.to(dtype=x.dtype, device=x.device)
    w = _weights(alpha, n)
    if h != 1.0:
        w = w * torch.pow(torch.as_tensor(h, dtype=x.dtype, device=x.device), -alpha)[..., None]
    if method == "auto":
        method = "direct" if n <= _BLOCK and T >= _AUTO_DIRECT_MIN_T else "fft"
    out = _causal_conv_fft(xt, w) if method == "fft" else _causal_conv_direct(xt, w)
    return out.movedim(-1, dim)


def _alpha_tensor(
    alpha: float | Tensor, *, dtype: torch.dtype | None, device: torch.device | str | None
) -> Tensor:
    if isinstance(alpha, Tensor):
        check_floating(alpha, "alpha")
        check_finite(alpha, "alpha")
        return alpha if dtype is None else alpha.to(dtype=dtype, device=device)
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)):
        raise TypeError(
            f"alpha must be a float or a floating-point tensor, got {type(alpha).__name__}"
        )
    if not math.isfinite(alpha):
        raise ValueError(f"alpha must be finite, got {alpha}")
    return torch.tensor(float(alpha), dtype=dtype or torch.float64, device=device)


def _weights(alpha: Tensor, n: int) -> Tensor:
    # w_i = Π_{j=1..i} (j - 1 - α) / j: one cumulative product, so autograd gives dw/dα directly.
    if n == 0:
        return alpha.new_zeros((*alpha.shape, 0))
    j = torch.arange(1, n, dtype=alpha.dtype, device=alpha.device)
    factors = (j - 1 - alpha[..., None]) / j
    ones = torch.ones((*alpha.shape, 1), dtype=alpha.dtype, device=alpha.device)
    return torch.cat([ones, torch.cumprod(factors, dim=-1)], dim=-1)


@functools.lru_cache(maxsize=256)
def _next_fast_len(n: int) -> int:
    """Smallest 5-smooth integer >= n (sizes the FFT libraries transform fastest)."""
    best = 1 << max(n - 1, 0).bit_length()
    p5 = 1
    while p5 < best:
        p35 = p5
        while p35 < best:
            # Smallest power of two that lifts p35 to at least n.
            q = p35
            while q < n:
                q *= 2
            best = min(best, q)
            p35 *= 3
        p5 *= 5
    return best


def _causal_conv_fft(x: Tensor, w: Tensor) -> Tensor:
    """y[..., k] = Σ_{i<n} w[..., i] x[..., k-i] by a zero-padded (linear) real FFT."""
    T, n = x.shape[-1], w.shape[-1]
    nfft = _next_fast_len(T + n - 1)
    spectrum = torch.fft.rfft(x, n=nfft) * torch.fft.rfft(w, n=nfft)
    return torch.fft.irfft(spectrum, n=nfft)[..., :T]


def _series_inverse(a: Tensor, n: int) -> Tensor:
    """The first ``n`` coefficients of the power series 1 / a(z); ``a`` is ``(>= n,)``,
    ``a[0] != 0``.

    The first block of coefficients by substitution, then Newton's iteration
    h ← h - h·(a·h - 1), each product truncated to twice the coefficients already right, by
    zero-padded FFT products: O(n log n), where inverting the lower-triangular Toeplitz matrix
    of a by substitution is O(n²).
    """
    m = min(n, _BLOCK)
    lag = torch.arange(m, device=a.device)
    lag = lag[:, None] - lag[None, :]
    head = torch.where(lag >= 0, a[lag.clamp(min=0)], a.new_zeros(()))
    e0 = torch.nn.functional.pad(a.new_ones(1, 1), (0, 0, 0, m - 1))
    h = torch.linalg.solve_triangular(head, e0, upper=False)[:, 0]
    while m < n:
        m2 = min(2 * m, n)
        hp = torch.nn.functional.pad(h, (0, m2 - m))
        e = _causal_conv_fft(hp, a[..., :m2])  # a·h mod z^m2: 1 + O(z^m)
        e = e - torch.nn.functional.pad(torch.ones_like(e[..., :1]), (0, m2 - 1))
        h = hp - _causal_conv_fft(e, hp)
        m = m2
    return h


def _linear_recursion(g: Tensor, c: Tensor, past: Tensor) -> Tensor:
    """Run a linear recursion with the whole past in memory, by FFT products.

        x(t0 + i) = Σ_{d≥1} g(d) x(t0 + i - d) + c(i),   i = 0 … L-1,   x(j) = past(j) for j < t0

    (a fractional linear model's free run: g(d) = Σ_i θ_i w_{d-i}(α)). The same numbers as the
    lower-triangular Toeplitz solve of the L×L system after the past's share is moved to the
    right-hand side, in O((t0 + L) log(t0 + L)) time and O(t0 + L) memory, where that solve and
    its (L, t0 + L) coefficient matrix are O(L²) and O(L·(t0 + L)). Without gradients in mind.

    Args:
        g: ``(n,)``, ``n >= t0 + L``: the coefficients; ``g[0]`` is not used.
        c: ``(..., L)``: the forcing term.
        past: ``(..., t0)``: the known history.

    Returns:
        ``(..., L)``: x(t0) … x(t0 + L - 1).
    """
    t0, L = past.shape[-1], c.shape[-1]
    g = torch.cat([g.new_zeros(1), g[1 : t0 + L]])
    share = _causal_conv_fft(torch.nn.functional.pad(past, (0, L)), g)[..., t0:]
    h = _series_inverse(torch.cat([g.new_ones(1), -g[1:L]]), L)
    return _causal_conv_fft(c + share, h)


def _causal_conv_direct(x: Tensor, w: Tensor) -> Tensor:
    """The same causal convolution as a blocked lower-triangular Toeplitz product.

    Time is cut into blocks of B samples; the output block b is Σ_d T_d · x_block(b - d), where
    T_d is the B×B Toeplitz block of lags d·B + r - c. Only the ceil((n-1)/B) + 1 distinct blocks
    are built, so memory is O(n·B), never O(T²).
    """
    T, n = x.shape[-1], w.shape[-1]
    B = min(_BLOCK, T)
    n_blocks = -(-T // B)
    n_diag = min(-(-(n - 1) // B) + 1, n_blocks)
    pad = n_blocks * B - T
    batch_shape = torch.broadcast_shapes(x.shape[:-1], w.shape[:-1])
    xb = torch.nn.functional.pad(x, (0, pad)).reshape(*x.shape[:-1], n_blocks, B)

    r = torch.arange(B, device=x.device)
    lags = torch.arange(n_diag, device=x.device)[:, None, None] * B + r[:, None] - r[None, :]
    valid = (lags >= 0) & (lags < n)
    # Column c of block d multiplies input sample c, row r gives output sample r.
    blocks = w[..., lags.clamp(0, n - 1)] * valid.to(w.dtype)  # (..., n_diag, B, B)

    out = None
    for d in range(n_diag):
        # (..., n_blocks - d, B) @ (..., B, B)ᵀ: contributions of input blocks to output blocks.
        contrib = xb[..., : n_blocks - d, :] @ blocks[..., d, :, :].transpose(-1, -2)
        contrib = torch.nn.functional.pad(contrib, (0, 0, d, 0))
        out = contrib if out is None else out + contrib
    out = out.expand(*batch_shape, n_blocks, B) if out.shape[:-2] != batch_shape else out
    return out.reshape(*batch_shape, n_blocks * B)[..., :T]
