"""The free run (parallel model) of a :class:`~torchfuzzy.model.FractionalTSModel` (SPEC §2).

φ(k) is built from the model's own past outputs: each new ŷ(k) enters

    Δ^α ŷ(k) = h^(-α) Σ_{j=0..k} w_j ŷ(k-j)

over the whole past, the measured warm-up included (long memory). The input part of φ is known
for the whole horizon and computed up front; only the ``na`` output lags are fed back. With them
written λ(k) = [Δ^α ŷ(k-1), …, Δ^α ŷ(k-na)], one step is a single small matmul: the log-memberships
are a quadratic in λ (eq 10 expanded, :func:`~torchfuzzy.scheduler._log_memberships_quadratic`) and
the local outputs are linear in it (eq 9), with output products also in its products λ_i λ_j, so

    [log μ_1 … log μ_n | y_1 … y_n](k) = offset(k) + x(λ(k)) @ step_matrix,
    ŷ(k) = softmax(log μ(k)) · y(k)                                                  (eqs 10–13)

where x holds each lag's square (and, with products, its products with the older lags) and the
lag itself (:func:`_step_terms`).

Time is cut into blocks of L steps: the far past's contribution to a whole block is one
zero-padded FFT convolution, the in-block history a running sum, so a step costs O(L), not O(k).
The loop runs in :func:`torchfuzzy._recursion.recursion`, whose backward and forward-mode rules
are the adjoint and tangent recursions (a few ops per step instead of autograd's record of every
step); under ``torch.compile``/``torch.export`` the traceable loop of this module runs instead, to
the same values.

:func:`free_run` is the unchecked kernel behind :meth:`FractionalTSModel.simulate`, the free-run
residual of the identification and :class:`~torchfuzzy.export.FreeRunSimulator`.

Shape:
    u ``(batch, horizon, n_inputs)``, warm-up ``y_init`` ``(batch, T0, 1)`` and ``u_init``
    ``(batch, T0, n_inputs)`` with T0 >= ``max_lag``; ŷ ``(batch, horizon, 1)``, aligned with ``u``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from ._recursion import default_block, recursion
from .functional import _next_fast_len
from .regressors import lag_regressor, output_pairs
from .scheduler import _log_memberships, _log_memberships_quadratic

if TYPE_CHECKING:
    from .consequent import TSConsequent
    from .model import FractionalTSModel
    from .scheduler import GaussianScheduler

__all__ = ["SimulationDivergedError", "free_run"]


class SimulationDivergedError(RuntimeError):
    """A free-run simulation left the plausible output range or became non-finite.

    Attributes:
        step: index into the simulated horizon (0 = the first sample after the warm-up).
        experiment: batch index of the first offending experiment at that step.
        value: the offending output ŷ.
        bound: the bound on |ŷ - centre of the training range| (``inf`` if only non-finite
            values were checked).
    """

    def __init__(self, step: int, experiment: int, value: float, bound: float) -> None:
        self.step = step
        self.experiment = experiment
        self.value = value
        self.bound = bound
        what = "became non-finite" if not math.isfinite(value) else "left the bound"
        super().__init__(
            f"simulation diverged at step {step} of experiment {experiment}: ŷ = {value!r} "
            f"{what} (|ŷ - centre of the training output range| <= {bound:g}). The model is "
            "unstable on this input; check α, the consequents, or raise divergence_factor."
        )


# simulate's default: ŷ may leave the training output range's centre by 100 half-widths.
DIVERGENCE_FACTOR = 100.0


def free_run(
    model: FractionalTSModel,
    u: Tensor,
    *,
    y_init: Tensor,
    u_init: Tensor,
    divergence_factor: float | None = DIVERGENCE_FACTOR,
    block_size: int | None = None,
    check: bool = True,
) -> Tensor:
    """Free-run simulation without input checks: :meth:`FractionalTSModel.simulate`'s kernel.

    The inputs are trusted (validate them first, as ``simulate`` does): tensors
    ``(batch, time, channels)`` of one floating dtype on the model's device, one warm-up per
    experiment of at least ``max_lag`` samples (zeros for a start at rest), no NaN/Inf.

    Args:
        model: a model with rules.
        u: future inputs ``(batch, horizon, n_inputs)``.
        y_init, u_init: the warm-up, measured history just before ``u``; the GL sums start at
            its first sample.
        divergence_factor: report divergence when |ŷ - c| > factor · max(r, tiny), c and r the
            centre and half-width of the model's ``y_range``; ``None`` (or an unknown range)
            checks for non-finite outputs only.
        block_size: steps per block (default: about √(T0 + horizon), at least 32).
        check: test each block for divergence. ``False`` leaves the test out: its Python-side
            ``bool()`` can be traced neither by ``torch.export`` nor into a compiled graph, and a
            diverging run then returns large or non-finite values.

    Returns:
        ŷ ``(batch, horizon, 1)``, differentiable with respect to the model's parameters, ``u``
        and the warm-up.

    Raises:
        SimulationDivergedError: with ``check``, ŷ became non-finite or left the bound (step and
            experiment reported; tested once per block).
        NotFittedError: the model has no rules.
    """
    scheduler, consequent = model._require_rules()
    batch, horizon, _ = u.shape
    if horizon == 0:
        return u.new_zeros(batch, 0, 1)
    weights = _gl_weights(model, y_init.shape[1] + horizon, u.dtype)
    phi_u = _input_regressors(model, u, u_init)
    step_matrix, offset = _step_terms(model, scheduler, consequent, phi_u)
    bound = _divergence_bound(model.y_range, divergence_factor) if check else None
    if model.na and _RECURSION and not torch.compiler.is_compiling():
        return _recursion_run(
            offset, step_matrix, y_init, weights, scheduler.n_rules, block_size, bound
        )
    return _block_loop(
        offset,
        step_matrix,
        y_init,
        weights,
        n_rules=scheduler.n_rules,
        na=model.na,
        block_size=block_size,
        bound=bound,
    )


# False runs the traceable loop everywhere: for benchmarks that time the kernel against it.
_RECURSION = True


def _recursion_run(
    offset: Tensor,
    step_matrix: Tensor,
    y_init: Tensor,
    weights: Tensor,
    n_rules: int,
    block_size: int | None,
    bound: tuple[float, float] | None,
) -> Tensor:
    """The feedback loop as :func:`~torchfuzzy._recursion.recursion`, whose backward and
    forward-mode rules are the adjoint and tangent recursions (not autograd's record of every
    step); ``step_matrix`` ``(na, P + 1, 2n)`` as :func:`_step_terms` gives it."""
    na, width, _ = step_matrix.shape
    T0 = y_init.shape[1]
    on_block = None
    if bound is not None:

        def on_block(y_blk: Tensor, first: int) -> None:
            _raise_if_diverged(y_blk, first, *bound)

    y = recursion(
        offset,
        step_matrix.reshape(na * width, -1),
        y_init[..., 0],
        weights,
        n_rules,
        block_size or default_block(weights.shape[0]),
        on_block,
        slots=width - 1,
    )
    return y[:, T0:, None]


def _gl_weights(model: FractionalTSModel, n: int, dtype: torch.dtype) -> Tensor:
    """The first ``n`` GL weights of the output channel, h^(-α) included, ``(n,)``; the
    short-memory window zeroes the tail."""
    weights = model.gl.weights(n, channel=0).to(dtype)
    if model.gl.memory is not None:
        weights = weights * (torch.arange(n, device=weights.device) < model.gl.memory).to(dtype)
    return weights


def _input_regressors(model: FractionalTSModel, u: Tensor, u_init: Tensor) -> Tensor:
    """The input columns of φ(k) for every simulated step, ``(batch, horizon, Σ nb)``."""
    du = model.gl.difference(model._lift(torch.cat([u_init, u], dim=1)), slice(1, None))
    phi = lag_regressor(
        du.new_zeros(*du.shape[:2], 1), du, model.na, model._channel_nb, model._channel_nk
    )
    return phi[:, u_init.shape[1] - model.max_lag :, model.na :]


def _step_terms(
    model: FractionalTSModel,
    scheduler: GaussianScheduler,
    consequent: TSConsequent,
    phi_u: Tensor,
) -> tuple[Tensor, Tensor]:
    """One step as an affine map of the fed-back lags and their products:
    ``(step_matrix, offset)``.

    ``[logits | local outputs](k) = offset(k) + x(k) @ step_matrix`` (module docstring), with
    ``offset`` ``(batch, horizon, 2 n)`` and ``step_matrix`` ``(na, P + 1, 2 n)`` in the
    recursion's window order: entry q holds the lag λ_i = Δ^α ŷ(k-i), i = na - q, as the rows of
    λ_i λ_i, λ_i λ_{i+1}, …, λ_i λ_{i+P-1} and λ_i (:mod:`torchfuzzy._recursion`). The square
    carries the memberships' quadratic and, with output products, its consequent; the other
    products (P = na) only their consequents, zero past the last lag.
    """
    na, n = model.na, scheduler.n_rules
    slots = _slots(model)
    logit_u, quad, lin, const = _membership_terms(model, scheduler, phi_u)
    theta = consequent.theta.to(phi_u.dtype)
    y_u = phi_u @ theta[:, na : model.n_lagged].T
    if model.input_products:  # functions of the input alone: part of the forcing
        q = theta[:, model._product_slices()[1]]
        y_u = y_u + model._input_products(phi_u) @ q.T
    if model.bias:
        y_u = y_u + theta[:, -1]
    window = torch.arange(na - 1, -1, -1, device=phi_u.device)  # oldest lag first
    # memberships: the squares' quadratic and the lags' linear part; no product enters them
    logits = torch.cat(
        [quad.T[window, None], phi_u.new_zeros(na, slots - 1, n), lin.T[window, None]], dim=1
    )
    # local outputs: each product's θ column (the appended zero column where there is none),
    # then the lag's own
    padded = torch.cat([theta, theta.new_zeros(n, 1)], dim=1)
    local = torch.cat(
        [padded[:, _product_columns(model, slots, phi_u.device)].permute(1, 2, 0),
         theta[:, :na].T[window, None]],
        dim=1,
    )
    return torch.cat([logits, local], dim=-1), torch.cat([logit_u + const, y_u], dim=-1)


def _product_columns(model: FractionalTSModel, slots: int, device: torch.device) -> Tensor:
    """``(na, P)`` θ columns of the products λ_i λ_{i+m} in window order (q holds lag na - q),
    ``n_regressors + bias`` (past θ's last column) where there is no such product."""
    none = model.n_regressors + int(model.bias)
    column = {pair: model.n_lagged + c for c, pair in enumerate(
        output_pairs(model.na, model.output_products))}
    return torch.tensor(
        [[column.get((model.na - q, model.na - q + m), none) for m in range(slots)]
         for q in range(model.na)],
        dtype=torch.long, device=device,
    ).reshape(model.na, slots)


def _slots(model: FractionalTSModel) -> int:
    """P of the recursion's z(j): the products of a fed-back lag with the ones after it that
    enter a step (1: its square only, for the memberships)."""
    return model.na if model.output_products and model.na else 1


def _membership_terms(
    model: FractionalTSModel, scheduler: GaussianScheduler, phi_u: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Eq 10 in raw φ units, split by where the antecedent columns come from.

    log μ_l(k) = logit_u(k)_l + const_l + Σ_i quad_li λ_i(k)² + Σ_i lin_li λ_i(k): the input
    columns are known up front and keep the difference form (no cancellation near a centre); the
    output columns change every step and take the quadratic form, so that the step's one matmul
    yields them.

    Returns:
        ``(logit_u, quad, lin, const)``: ``(batch, horizon, n)``, ``(n, na)``, ``(n, na)``,
        ``(n,)``.
    """
    dtype, na, n = phi_u.dtype, model.na, scheduler.n_rules
    mean, std = model.z_mean.to(dtype), model.z_std.to(dtype)
    centers, widths = scheduler.centers.to(dtype), scheduler.widths.to(dtype)
    if widths.ndim == 1:  # one width per rule, the same in every dimension
        widths = widths[:, None].expand(n, model.n_antecedents)
    ant = list(model.antecedent)
    pos_y = [p for p, i in enumerate(ant) if i < na]
    pos_u = [p for p, i in enumerate(ant) if i >= na]
    logit_u = phi_u.new_zeros(*phi_u.shape[:2], n)
    if pos_u:
        z_u = (phi_u[..., [ant[p] - na for p in pos_u]] - mean[pos_u]) / std[pos_u]
        logit_u = _log_memberships(z_u, centers[:, pos_u], widths[:, pos_u])
    if not pos_y:
        return logit_u, phi_u.new_zeros(n, na), phi_u.new_zeros(n, na), phi_u.new_zeros(n)
    # to_lags[p, i] = 1 where antecedent column pos_y[p] is the lag Δŷ(k-1-i).
    to_lags = torch.zeros(len(pos_y), na, dtype=dtype, device=phi_u.device)
    to_lags[torch.arange(len(pos_y)), torch.tensor([ant[p] for p in pos_y])] = 1.0
    quad, lin, const = _log_memberships_quadratic(
        centers[:, pos_y], widths[:, pos_y], mean[pos_y], std[pos_y]
    )
    return logit_u, quad @ to_lags, lin @ to_lags, const


def _divergence_bound(y_range: Tensor, factor: float | None) -> tuple[float, float]:
    """``(centre, bound)``: ŷ is plausible while |ŷ - centre| <= bound, relative to the training
    output range; ``bound = inf`` (non-finite outputs only) without a factor or a known range."""
    y_lo, y_hi = y_range[0].item(), y_range[1].item()
    if factor is None or not (math.isfinite(y_lo) and math.isfinite(y_hi)):
        return 0.0, math.inf
    centre = 0.5 * (y_lo + y_hi)
    return centre, factor * max(0.5 * (y_hi - y_lo), abs(centre) * 1e-6, 1e-12)


def _block_loop(
    offset: Tensor,
    step_matrix: Tensor,
    y_init: Tensor,
    weights: Tensor,
    *,
    n_rules: int,
    na: int,
    block_size: int | None,
    bound: tuple[float, float] | None,
) -> Tensor:
    """Run the recursion block by block; ``bound`` (centre, bound), or ``None`` for no test."""
    T0, N = y_init.shape[1], weights.shape[0]
    L = block_size or max(32, math.isqrt(N))
    # The FFT products below are circular convolutions of length nfft; the wrap leaves alone
    # what is read if nfft >= N + L (a block [start, start + L)) and nfft >= N + na - 1 (the
    # warm-up's last na differences, which a block shorter than na - 1 would not protect).
    nfft = _next_fast_len(N + max(L, na - 1))
    w_hat = torch.fft.rfft(weights, n=nfft)

    # Warm-up: measured y and its differences. Newest first: lags[i] = Δŷ(k-1-i), each (B,);
    # kept as a list so each step adds one entry instead of re-slicing a tensor (the per-step op
    # count is the cost).
    hist = y_init[..., 0]
    lags: list[Tensor] = []
    if na:
        dy_w = torch.fft.irfft(torch.fft.rfft(hist, n=nfft) * w_hat, n=nfft)[:, :T0]
        lags = list(dy_w[:, T0 - na :].flip(1).unbind(1))
    w0 = weights[0]
    in_block = _in_block_columns(weights, L)

    outputs = []
    for start in range(T0, N, L):
        stop = min(start + L, N)
        rows = offset[:, start - T0 : stop - T0].unbind(1)
        if na:
            # Far past: Σ_{j<start} w_{k-j} ŷ(j) for the whole block by one FFT product.
            far_past = torch.fft.irfft(torch.fft.rfft(hist, n=nfft) * w_hat, n=nfft)[
                :, start : start + L
            ].T  # (L, B)
            y_blk, lags = _feedback_steps(rows, far_past, lags, step_matrix, in_block, w0, n_rules)
        else:  # no output lags: no feedback, one vectorised step for the block
            logit, y_loc = torch.stack(rows, dim=1).split(n_rules, dim=-1)
            y_blk = (torch.softmax(logit, dim=-1) * y_loc).sum(-1)
        if bound is not None:
            _raise_if_diverged(y_blk, start - T0, *bound)
        outputs.append(y_blk)
        hist = torch.cat([hist, y_blk], dim=1)
    return torch.cat(outputs, dim=1)[..., None]


def _in_block_columns(weights: Tensor, L: int) -> tuple[Tensor, ...]:
    """In-block Toeplitz columns: ŷ produced at local step t adds w_{i-t} ŷ to the history of
    every later step i of the block. Entry t is ``(L, 1)``."""
    idx = torch.arange(L, device=weights.device)
    lag_idx = idx[:, None] - idx[None, :]  # [i, t] = i - t
    cols = torch.where(
        lag_idx > 0, weights[lag_idx.clamp(0, weights.shape[0] - 1)], weights.new_zeros(())
    )
    return cols.T[..., None].unbind(0)


def _feedback_steps(
    rows: tuple[Tensor, ...],
    far_past: Tensor,
    lags: list[Tensor],
    step_matrix: Tensor,
    in_block: tuple[Tensor, ...],
    w0: Tensor,
    n_rules: int,
) -> tuple[Tensor, list[Tensor]]:
    """The steps of one block: ``(ŷ of the block (B, len(rows)), lags)``."""
    na, width, _ = step_matrix.shape
    flat = step_matrix.reshape(na * width, -1)
    block = []
    for t, row in enumerate(rows):
        out = torch.addmm(row, _window(lags, width - 1), flat)
        y_k = torch.linalg.vecdot(torch.softmax(out[:, :n_rules], dim=1), out[:, n_rules:])
        block.append(y_k)
        dy_k = torch.addcmul(far_past[t], y_k, w0)  # Δŷ(k) = w_0 ŷ(k) + its history
        lags = [dy_k, *lags[:-1]]
        far_past = torch.addcmul(far_past, in_block[t], y_k)
    return torch.stack(block, dim=1), lags


def _window(lags: list[Tensor], slots: int) -> Tensor:
    """x(k) of the recursion from the lags (newest first): per lag, oldest first, its products
    with itself and the ``slots - 1`` older ones (zero past the last), then the lag itself."""
    na, zero = len(lags), torch.zeros_like(lags[0])
    columns = []
    for i in range(na - 1, -1, -1):
        columns += [lags[i] * lags[i + m] if i + m < na else zero for m in range(slots)]
        columns.append(lags[i])
    return torch.stack(columns, dim=1)


def _out_of_bound(y: Tensor, centre: float, bound: float) -> Tensor:
    """Where ŷ diverged, elementwise: non-finite, or farther than ``bound`` from ``centre``
    (:func:`_divergence_bound`)."""
    bad = ~torch.isfinite(y)
    if math.isfinite(bound):
        bad |= (y - centre).abs() > bound
    return bad


def _raise_if_diverged(y_blk: Tensor, offset: int, centre: float, bound: float) -> None:
    with torch.no_grad():
        bad = _out_of_bound(y_blk, centre, bound)
        if not bool(bad.any()):
            return
        t_bad = bad.any(0).nonzero()[0, 0]
        b_bad = bad[:, t_bad].nonzero()[0, 0]
        raise SimulationDivergedError(
            int(t_bad) + offset, int(b_bad), float(y_blk[b_bad, t_bad]), bound
        )
