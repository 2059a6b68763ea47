"""Smooth bijections from unconstrained raw parameters to constrained values (GPyTorch style).

A module stores ``raw_x`` as the ``nn.Parameter`` and exposes ``x = constraint.transform(raw_x)``
as a property; its setter applies ``inverse_transform``. Optimisers, Levenberg–Marquardt steps and
autograd all act on the raw value, so the constraint can never be violated.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = ["Interval", "Positive"]


class Interval:
    """The open interval (lower, upper) through a scaled sigmoid.

    Args:
        lower, upper: finite bounds with lower < upper.

    Raises:
        ValueError: non-finite or unordered bounds.
    """

    def __init__(self, lower: float, upper: float) -> None:
        lower, upper = float(lower), float(upper)
        if not (math.isfinite(lower) and math.isfinite(upper) and lower < upper):
            raise ValueError(f"bounds must be finite with lower < upper, got ({lower}, {upper})")
        self.lower = lower
        self.upper = upper

    def transform(self, raw: Tensor) -> Tensor:
        return self.lower + (self.upper - self.lower) * torch.sigmoid(raw)

    def inverse_transform(self, value: Tensor) -> Tensor:
        """Raw value for ``value``, which must lie strictly inside the interval.

        Raises:
            ValueError: ``value`` is on or outside a bound.
        """
        if not bool(((value > self.lower) & (value < self.upper)).all()):
            raise ValueError(
                f"value must lie strictly inside ({self.lower}, {self.upper}), got "
                f"{value.detach().cpu().tolist()}"
            )
        p = (value - self.lower) / (self.upper - self.lower)
        return torch.logit(p)

    def __repr__(self) -> str:
        return f"Interval({self.lower}, {self.upper})"


class Positive:
    """(0, ∞) through exp, so the raw value is the logarithm (log-widths for LM steps)."""

    def transform(self, raw: Tensor) -> Tensor:
        return torch.exp(raw)

    def inverse_transform(self, value: Tensor) -> Tensor:
        """Raw value for ``value``, which must be positive and finite.

        Raises:
            ValueError: ``value`` is not positive and finite.
        """
        if not bool(((value > 0) & torch.isfinite(value)).all()):
            raise ValueError(
                f"value must be positive and finite, got {value.detach().cpu().tolist()}"
            )
        return torch.log(value)

    def __repr__(self) -> str:
        return "Positive()"
