"""The refit stage (refit=True): the output-error estimate on every training row.

Oracle: for a fractional FIR (na = 0) the free run is the one-step prediction, so the output-error
estimate is the separable least-squares one, min over α of the least-squares residual of
Δ^α u(k-1), Δ^α u(k-2) on every row: computed here in numpy with its own GL sums.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchfuzzy import identify
from torchfuzzy.identification import refit

from .ident_helpers import Interrupt, assert_same_state, interrupt_at, trace

FIR = {"na": 0, "nb": 2, "nk": 1, "rules": 1, "input_features": "none", "output_products": False,
       "input_products": False, "bias": False, "offset": "none", "progress": False}


def _fir(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """y(k) = Δ^0.5 u(k-1) + 0.5 Δ^0.5 u(k-2) + e, e white (sd 0.1)."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    du = _gl(u, 0.5)
    y = np.zeros(n)
    y[1:] += du[:-1]
    y[2:] += 0.5 * du[:-2]
    return torch.from_numpy(u), torch.from_numpy(y + 0.1 * rng.standard_normal(n))


def _gl(x: np.ndarray, alpha: float) -> np.ndarray:
    w = np.ones(len(x))
    for j in range(1, len(x)):
        w[j] = w[j - 1] * (1.0 - (alpha + 1.0) / j)
    return np.array([w[: k + 1] @ x[k::-1] for k in range(len(x))])


def _least_squares_alpha(u: np.ndarray, y: np.ndarray, k0: int = 2) -> float:
    """argmin_α min_θ Σ_{k >= k0} (y(k) - θ1 Δ^α u(k-1) - θ2 Δ^α u(k-2))², by golden section."""

    def cost(alpha: float) -> float:
        du = _gl(u, alpha)
        x = np.column_stack([du[k0 - 1 : -1], du[k0 - 2 : -2]])
        theta = np.linalg.lstsq(x, y[k0:], rcond=None)[0]
        r = y[k0:] - x @ theta
        return float(r @ r)

    lo, hi = 0.2, 0.8
    g = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - g * (hi - lo), lo + g * (hi - lo)
    while hi - lo > 1e-7:
        if cost(a) < cost(b):
            hi, b = b, a
            a = hi - g * (hi - lo)
        else:
            lo, a = a, b
            b = lo + g * (hi - lo)
    return (lo + hi) / 2.0


@pytest.mark.parametrize("seed", [4, 7])
def test_the_refit_is_the_output_error_estimate_on_every_row(seed):
    u, y = _fir(400, seed)
    want = _least_squares_alpha(u.numpy(), y.numpy())
    model, history = identify(u, y, refit=True, **FIR)
    assert float(model.alpha.detach()) == pytest.approx(want, abs=2e-5)
    assert history.stop_reasons["refit"] in ("rel_tol", "holdout_stagnation", "lam_max")
    assert any(r["stage"] == "refit" for r in history.records)
    assert "refit" not in history.guard["holdout_free_run_mse"]  # its own rows: not the guard's
    # without it α is where the held-out quarter put it, farther from the estimate
    plain, _ = identify(u, y, **FIR)
    assert abs(float(plain.alpha.detach()) - want) > 10 * abs(float(model.alpha.detach()) - want)
    # its standard error, about 1.2 / √n here, holds the truth within its interval
    spread = history.alpha_uncertainty
    assert 0.003 < spread["se"] < 0.012
    assert spread["ci95"][0] < 0.5 < spread["ci95"][1]


def test_a_refit_that_leaves_a_local_model_unstable_is_refused(monkeypatch):
    u, y = _fir(300, 1)
    plain, _ = identify(u, y, **FIR)
    monkeypatch.setattr(refit, "local_models_stable", lambda model: False)
    model, history = identify(u, y, refit=True, **FIR)
    assert history.stop_reasons["refit"] == refit.UNSTABLE
    assert_same_state(plain, model)


def test_off_by_default_and_with_sim_max_iter_zero():
    u, y = _fir(300, 2)
    _, history = identify(u, y, **FIR)
    assert "refit" not in history.stop_reasons
    _, history = identify(u, y, refit=True, sim_max_iter=0, **FIR)
    assert "refit" not in history.stop_reasons


def test_a_refit_resumes_bit_identically(tmp_path):
    u, y = _fir(300, 3)
    settings = {**FIR, "refit": True, "rel_tol": 0.0, "sim_max_iter": 4, "patience": 100}
    model, history = identify(u, y, **settings)
    ckpt = tmp_path / "ckpt.pt"
    with pytest.raises(Interrupt):
        identify(u, y, **settings, checkpoint=ckpt, callback=interrupt_at("refit", 2))
    resumed, resumed_history = identify(u, y, resume=ckpt, progress=False)
    assert_same_state(model, resumed)
    assert trace(resumed_history) == trace(history)
    assert resumed_history.stop_reasons == history.stop_reasons


def test_a_resumed_refit_is_refused_to_the_model_it_started_from(tmp_path, monkeypatch):
    """The parameters a refusal returns to travel in the stage's checkpoints: a refit
    interrupted mid-way and refused after resuming gives the model an uninterrupted one does,
    not the iterate it was interrupted at."""
    u, y = _fir(300, 6)
    settings = {**FIR, "refit": True, "rel_tol": 0.0, "sim_max_iter": 4, "patience": 100}
    monkeypatch.setattr(refit, "local_models_stable", lambda model: False)
    model, history = identify(u, y, **settings)
    assert history.stop_reasons["refit"] == refit.UNSTABLE
    ckpt = tmp_path / "ckpt.pt"
    with pytest.raises(Interrupt):
        identify(u, y, **settings, checkpoint=ckpt, callback=interrupt_at("refit", 2))
    resumed, resumed_history = identify(u, y, resume=ckpt, progress=False)
    assert resumed_history.stop_reasons["refit"] == refit.UNSTABLE
    assert_same_state(model, resumed)


def test_long_recordings_refit_on_windows_over_every_row(monkeypatch):
    from torchfuzzy.identification import simulation

    u, y = _fir(900, 5)
    monkeypatch.setattr(simulation, "AUTO_MIN_ROWS", 300)
    monkeypatch.setattr(simulation, "AUTO_WIDTH", 64)
    model, history = identify(u, y, refit=True, **FIR)
    want = _least_squares_alpha(u.numpy(), y.numpy())
    assert history.stop_reasons["refit"] in ("rel_tol", "holdout_stagnation", "lam_max")
    # windows of a FIR are its rows: the same estimate, from their subsample
    assert float(model.alpha.detach()) == pytest.approx(want, abs=2e-3)
