"""Input products in the consequents: the academic example's other reading, (Δ^α u)², as a member
of the model class (an analytic oracle), the columns, names and rule table, persistence and
export, the kernel's gradients against autograd's loop, and the identification keeping them
where the plant has them and refusing them where it does not."""

from __future__ import annotations

import math
import warnings

import pytest
import torch

import torchfuzzy
from torchfuzzy import FractionalTSModel, identify
from torchfuzzy.identification.settings import Settings
from torchfuzzy.regressors import input_lag_products, input_pairs

from .product_checks import (
    assert_kernel_gradients_are_the_loops,
    assert_saved_loaded_and_exported_alike,
    random_rule_base,
)

F64 = torch.float64


def _outside_model() -> FractionalTSModel:
    """The academic system with the square outside the difference, written as one rule:
    y(k) = a1 Δy(k-1) + a2 Δy(k-2) Δy(k-1) + Σ b_j Δu(k-j) + p2 b_j (Δu(k-j))²."""
    model = FractionalTSModel(1, 2, 2, 1, alpha=0.6, output_products=True, input_products=True)
    a1, a2, b1, b2, p2 = 0.1, 0.2, 0.4, 0.2, 0.5
    # φ = [Δy1, Δy2, Δu1, Δu2, Δy1Δy1, Δy1Δy2, Δy2Δy2, Δu1Δu1, Δu1Δu2, Δu2Δu2]
    theta = torch.tensor([[a1, 0.0, b1, b2, 0.0, a2, 0.0, p2 * b1, 0.0, p2 * b2]], dtype=F64)
    model.set_rules(torch.zeros(1, model.n_antecedents, dtype=F64), 1.0, theta)
    return model


def test_the_outside_reading_is_one_rule_with_input_products():
    """Simulated from rest, the one-rule model with the system's own coefficients is the
    noise-free output, sample for sample; its one-step prediction from the noise-free past is
    exact too."""
    u, _, y0 = torchfuzzy.academic_example(600, seed=1, noise_var=0.0, square="outside")
    U, Y = u[None, :, None], y0[None, :, None]
    model = _outside_model()
    with torch.no_grad():
        torch.testing.assert_close(model.simulate(U), Y, rtol=0, atol=1e-10)
        torch.testing.assert_close(model(U, Y), Y[:, model.max_lag :], rtol=0, atol=1e-10)
        model.consequent.theta[0, 7] = 0.0  # without the square of Δu(k-1): another system
        assert float((model.simulate(U) - Y).abs().max()) > 1e-2


def test_input_products_pair_each_channels_own_lags_after_the_output_products():
    model = FractionalTSModel(2, 1, (2, 3), (1, 0), output_products=True, input_products=True)
    assert input_pairs((2, 3)) == [(0, 0), (0, 1), (1, 1), (2, 2), (2, 3), (2, 4), (3, 3),
                                   (3, 4), (4, 4)]
    assert model.n_lagged == 6 and model.n_regressors == 6 + 1 + 9
    names = model.regressor_names
    assert names[6] == "Δy(k-1)·Δy(k-1)"
    assert names[7:10] == ["Δu1(k-1)·Δu1(k-1)", "Δu1(k-1)·Δu1(k-2)", "Δu1(k-2)·Δu1(k-2)"]
    assert names[10] == "Δu2(k)·Δu2(k)" and names[-1] == "Δu2(k-2)·Δu2(k-2)"
    assert model.antecedent == tuple(range(6))  # every lag column, no product
    with pytest.raises(ValueError, match=r"φ's 6 columns of lags \(products never schedule"):
        model.set_antecedent([0, 8])
    phi_u = torch.randn(2, 5, 5, dtype=F64)
    products = input_lag_products(phi_u, (2, 3))
    torch.testing.assert_close(products[..., 5], phi_u[..., 2] * phi_u[..., 4], rtol=0, atol=0)
    assert input_pairs((2, 3), products=False) == []
    assert FractionalTSModel(1, 2, 2).n_regressors == 4  # off by default: the paper's φ
    # with input features, each feature's own lags are paired
    poly = FractionalTSModel(1, 1, 2, input_features="poly", feature_degree=2,
                             input_products=True)
    assert poly.n_regressors == 1 + 4 + 3 + 3
    assert poly.regressor_names[-1] == "Δu^2(k-2)·Δu^2(k-2)"


def _fitted(seed: int = 0, **kw) -> tuple[FractionalTSModel, torch.Tensor, torch.Tensor]:
    return random_rule_base(seed, 2, (2, 1), input_products=True, **kw)


def test_the_rule_table_has_the_input_product_columns():
    model, _, _ = _fitted(output_products=True)
    rules = model.rules()
    assert rules.q_names == ("q1_l1_l1", "q1_l1_l2", "q1_l2_l2", "q2_l1_l1")
    theta = model.consequent.theta.detach()
    # θ: 5 lags, 3 output products, 4 input products, the constant
    torch.testing.assert_close(rules.p, theta[:, 5:8], rtol=0, atol=0)
    torch.testing.assert_close(rules.q, theta[:, 8:12], rtol=0, atol=0)
    header = rules.to_csv().splitlines()[0].split(",")
    assert header[-6:] == ["p_l2_l2", "q1_l1_l1", "q1_l1_l2", "q1_l2_l2", "q2_l1_l1", "c_l"]
    assert "q1_l1_l2" in rules.to_markdown()
    one = FractionalTSModel(1, 1, 2, n_rules=1, input_products=True).rules()
    assert one.q_names == ("q_l1_l1", "q_l1_l2", "q_l2_l2") and one.p is None
    assert FractionalTSModel(1, 2, 2, n_rules=1).rules().q is None


