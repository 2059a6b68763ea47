"""Metrics of SPEC §5 against hand-computed values."""

from __future__ import annotations

import pytest
import torch

from torchfuzzy import error_range, fit_percent, mse, report, rmse


def test_values():
    y = torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=torch.float64)
    y_hat = torch.tensor([1.0, 2.5, 2.0, 4.0], dtype=torch.float64)
    assert mse(y, y_hat).item() == pytest.approx((0.25 + 1.0) / 4)
    assert rmse(y, y_hat).item() == pytest.approx(((0.25 + 1.0) / 4) ** 0.5)
    # ‖e‖ = sqrt(1.25), ‖y - mean‖ = sqrt(5)
    assert fit_percent(y, y_hat).item() == pytest.approx(100 * (1 - (1.25 / 5) ** 0.5))
    lo, hi = error_range(y, y_hat)
    assert (lo.item(), hi.item()) == (-0.5, 1.0)
    assert fit_percent(y, y).item() == 100.0
    assert fit_percent(y, torch.full_like(y, 2.5)).item() == pytest.approx(0.0)
    r = report(y, y_hat)
    assert set(r) == {"mse", "rmse", "fit", "error_range"} and r["error_range"] == [-0.5, 1.0]


def test_differentiable_and_errors():
    y = torch.randn(10, dtype=torch.float64)
    y_hat = torch.randn(10, dtype=torch.float64, requires_grad=True)
    mse(y, y_hat).backward()
    assert y_hat.grad is not None
    with pytest.raises(ValueError, match="same shape"):
        mse(y, y_hat[:5])
    with pytest.raises(ValueError, match="empty"):
        mse(y[:0], y[:0])


def test_report_scales_far_from_one_and_says_why_a_metric_is_missing():
    y = torch.tensor([1.0, 2.0, 3.0, 4.0], dtype=torch.float64)
    y_hat = torch.tensor([1.0, 2.5, 2.0, 4.0], dtype=torch.float64)
    exact = report(y, y_hat)
    for scale in (1e-310, 1e-200, 1e200):
        r = report(y * scale, y_hat * scale)
        # fit % does not depend on units; the RMSE scales; the MSE (1e-620, 1e400) cannot exist
        assert r["fit"] == pytest.approx(exact["fit"], rel=1e-9)
        assert r["rmse"] == pytest.approx(exact["rmse"] * scale, rel=1e-9)
        assert r["error_range"] == pytest.approx([-0.5 * scale, 1.0 * scale], rel=1e-9)
        assert r["mse"] is None and "beyond float64" in r["reason"]
    r = report(torch.ones(4, dtype=torch.float64), y_hat)
    assert r["fit"] is None and "constant" in r["reason"] and r["mse"] == pytest.approx(3.0625)
    r = report(y, torch.tensor([1.0, float("nan"), float("inf"), 4.0], dtype=torch.float64))
    assert {k: r[k] for k in ("mse", "rmse", "fit", "error_range")} == dict.fromkeys(
        ("mse", "rmse", "fit", "error_range"))
    assert r["reason"].startswith("2 of 4 samples are NaN or infinite")
