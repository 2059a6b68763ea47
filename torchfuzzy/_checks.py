"""Input checks shared by the public entry points: one message style, one policy.

Every public function validates its arguments once, here, and then calls unchecked internals, so
that the identification inner loop pays for no repeated checks.

Policy: a value of the wrong *type* (a float or bool where an int is due, a string where a number
is) raises ``TypeError``; a value of the right type outside its range or among no valid options
raises ``ValueError``. Messages say what was expected, what came, and, where it helps, what to do.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import torch
from torch import Tensor

from .distributed import all_max, all_min, all_sum

__all__ = [
    "as_btc",
    "as_io",
    "as_tensor",
    "check_finite",
    "check_floating",
    "check_int",
    "check_option",
    "check_real",
    "per_input",
]


def check_floating(x: Tensor, name: str) -> None:
    """Raise ``TypeError`` unless ``x`` is a real floating-point tensor."""
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.is_complex() or not x.is_floating_point():
        raise TypeError(
            f"{name} must be a real floating-point tensor (float32 or float64), got {x.dtype}; "
            f"convert it with {name}.double() or {name}.float()"
        )


def check_finite(x: Tensor, name: str) -> None:
    """Raise ``ValueError`` naming the first non-finite entry of ``x``."""
    bad = ~torch.isfinite(x)
    if bool(bad.any()):
        index = tuple(int(i) for i in torch.nonzero(bad)[0])
        value = x[index].item()
        n_bad = int(bad.sum())
        raise ValueError(
            f"{name} contains {n_bad} non-finite value(s) (NaN or Inf); the first is {value} at "
            f"index {index} of a tensor of shape {tuple(x.shape)}. Remove or interpolate them "
            "first."
        )


def as_tensor(x: object, name: str) -> Tensor:
    """Turn array-likes into tensors (numpy arrays keep their dtype; lists become float64)."""
    if isinstance(x, Tensor):
        return x
    try:
        t = torch.as_tensor(x)
    except (TypeError, ValueError, RuntimeError) as err:
        raise TypeError(f"{name} must be a tensor or array-like of numbers: {err}") from None
    if not (t.is_floating_point() or t.is_complex()) and isinstance(x, (list, tuple)):
        t = t.to(torch.float64)
    return t


def as_btc(x: object, name: str, *, channels: int | None = None) -> Tensor:
    """Promote a signal to ``(batch, time, channels)`` and check it.

    Shape:
        ``(time,)`` → ``(1, time, 1)``; ``(time, channels)`` → ``(1, time, channels)``;
        ``(batch, time, channels)`` is kept.

    Raises:
        TypeError: not a real floating-point tensor.
        ValueError: wrong number of dimensions or channels, or non-finite values.
    """
    t = as_tensor(x, name)
    check_floating(t, name)
    if t.ndim == 1:
        t = t[None, :, None]
    elif t.ndim == 2:
        t = t[None]
    elif t.ndim != 3:
        raise ValueError(
            f"{name} must have shape (time,), (time, channels) or (batch, time, channels), "
            f"got {t.ndim} dimensions {tuple(t.shape)}"
        )
    if channels is not None and t.shape[-1] != channels:
        raise ValueError(
            f"{name} must have {channels} channel(s) in its last dimension, got shape "
            f"{tuple(t.shape)}"
        )
    check_finite(t, name)
    return t


def as_io(u: object, y: object, *, u_name: str = "u", y_name: str = "y") -> tuple[Tensor, Tensor]:
    """Promote input and output signals with :func:`as_btc` and check they belong together.

    Raises:
        ValueError: different batch sizes or lengths, or an output with more than one channel.
    """
    u_t = as_btc(u, u_name)
    y_t = as_btc(y, y_name, channels=1)
    if u_t.shape[:2] != y_t.shape[:2]:
        raise ValueError(
            f"{u_name} and {y_name} must have the same batch size and length, got "
            f"{u_name} {tuple(u_t.shape)} and {y_name} {tuple(y_t.shape)} as "
            "(batch, time, channels)"
        )
    return u_t, y_t


# Magnitudes whose squares (normal equations, costs) stay normal float64 numbers, with room
# for sums over a million samples and the products of two signals.
_TINY, _HUGE = 1e-140, 1e140


def check_excitation(u: Tensor, y: Tensor) -> None:
    """Refuse training data that cannot identify anything, saying what to do: a signal that does
    not vary (a constant input has no effect to estimate, a constant output nothing to explain)
    or whose magnitude squares to under- or overflow in float64.

    ``u`` ``(batch, time, n_inputs)``, ``y`` ``(batch, time, 1)``, finite.

    Raises:
        ValueError: naming the signal (``input j``, counted from 1, or ``the output``).
    """
    if u.shape[1] < 2:
        raise ValueError(
            f"the training data have {u.shape[1]} sample(s): nothing to identify a dynamic model "
            "from; use a longer recording (the lags alone need a few samples more than the orders)"
        )
    names = [f"input {j + 1}" for j in range(u.shape[-1])]
    # Over every process's recordings in a sharded fit (the verdict must be the same on each).
    x = torch.cat([u, y], dim=-1).double().reshape(-1, u.shape[-1] + 1)
    tops, lows, highs = all_max(x.abs().amax(0)), all_min(x.amin(0)), all_max(x.amax(0))
    means = all_sum(torch.stack([x.sum(0), x.new_full((x.shape[1],), float(x.shape[0]))]))
    means = means[0] / means[1]
    for i, name in enumerate([*names, "the output"]):
        top, spread, mean = float(tops[i]), float(highs[i] - lows[i]), float(means[i])
        if top > _HUGE:
            raise ValueError(
                f"{name} has values up to {top:.3g}: squares that large overflow float64 in the "
                f"least-squares and cost computations; rescale it (the fit does not depend on "
                f"the units), e.g. divide it by its largest magnitude, {top:.3g}"
            )
        if top > 0 and top < _TINY and spread > 0:
            raise ValueError(
                f"{name} has values of at most {top:.3g}: squares that small underflow float64; "
                f"rescale it (the fit does not depend on the units), e.g. divide it by its "
                f"largest magnitude, {top:.3g}"
            )
        if spread <= 1e-12 * top or spread == 0.0:
            what = "has no effect to estimate" if name != "the output" else "has nothing to explain"
            raise ValueError(
                f"{name} does not vary on the training data (range {spread:.3g} around "
                f"{mean:.6g}): it {what}. "
                + (
                    "Leave that input out, or train on data where it is excited."
                    if name != "the output"
                    else "Check the column and the units, or use data where the output moves."
                )
            )


def check_int(value: Any, name: str, minimum: int, *, allow_none: bool = False) -> Any:
    """Return ``value`` if it is an int ``>= minimum`` (or ``None`` where allowed).

    Raises:
        TypeError: not an int (a bool is not an int here).
        ValueError: below ``minimum``.
    """
    if value is None and allow_none:
        return None
    expected = f"None or an int >= {minimum}" if allow_none else f"an int >= {minimum}"
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be {expected}, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be {expected}, got {value!r}")
    return value


def check_real(
    value: Any,
    name: str,
    *,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = True,
    hint: str = "",
) -> float:
    """Return ``float(value)`` if it is a real number in the interval (finite unless the
    interval is closed at infinity).

    Raises:
        TypeError: not a real number.
        ValueError: outside the interval; ``hint`` is appended to the message.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    v = float(value)
    ok = math.isfinite(v) or (high == math.inf and v == math.inf and not high_open)
    ok = ok and (v > low if low_open else v >= low) and (v < high if high_open else v <= high)
    if not ok:
        lb = "(" if low_open else "["
        rb = ")" if high_open else "]"
        raise ValueError(f"{name} must lie in {lb}{low}, {high}{rb}; got {value!r}.{hint}")
    return v


