"""The fractional regressor φ(k, α) of a MISO model (paper eqs 6–9, SPEC §2).

    φ(k, α) = [Δ^α y(k-1), …, Δ^α y(k-na),
               Δ^α u_1(k-nk_1), …, Δ^α u_1(k-nk_1-nb_1+1),  …,  Δ^α u_m(…)]

Identification re-evaluates φ every time α changes, so each channel is differenced once (one
batched GL call over ``[y, u_1, …, u_m]``) and the lags are then plain slices.

Shape:
    u ``(batch, time, n_inputs)``, y ``(batch, time, 1)``; 1-D and 2-D inputs are promoted.
    φ ``(batch, time - k0, n_regressors)`` and the target ``y[:, k0:]`` ``(batch, time - k0, 1)``,
    for k = k0 … time-1 with k0 = :func:`max_lag`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

from ._checks import as_io, per_input
from .functional import _alpha_tensor, _gl_difference

__all__ = [
    "fractional_regressor",
    "input_lag_products",
    "input_pairs",
    "lag_products",
    "lag_regressor",
    "max_lag",
    "output_pairs",
    "regressor_names",
]


def _orders(
    na: int, nb: int | Sequence[int], nk: int | Sequence[int], n_inputs: int
) -> tuple[int, tuple[int, ...], tuple[int, ...]]:
    (na_,) = per_input(na, 1, "na", minimum=0)
    nb_ = per_input(nb, n_inputs, "nb", minimum=0)
    nk_ = per_input(nk, n_inputs, "nk", minimum=0)
    if na_ + sum(nb_) == 0:
        raise ValueError("na and nb are all zero: the regressor would be empty")
    return na_, nb_, nk_


def max_lag(na: int, nb: int | Sequence[int], nk: int | Sequence[int] = 1) -> int:
    """The first time index k0 at which every lag of φ(k) refers to a sample k - i >= 0.

    With several inputs, ``nb`` and ``nk`` may be one int each or one per input.
    """
    sequences = [v for v in (nb, nk) if not isinstance(v, int)]
    n_inputs = len(sequences[0]) if sequences else 1
    return _k0(*_orders(na, nb, nk, n_inputs))


def _k0(na: int, nb: tuple[int, ...], nk: tuple[int, ...]) -> int:
    return max([na, *[k + b - 1 for b, k in zip(nb, nk) if b > 0]])


def regressor_names(
    na: int,
    nb: int | Sequence[int],
    nk: int | Sequence[int] = 1,
    *,
    n_inputs: int = 1,
    labels: Sequence[str] | None = None,
    products: bool = False,
    input_products: bool = False,
) -> list[str]:
    """Labels of φ's columns, e.g. ``["Δy(k-1)", …, "Δu1(k-1)", …]``, in φ's order.

    ``labels`` names the input channels (e.g. input features ``["u", "u^2"]``); their number
    sets ``n_inputs``. With ``products`` the output products follow (``"Δy(k-1)·Δy(k-2)"``),
    then with ``input_products`` the input lags' (``"Δu(k-1)·Δu(k-2)"``).
    """
    if labels is not None:
        n_inputs = len(labels)
    na_, nb_, nk_ = _orders(na, nb, nk, n_inputs)
    if labels is None:
        labels = ["u"] if n_inputs == 1 else [f"u{j}" for j in range(1, n_inputs + 1)]
    names = [f"Δy(k-{i})" for i in range(1, na_ + 1)]
    for label, b, k in zip(labels, nb_, nk_):
        names += [f"Δ{label}(k-{lag})" if lag else f"Δ{label}(k)" for lag in range(k, k + b)]
    lagged = names[na_:]
    names += [f"Δy(k-{i})·Δy(k-{j})" for i, j in output_pairs(na_, products)]
    return names + [f"{lagged[a]}·{lagged[b]}" for a, b in input_pairs(nb_, input_products)]


def output_pairs(na: int, products: bool = True) -> list[tuple[int, int]]:
    """The output lags ``(i, j)``, 1 <= i <= j <= na, whose product Δ^α y(k-i) Δ^α y(k-j) is a
    column of φ with output products, in φ's order (``[]`` without them)."""
    return [(i, j) for i in range(1, na + 1) for j in range(i, na + 1)] if products else []


def input_pairs(nb: Sequence[int], products: bool = True) -> list[tuple[int, int]]:
    """The input lags ``(a, b)``, a <= b, whose product is a column of φ with input products, as
    indices into φ's input columns (``nb`` lags per channel, one channel after the other): the
    pairs of each channel's own lags, in φ's order (``[]`` without them)."""
    if not products:
        return []
    out, start = [], 0
    for n in nb:
        out += [(start + a, start + b) for a in range(n) for b in range(a, n)]
        start += n
    return out


