"""The guard: local-model stability by an analytic oracle, stages reverted when they worsen the
held-out free run, and the one-rule reference as the floor of the returned model."""

from __future__ import annotations

import math

import torch

from torchfuzzy import FractionalTSModel, identify
from torchfuzzy.identification.guard import (
    Guard,
    holdout_free_run_cost,
    impulse_responses,
    local_models_stable,
)
from torchfuzzy.identification.run import TrainingData

from .ident_helpers import fractional_arx


def _one_rule(theta_y: float, alpha: float) -> FractionalTSModel:
    m = FractionalTSModel(1, na=1, nb=1, nk=1, alpha=alpha, n_rules=1).double()
    m.consequent.load_solution(torch.tensor([[theta_y, 1.0]], dtype=torch.float64))
    return m


def test_local_stability_matches_the_integer_order_oracle():
    """Near α = 0 the rule is y(k) = θ y(k-1) + …: stable exactly when |θ| < 1."""
    assert local_models_stable(_one_rule(0.5, 1e-6))
    assert local_models_stable(_one_rule(-0.9, 1e-6))
    assert not local_models_stable(_one_rule(1.05, 1e-6))
    assert not local_models_stable(_one_rule(-1.2, 1e-6))


def test_the_impulse_responses_are_the_recursions():
    """h(k) = Σ_{d=1..k} g(d) h(k-d), h(0) = 1: θ^k for g = θ at lag 1 (the analytic oracle),
    and the recursion itself, step by step, for dense random g of several rules at once and a
    length that is not a power of two."""
    n = 300
    g = torch.zeros(2, n, dtype=torch.float64)
    g[0, 1], g[1, 1] = 0.9, -1.1
    k = torch.arange(n, dtype=torch.float64)
    expected = torch.stack([0.9**k, (-1.1) ** k])
    torch.testing.assert_close(impulse_responses(g), expected, rtol=1e-10, atol=1e-12)
    gen = torch.Generator().manual_seed(0)
    g = torch.randn(3, n, dtype=torch.float64, generator=gen) / torch.arange(1.0, n + 1) ** 2
    h = torch.zeros(3, n, dtype=torch.float64)
    h[:, 0] = 1.0
    for j in range(1, n):
        h[:, j] = (g[:, 1 : j + 1] * h[:, :j].flip(-1)).sum(-1)
    torch.testing.assert_close(impulse_responses(g), h, rtol=1e-9, atol=1e-9 * h.abs().max())


def test_local_stability_of_a_fractional_rule():
    """With α = 1 the rule is y(k) = θ (y(k-1) - y(k-2)) + …: poles z² - θz + θ = 0, stable for
    0 < θ < 1 and unstable for θ > 1."""
    assert local_models_stable(_one_rule(0.5, 1.0 - 1e-9))
    assert not local_models_stable(_one_rule(1.5, 1.0 - 1e-9))


def test_every_rule_must_be_stable():
    """Several rules, each tested alone: one unstable rule (α ≈ 0, θ = 1.05) makes the base
    unstable wherever it stands; two stable ones (a second-order rule with complex poles of
    radius 0.9 among them) pass."""
    m = FractionalTSModel(1, na=2, nb=1, nk=1, alpha=1e-6, n_rules=3).double()
    # y(k) = 2 r cos(φ) y(k-1) - r² y(k-2): r = 0.9, φ = 0.5
    stable = [[0.5, 0.0, 1.0], [2 * 0.9 * math.cos(0.5), -0.81, 1.0], [0.2, 0.1, 1.0]]
    m.consequent.load_solution(torch.tensor(stable, dtype=torch.float64))
    assert local_models_stable(m)
    for rule in range(3):
        bad = [list(r) for r in stable]
        bad[rule] = [1.05, 0.0, 1.0]
        m.consequent.load_solution(torch.tensor(bad, dtype=torch.float64))
        assert not local_models_stable(m), rule


def test_the_returned_model_is_never_worse_than_the_one_rule_reference():
    """A nonlinear recording: whatever rules the fit ends with, its held-out free-run MSE is at
    most the one-rule fractional ARX's, and the report says which was kept."""
    u, y = fractional_arx(500, 0.5, (-0.3, 0.1), (0.6, 0.2), seed=2)
    y = torch.tanh(y)  # a static output nonlinearity
    model, history = identify(u, y, max_order=3, max_delay=1, progress=False)
    report = history.guard
    assert report["kept"] in ("model", "one_rule_reference")
    final = report["holdout_free_run_mse"]
    last = list(final.values())[-1]
    assert report["reference_mse"] is not None
    assert last is None or report["kept"] == "one_rule_reference" or last <= report[
        "reference_mse"]
    # recompute the invariant independently on the returned model (offsets removed)
    u3, y3 = model._check_io(u, y)
    rows = 500 - model.max_lag
    n_fit = round(rows * 0.75)
    mse = holdout_free_run_cost(model, TrainingData(u3, y3, n_fit, model.max_lag))
    assert math.isfinite(mse) and mse <= report["reference_mse"] * (1 + 1e-9)


def test_a_stage_that_worsens_the_free_run_is_reverted():
    u, y = fractional_arx(300, 0.5, (-0.3, 0.1), (0.6, 0.2), seed=3)
    model, _ = identify(u, y, na=2, nb=2, nk=1, alpha0=0.5, rules=2, max_iter=0,
                        sim_max_iter=0, guard=False, progress=False)
    u3, y3 = model._check_io(u, y)
    data = TrainingData(u3, y3, 200, model.max_lag)
    guard = Guard(model, data, 1e-8)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    guard.before(model)
    with torch.no_grad():  # a "stage" that ruins the consequents
        model.consequent.theta.mul_(-3.0)
    guard.after("ruin", model)
    assert guard.reverted == ["ruin"]
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