def check_option(value: str, options: Iterable[str], name: str) -> str:
    """Return ``value`` if it is one of ``options``, else raise a ``ValueError`` listing them."""
    options = tuple(options)
    if not isinstance(value, str) or value not in options:
        valid = ", ".join(repr(o) for o in options)
        raise ValueError(f"unknown {name} {value!r}; valid values are {valid}")
    return value


def per_input(
    value: int | Sequence[int], n_inputs: int, name: str, *, minimum: int
) -> tuple[int, ...]:
    """Broadcast an int (or check a sequence) to one non-negative integer per input channel."""
    if isinstance(value, bool):
        raise TypeError(f"{name} must be an int or a sequence of ints, got a bool")
    if isinstance(value, int):
        values: tuple[int, ...] = (value,) * n_inputs
    else:
        try:
            values = tuple(value)
        except TypeError:
            raise TypeError(f"{name} must be an int or a sequence of ints, got {value!r}") from None
        if len(values) != n_inputs:
            raise ValueError(
                f"{name} must have one entry per input ({n_inputs}), got {len(values)}: {value!r}"
            )
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int):
            raise TypeError(f"{name} entries must be ints, got {v!r}")
        if v < minimum:
            raise ValueError(f"{name} entries must be >= {minimum}, got {value!r}")
    return values
