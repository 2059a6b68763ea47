"""The separate-orders stage (separate_orders=True): an order for the output and one per input.

Oracle: a non-commensurate fractional ARX, y(k) = 0.5 Δ^{0.3} y(k-1) + 0.8 Δ^{0.8} u(k-1) + e,
simulated here with its own GL sums; at its own structure the stage must find both orders. On a
commensurate plant the separate orders buy nothing, and the stage must return exactly the model
a fit without it gives.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchfuzzy import NullLogger, identify
from torchfuzzy.identification import separate

from .ident_helpers import assert_same_state, resumed_after_interrupt, trace

ARX1 = {"na": 1, "nb": 1, "nk": 1, "rules": 1, "input_features": "none",
        "output_products": False, "input_products": False, "progress": False}


def _gl_w(alpha: float, n: int) -> np.ndarray:
    w = np.ones(n)
    for i in range(1, n):
        w[i] = w[i - 1] * (i - 1 - alpha) / i
    return w


def _plant(n: int, seed: int, alpha_y: float = 0.3, alpha_u: float = 0.8):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    wy, du = _gl_w(alpha_y, n), np.convolve(u, _gl_w(alpha_u, n))[:n]
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.5 * (wy[:k] @ y[k - 1 :: -1]) + 0.8 * du[k - 1]
    y += 0.01 * y.std() * rng.standard_normal(n)
    return torch.from_numpy(u), torch.from_numpy(y)


@pytest.mark.parametrize("seed", [0, 1])
def test_finds_each_order_of_a_non_commensurate_plant(seed):
    u, y = _plant(800, seed)
    commensurate, _ = identify(u, y, **ARX1)
    model, history = identify(u, y, separate_orders=True, **ARX1)
    assert commensurate.alpha.shape == ()
    compromise = float(commensurate.alpha.detach())  # one order for both: far from each
    assert abs(compromise - 0.3) > 0.1 and abs(compromise - 0.8) > 0.1
    assert history.stop_reasons["separate_orders"] not in (separate.NOT_BETTER,
                                                           separate.UNSTABLE)
    assert model.separate_orders
    np.testing.assert_allclose(model.alpha.detach().numpy(), [0.3, 0.8], atol=0.01)
    spread = history.alpha_uncertainty
    assert spread["alpha"] == pytest.approx(float(model.alpha.detach()[0]))
    assert len(spread["orders"]) == 2 and all(se > 0 for se in spread["orders_se"])
    # every order within a few standard errors of the truth
    assert all(abs(a - t) < 5 * se for a, t, se in zip(spread["orders"], (0.3, 0.8),
                                                        spread["orders_se"]))
    recs = [r for r in history.records if r["stage"] == "separate_orders"]
    assert recs[0]["orders"] == [recs[0]["alpha"]] * 2  # it starts at the commensurate α


class _Scalars(NullLogger):
    def __init__(self) -> None:
        self.seen: list[dict] = []

    def scalars(self, step, values) -> None:
        self.seen.append(dict(values))


def test_each_order_is_logged():
    u, y = _plant(500, 7)
    logger = _Scalars()
    model, _ = identify(u, y, separate_orders=True, logger=logger, **ARX1)
    assert model.separate_orders
    last = [v for v in logger.seen if "alpha/y" in v][-1]
    assert set(last) >= {"alpha", "alpha/y", "alpha/u1"} and last["alpha"] == last["alpha/y"]
    assert not any("alpha/y" in v for v in logger.seen[:1])  # the commensurate stages: α alone


def test_a_commensurate_plant_keeps_the_commensurate_model():
    """y(k) = 0.5 Δ^{0.6} y(k-1) + 0.8 Δ^{0.6} u(k-1) + e: nothing to gain, so the stage is
    refused and the model is the one a fit without the stage returns, to the last bit."""
    u, y = _plant(600, 2, 0.6, 0.6)
    without, _ = identify(u, y, **ARX1)
    model, history = identify(u, y, separate_orders=True, **ARX1)
    assert history.stop_reasons["separate_orders"] == separate.NOT_BETTER
    assert not model.separate_orders
    assert_same_state(without, model)


def test_a_stage_that_leaves_a_local_model_unstable_is_refused(monkeypatch):
    u, y = _plant(600, 3)
    monkeypatch.setattr(separate, "local_models_stable", lambda model: False)
    without, _ = identify(u, y, **ARX1)
    model, history = identify(u, y, separate_orders=True, **ARX1)
    assert history.stop_reasons["separate_orders"] == separate.UNSTABLE
    assert_same_state(without, model)


def test_off_by_default_and_with_alpha_fixed():
    u, y = _plant(400, 4)
    _, history = identify(u, y, **ARX1)
    assert "separate_orders" not in history.stop_reasons
    _, history = identify(u, y, separate_orders=True, learn_alpha=False, alpha0=0.5, **ARX1)
    assert "separate_orders" not in history.stop_reasons


def test_resumes_bit_identically(tmp_path):
    u, y = _plant(500, 5)
    settings = {**ARX1, "separate_orders": True, "rel_tol": 0.0, "sim_max_iter": 4,
                "patience": 100}
    model, history = identify(u, y, **settings)
    resumed, resumed_history = resumed_after_interrupt(u, y, settings, "separate_orders", 2,
                                                       tmp_path / "ckpt.pt")
    assert resumed.separate_orders
    assert_same_state(model, resumed)
    assert trace(resumed_history) == trace(history)
    assert resumed_history.stop_reasons == history.stop_reasons


def test_resumed_and_refused_returns_to_the_commensurate_model(tmp_path, monkeypatch):
    u, y = _plant(500, 6)
    settings = {**ARX1, "separate_orders": True, "rel_tol": 0.0, "sim_max_iter": 4,
                "patience": 100}
    monkeypatch.setattr(separate, "local_models_stable", lambda model: False)
    model, _ = identify(u, y, **settings)
    resumed, history = resumed_after_interrupt(u, y, settings, "separate_orders", 2,
                                               tmp_path / "ckpt.pt")
    assert history.stop_reasons["separate_orders"] == separate.UNSTABLE
    assert not resumed.separate_orders
    assert_same_state(model, resumed)
