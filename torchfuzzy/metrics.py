"""Accuracy metrics of SPEC §5: MSE (the paper's J), RMSE, fit % and the error range.

All take the measured ``y`` and the model's ``y_hat`` of one shape (any), and return 0-d tensors
that stay differentiable, except :func:`report`, which returns plain floats (or ``None`` with a
``reason``) for JSON.
"""

from __future__ import annotations

import math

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


def report(y: Tensor, y_hat: Tensor) -> dict[str, float | list[float] | str | None]:
    """All metrics as plain floats: ``mse``, ``rmse``, ``fit``, ``error_range``.

    They are computed on the signals scaled by a power of two, so values far from 1 (1e-310,
    1e300) neither underflow nor overflow on the way. A metric that is still not a finite float
    is ``None``, and ``reason`` says why: JSON readers never meet NaN or Infinity.
    """
    y, y_hat = y.detach(), y_hat.detach()
    e = _residual(y, y_hat)
    bad = int((~(torch.isfinite(y) & torch.isfinite(y_hat))).sum())
    if bad:
        return {
            "mse": None,
            "rmse": None,
            "fit": None,
            "error_range": None,
            "reason": f"{bad} of {e.numel()} samples are NaN or infinite (measured or estimated), "
            "so no metric is defined",
        }
    # A power of two near the peak: dividing by it is exact, and squares stay inside float64.
    peak = float(torch.maximum(y.abs().max(), y_hat.abs().max()))
    scale = math.ldexp(1.0, math.frexp(peak)[1] - 1) if peak > 0 else 1.0
    ys, es = y / scale, y / scale - y_hat / scale
    ms = float(es.square().mean())
    spread = float(torch.linalg.vector_norm(ys - ys.mean()))
    lo, hi = float(es.min()) * scale, float(es.max()) * scale
    mse_value, rmse_value = ms * scale * scale, math.sqrt(ms) * scale
    out: dict[str, float | list[float] | str | None] = {
        "mse": mse_value,
        "rmse": rmse_value,
        "fit": 100.0 * (1.0 - float(torch.linalg.vector_norm(es)) / spread) if spread else None,
        "error_range": [lo, hi] if math.isfinite(lo) and math.isfinite(hi) else None,
    }
    reasons = []
    if out["fit"] is None:
        reasons.append("fit % is undefined: the measured output is constant here")
    if not math.isfinite(rmse_value):
        out["mse"] = out["rmse"] = None
        reasons.append("the MSE and RMSE overflow float64")
    elif not math.isfinite(mse_value) or (mse_value == 0.0 and ms > 0.0):
        out["mse"] = None
        reasons.append("the MSE is beyond float64's range (rmse gives the size of the error)")
    if out["error_range"] is None:
        reasons.append("the error range overflows float64")
    if reasons:
        out["reason"] = "; ".join(reasons)
    return out
