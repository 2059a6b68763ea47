"""Accuracy metrics of SPEC §5: MSE (the paper's J), RMSE, fit % and the error range.

All take the measured ``y`` and the model's ``y_hat`` of one shape (any), and return 0-d tensors
that stay differentiable, except :func:`report`, which returns plain floats for JSON.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["error_range", "fit_percent", "mse", "report", "rmse"]


def _residual(y: Tensor, y_hat: Tensor) -> Tensor:
    if y.shape != y_hat.shape:
        raise ValueError(
            f"y and y_hat must have the same shape, got {tuple(y.shape)} and {tuple(y_hat.shape)}"
        )
    if y.numel() == 0:
        raise ValueError("y is empty: metrics need at least one sample")
    return y - y_hat


def mse(y: Tensor, y_hat: Tensor) -> Tensor:
    """Mean squared error (1/K) Σ ε²(k) (paper eq 21)."""
    return _residual(y, y_hat).square().mean()


def rmse(y: Tensor, y_hat: Tensor) -> Tensor:
    """Root mean squared error."""
    return mse(y, y_hat).sqrt()


def fit_percent(y: Tensor, y_hat: Tensor) -> Tensor:
    """Normalised fit 100·(1 - ‖y - ŷ‖ / ‖y - mean(y)‖), as MATLAB's ``compare`` reports.

    100 is a perfect model, 0 is no better than the mean, and it is negative for worse.
    """
    e = _residual(y, y_hat)
    return 100.0 * (1.0 - torch.linalg.vector_norm(e) / torch.linalg.vector_norm(y - y.mean()))


def error_range(y: Tensor, y_hat: Tensor) -> tuple[Tensor, Tensor]:
    """(min, max) of the error y - ŷ (the paper's Table 4)."""
    e = _residual(y, y_hat)
    return e.min(), e.max()


def report(y: Tensor, y_hat: Tensor) -> dict[str, float | list[float]]:
    """All metrics as plain floats: ``mse``, ``rmse``, ``fit``, ``error_range``."""
    y, y_hat = y.detach(), y_hat.detach()
    lo, hi = error_range(y, y_hat)
    return {
        "mse": float(mse(y, y_hat)),
        "rmse": float(rmse(y, y_hat)),
        "fit": float(fit_percent(y, y_hat)),
        "error_range": [float(lo), float(hi)],
    }