def input_lag_products(phi_u: Tensor, nb: Sequence[int]) -> Tensor:
    """The products of φ's input columns ``phi_u`` (``(..., Σ nb)``) in :func:`input_pairs`'
    order, ``(..., Σ nb (nb + 1) / 2)``: functions of the input alone, so they never feed back
    (the academic example's other reading, (Δ^α u)², is such a term)."""
    pairs = input_pairs(nb)
    a, b = zip(*pairs) if pairs else ((), ())
    return phi_u[..., list(a)] * phi_u[..., list(b)]


def lag_products(phi: Tensor, na: int) -> Tensor:
    """The products of φ's output lags (its first ``na`` columns) in :func:`output_pairs`' order,
    ``(..., na (na + 1) / 2)``: a bilinear feedback, which the paper's linear consequents lack
    (its academic example has a Δ^α y(k-2) Δ^α y(k-1) term)."""
    i, j = zip(*output_pairs(na)) if na else ((), ())
    return phi[..., [a - 1 for a in i]] * phi[..., [b - 1 for b in j]]


def lag_regressor(
    dy: Tensor, du: Tensor, na: int, nb: int | Sequence[int], nk: int | Sequence[int] = 1
) -> Tensor:
    """Stack the lags of already-differenced signals into φ (no checks: an inner-loop helper).

    Args:
        dy: Δ^α y, ``(batch, time, 1)``.
        du: Δ^α u, ``(batch, time, n_inputs)``.
        na, nb, nk: output lags, input lags and input delays (ints, or one per input).

    Returns:
        φ of shape ``(batch, time - k0, na + Σ nb)``.
    """
    n_inputs = du.shape[-1]
    na_, nb_, nk_ = _orders(na, nb, nk, n_inputs)
    T = dy.shape[1]
    k0 = _k0(na_, nb_, nk_)
    columns = [dy[:, k0 - i : T - i, 0] for i in range(1, na_ + 1)]
    for j, (b, k) in enumerate(zip(nb_, nk_)):
        columns += [du[:, k0 - lag : T - lag, j] for lag in range(k, k + b)]
    return torch.stack(columns, dim=-1)


def fractional_regressor(
    u: Tensor,
    y: Tensor,
    alpha: float | Tensor,
    na: int,
    nb: int | Sequence[int],
    nk: int | Sequence[int] = 1,
    *,
    h: float = 1.0,
    memory: int | None = None,
) -> tuple[Tensor, Tensor]:
    """φ(k, α) and the aligned target y(k), k = k0 … T-1 (SPEC §2).

    Args:
        u: input(s), ``(batch, time, n_inputs)``, ``(time, n_inputs)`` or ``(time,)``.
        y: measured output, ``(batch, time, 1)``, ``(time, 1)`` or ``(time,)``.
        alpha: the commensurate order α >= 0 (a float or a 0-d tensor; differentiable), or
            separate orders ``(α_y, α_u1, …)``, ``1 + n_inputs`` of them (a sequence or a 1-D
            tensor): Δ^{α_y} of the output's lags, Δ^{α_j} of input j's.
        na: number of output lags.
        nb: number of lags of each input (int or one per input).
        nk: delay of each input (default 1; int or one per input).
        h: sampling time.
        memory: short-memory window of the GL sums (``None``: the whole past).

    Returns:
        ``(phi, target)`` of shapes ``(batch, T - k0, na + Σ nb)`` and ``(batch, T - k0, 1)``.

    Raises:
        TypeError: non-floating data or non-integer orders.
        ValueError: mismatched u/y batch or length, NaN/Inf in the data, negative orders,
            α < 0, or a sequence too short for the lags.
    """
    u, y = as_io(u, y)
    na_, nb_, nk_ = _orders(na, nb, nk, u.shape[-1])
    k0 = _k0(na_, nb_, nk_)
    T = y.shape[1]
    if T <= k0:
        raise ValueError(
            f"the data have {T} samples but the lags (na={na}, nb={nb}, nk={nk}) need more than "
            f"{k0}; supply a longer sequence or smaller orders"
        )
    if isinstance(alpha, Sequence):
        alpha = torch.tensor([float(a) for a in alpha], dtype=y.dtype, device=y.device)
    alpha_t = _alpha_tensor(alpha, dtype=y.dtype, device=y.device)
    channels = 1 + u.shape[-1]
    if alpha_t.ndim != 0 and tuple(alpha_t.shape) != (channels,):
        raise ValueError(
            f"alpha must be a scalar (the commensurate order) or {channels} orders (the output's, "
            f"then one per input), got shape {tuple(alpha_t.shape)}"
        )
    if bool((alpha_t < 0).any()):
        raise ValueError(f"alpha must be >= 0, got {alpha_t.tolist()}")
    u = u.to(y.dtype)
    d = _gl_difference(torch.cat([y, u], dim=-1), alpha_t, dim=1, h=h, memory=memory)
    phi = lag_regressor(d[..., :1], d[..., 1:], na_, nb_, nk_)
    return phi, y[:, k0:]