def test_save_load_and_export_keep_the_input_products(tmp_path):
    model, u, y = _fitted(1)
    loaded = assert_saved_loaded_and_exported_alike(model, u, y, tmp_path / "m.pt")
    assert loaded.input_products and not loaded.output_products


def test_the_first_free_run_step_is_the_one_step_prediction():
    model, u, y = _fitted(3)
    k0 = model.max_lag
    with torch.no_grad():
        first = model.simulate(u[:, k0 : k0 + 1], y_init=y[:, :k0], u_init=u[:, :k0])
        torch.testing.assert_close(first[:, 0], model(u[:, : k0 + 1], y[:, : k0 + 1])[:, 0])


def test_the_kernels_gradients_are_the_recorded_loops(monkeypatch):
    """With input (and output) products, model.simulate's gradients from the recursion's
    adjoint are those of autograd's record of the step-by-step loop."""
    model, u, _ = _fitted(2, output_products=True)
    assert_kernel_gradients_are_the_loops(model, u, monkeypatch)


def test_gradcheck_through_the_input_products():
    model, u, _ = _fitted(4)
    u = u[:1, :30].clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda u_in: model.simulate(u_in), (u,))


def test_identification_recovers_alpha_and_the_squares_on_the_outside_reading():
    """Noise-free, the true orders, one rule, both products asked for, around the system's own
    rest, α0 by the default ("auto"): the fit reaches α within 0.01 of 0.6 and the square's
    coefficient p2 b1 = 0.2 as a consequent. (The start is profiled with the products: the
    linear search's α, which has no product columns, was 1.5e-6 here, where the order's sigmoid
    is flat, and LM stayed there.)"""
    u, y, _ = torchfuzzy.academic_example(1000, seed=1, noise_var=0.0, square="outside")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, _ = identify(u[:500, None], y[:500, None], na=2, nb=2, nk=1,
                            bias=False, offset="none", rules=1, input_features="none",
                            output_products=True, input_products=True, progress=False)
    assert abs(float(model.alpha.detach()) - 0.6) <= 0.01
    assert model.rules().q_names == ("q_l1_l1", "q_l1_l2", "q_l2_l2")
    assert math.isclose(float(model.rules().q[0, 0]), 0.2, abs_tol=0.02)


def test_auto_keeps_input_products_where_the_plant_has_them():
    """``input_products="auto"`` (the default): the outside reading (seed 3, the paper's noise)
    keeps them, with α within 0.03 of the truth and a test free-run fit above 80 % (58.2 %
    without them, FROLS degree 2 80.0 %)."""
    u, y, _ = torchfuzzy.academic_example(1000, seed=3, square="outside")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, history = identify(u[:500, None], y[:500, None], progress=False)
    report = history.structure["input_products"]
    assert model.input_products and report["kept"] is True
    assert report["at_kept_orders"]["with"] < report["at_kept_orders"]["without"]
    assert abs(float(model.alpha.detach()) - 0.6) <= 0.03
    with torch.no_grad():
        y_sim = model.simulate(u[500:, None], y_init=y[:500, None], u_init=u[:500, None])
    assert float(torchfuzzy.fit_percent(y[500:], y_sim.reshape(-1))) > 80.0
    # a linear fractional ARX refuses them: test_products.py's refusal test checks both kinds


def test_the_setting_takes_auto_yes_no_and_nothing_else():
    assert Settings().input_products == "auto"
    assert Settings(input_products=True).input_products is True
    with pytest.raises(TypeError, match=r"input_products must be 'auto', True or False"):
        Settings(input_products="yes")


def test_input_products_get_no_rule_base_where_one_rule_with_them_loses_to_the_rules():
    """The fractional NARX is nonlinear in Δ^α y(k-1), not in the input: at its kept orders one
    rule with input products beats one rule without (the products stand in for rules there) but
    scores above the kept rule base, so no rule base is grown with them (on pH that saved 3–7 s
    of a 13 s fit, and its rule base had lost)."""
    u, y, _ = torchfuzzy.fractional_narx(1000, alpha=0.5, excitation="filtered_noise",
                                         noise=0.01, seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, history = identify(u[:500, None], y[:500, None], progress=False)
    report = history.structure["input_products"]
    screen = report["at_kept_orders"]
    assert screen["with"] < 0.98 * screen["without"]  # they pay against one rule without
    assert screen["with"] > screen["rule_base"]  # not against the rules
    assert [t["n_rules"] for t in report["tried"]] == [model.n_rules] and not report["kept"]
    assert len(report["profiled"]) == 1  # no other structure was profiled with them
