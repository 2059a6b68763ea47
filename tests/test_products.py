"""Output products in the consequents: the academic system as a member of the model class (an
analytic oracle), the columns and the rule table, persistence and export, the kernel's gradients
against autograd's loop, and the identification keeping them where the plant has them and
refusing them where it does not."""

from __future__ import annotations

import dataclasses
import math
import warnings
from types import SimpleNamespace

import pytest
import torch

import torchfuzzy
from torchfuzzy import FractionalTSModel, identify
from torchfuzzy.identification import products
from torchfuzzy.identification.pipeline import _every_small
from torchfuzzy.identification.settings import Settings
from torchfuzzy.identification.structure import Structure
from torchfuzzy.regressors import lag_products, output_pairs

from .product_checks import (
    assert_kernel_gradients_are_the_loops,
    assert_saved_loaded_and_exported_alike,
    random_rule_base,
)

F64 = torch.float64


def _academic_model(u: torch.Tensor, y: torch.Tensor) -> FractionalTSModel:
    """The academic system (SPEC §5.1) written as one rule with output products, no operating
    point: y(k) = a1 Δy(k-1) + a2 Δy(k-2) Δy(k-1) + Σ b_j Δu(k-j) + p2 b_j Δ[u²](k-j)."""
    model = FractionalTSModel(
        1, 2, 2, 1, alpha=0.6, input_features="poly", feature_degree=2, output_products=True
    )
    model.fit_standardization(u, y)
    r = float(torch.maximum(model.features.low.abs(), model.features.high.abs()))
    a1, a2, b1, b2, p2 = 0.1, 0.2, 0.4, 0.2, 0.5
    # φ = [Δy1, Δy2, Δu1, Δu2, Δ(u²/r)1, Δ(u²/r)2, Δy1Δy1, Δy1Δy2, Δy2Δy2]
    theta = torch.tensor([[a1, 0.0, b1, b2, p2 * b1 * r, p2 * b2 * r, 0.0, a2, 0.0]], dtype=F64)
    model.set_rules(torch.zeros(1, model.n_antecedents, dtype=F64), 1.0, theta)
    return model


def test_the_academic_system_is_one_rule_with_output_products():
    """Simulated from rest, the one-rule model with the system's own coefficients is the
    noise-free output, sample for sample: the class contains the system exactly."""
    u, _, y0 = torchfuzzy.academic_example(600, seed=1, noise_var=0.0)
    U, Y = u[None, :, None], y0[None, :, None]
    model = _academic_model(U, Y)
    with torch.no_grad():
        y_sim = model.simulate(U)
    torch.testing.assert_close(y_sim, Y, rtol=0, atol=1e-10)
    # without the product column the same coefficients are another system
    with torch.no_grad():
        model.consequent.theta[0, 7] = 0.0
        assert float((model.simulate(U) - Y).abs().max()) > 1e-2


def test_products_follow_the_lags_and_never_schedule_the_rules():
    model = FractionalTSModel(2, 3, (2, 1), output_products=True)
    pairs = output_pairs(3)
    assert pairs == [(1, 1), (1, 2), (1, 3), (2, 2), (2, 3), (3, 3)]
    assert model.n_lagged == 6 and model.n_regressors == 12
    assert model.regressor_names[6:8] == ["Δy(k-1)·Δy(k-1)", "Δy(k-1)·Δy(k-2)"]
    assert model.antecedent == tuple(range(6))  # every lag column, no product
    with pytest.raises(ValueError, match=r"φ's 6 columns of lags \(products never"):
        model.set_antecedent([0, 7])
    phi = torch.randn(2, 5, 6, dtype=F64)
    products = lag_products(phi, 3)
    torch.testing.assert_close(products[..., 4], phi[..., 1] * phi[..., 2], rtol=0, atol=0)
    assert FractionalTSModel(1, 2, 2).n_regressors == 4  # off by default: the paper's φ


def _fitted(seed: int = 0) -> tuple[FractionalTSModel, torch.Tensor, torch.Tensor]:
    return random_rule_base(seed, output_products=True)


def test_the_rule_table_has_the_product_columns():
    model, _, _ = _fitted()
    rules = model.rules()
    assert rules.p_names == ("p_l1_l1", "p_l1_l2", "p_l2_l2")
    theta = model.consequent.theta.detach()
    torch.testing.assert_close(rules.p, theta[:, 4:7], rtol=0, atol=0)
    header = rules.to_csv().splitlines()[0].split(",")
    assert header[-4:] == ["p_l1_l1", "p_l1_l2", "p_l2_l2", "c_l"]
    assert "p_l1_l2" in rules.to_markdown()
    assert FractionalTSModel(1, 2, 2, n_rules=1).rules().p is None


def test_save_load_and_export_keep_the_products(tmp_path):
    model, u, y = _fitted(1)
    loaded = assert_saved_loaded_and_exported_alike(model, u, y, tmp_path / "m.pt")
    assert loaded.output_products


def test_the_kernels_gradients_are_the_recorded_loops(monkeypatch):
    """With products, model.simulate's gradients from the recursion's adjoint are those of
    autograd's record of the step-by-step loop."""
    model, u, _ = _fitted(2)
    assert_kernel_gradients_are_the_loops(model, u, monkeypatch)


def test_identification_recovers_alpha_and_the_product_on_the_academic_system():
    """Noise-free academic example, its true orders, one rule: α within 0.01 of 0.6 (issue 11)
    and the product coefficient a2 = 0.2 found as a consequent."""
    u, y, _ = torchfuzzy.academic_example(1000, seed=1, noise_var=0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, _ = identify(
            u[:500, None], y[:500, None], na=2, nb=2, nk=1, input_features="poly",
            feature_degree=2, bias=False, rules=1, output_products=True, progress=False,
        )
    assert abs(float(model.alpha.detach()) - 0.6) <= 0.01
    assert math.isclose(float(model.rules().p[0, 1]), 0.2, abs_tol=0.02)


def test_auto_keeps_products_where_the_plant_has_them_and_refuses_them_where_not():
    """``output_products="auto"`` (the default): the academic example (seed 2, the paper's
    noise) keeps them, and its α comes within 0.03 of the truth; a linear fractional ARX keeps
    neither these nor the input products (``input_products="auto"``)."""
    u, y, _ = torchfuzzy.academic_example(1000, seed=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, history = identify(u[:500, None], y[:500, None], progress=False)
    report = history.structure["output_products"]
    assert model.output_products and report["kept"] is True
    assert abs(float(model.alpha.detach()) - 0.6) <= 0.03
    u, y, _ = torchfuzzy.fractional_hammerstein(
        600, alpha=0.5, nonlinearity="identity", excitation="filtered_noise", seed=1
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, history = identify(u[:, None], y[:, None], input_features="none", progress=False)
    assert not model.output_products and not model.input_products
    assert history.structure["output_products"]["kept"] is False
    assert history.structure["input_products"]["kept"] is False


def test_the_products_profile_every_small_structure():
    """The linear search cannot score the products, so its ranking is no filter for them: on
    the academic example's seed 3 the system's own na = nb = 2 was not among its five best
    small structures. Every structure of orders up to SMALL_ORDER is profiled with them (the
    ranking first), and with the system's orders α comes within 0.03 of the truth (0.640 when
    only the ranking was)."""
    u, y, _ = torchfuzzy.academic_example(1000, seed=3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, history = identify(u[:500, None], y[:500, None], progress=False)
    profiled = {(p["na"], tuple(p["nb"])) for p in history.structure["output_products"]["profiled"]}
    assert {(a, (b,)) for a in (1, 2, 3) for b in (1, 2, 3)} <= profiled
    assert (model.na, model.nb) == (2, (2,)) and model.output_products
    assert abs(float(model.alpha.detach()) - 0.6) <= 0.03


def _fake_comparison(monkeypatch, pays_at: tuple[int, tuple[int, ...]]):
    """compare_products' pieces replaced by a profile that pays with the products only at the
    orders ``pays_at``, and rule bases that score as their one rule does."""

    class Profile:
        def __init__(self, structure, prepare, s):
            self.structure = structure
            at = (structure.na, structure.nb) == pays_at
            self.best = ((0.1 if at else 0.5) if structure.products else 1.0, 0.6)

        def refine(self):
            pass

    monkeypatch.setattr(products, "_Profile", Profile)
    monkeypatch.setattr(products, "applies", lambda *args, **kwargs: True)
    monkeypatch.setattr(products, "rule_score", lambda model, history: model.score)


def _scored(score):
    """A rule base's (model, data, resolved, history) as compare_products reads it: its score."""
    return SimpleNamespace(n_rules=1, score=score), None, None, None


def test_the_output_products_screen_has_two_output_lags_to_multiply(monkeypatch):
    """With one output lag the only output product is Δy(k-1)²: a system whose product is
    Δy(k-1)Δy(k-2) (the academic example) shows nothing there, so the screen runs at na = 2
    (the academic example of 4000 noise-free samples kept na = 1 and lost its products)."""
    _fake_comparison(monkeypatch, (2, (2,)))

    def rule_base(st):
        return st, _scored(0.1), dict(st.report or {})

    kept = Structure(1, (2,), (1,), 0.5, {"offset": "mean"})
    structure, _, report = products.compare_products(
        Settings(), (kept, _scored(1.0), kept.report), lambda st: [], None, rule_base
    )
    screen = report["output_products"]["at_kept_orders"]
    assert screen["orders"] == {"na": 2, "nb": [2], "nk": [1]} and screen["with"] == 0.1
    assert (structure.na, structure.nb, structure.products) == (2, (2,), True)


def test_a_rival_at_other_orders_keeps_what_the_search_compared(monkeypatch):
    """Where the products win at orders other than the kept ones, the rival's rule base comes
    from a structure with no search report: the fit's report still says what the search
    compared (a known-truth saturation Hammerstein of 2000 samples lost its bases and offset
    this way), with the rival's own comparisons and the products' added."""
    _fake_comparison(monkeypatch, (2, (2,)))
    searched = {"bases": [{"features": "none", "rmse": 1.0}], "offset": "mean"}
    kept = Structure(3, (3,), (1,), 0.5, searched)

    def rule_base(st):  # as the pipeline's: the structure's report, then what it compared
        return st, _scored(0.1), {**(st.report or {}), "constant_with_rules": {"kept": False}}

    small = [Structure(a, (b,), (1,), 0.5) for a in (1, 2) for b in (1, 2)]
    structure, _, report = products.compare_products(
        Settings(), (kept, _scored(1.0), searched), lambda st: small, None, rule_base
    )
    assert (structure.na, structure.nb, structure.products) == (2, (2,), True)
    assert report["bases"] == searched["bases"] and report["offset"] == "mean"
    assert report["constant_with_rules"] == {"kept": False}
    assert report["output_products"]["kept"] is True


def test_every_small_structure_comes_after_the_ranking_without_repeats():
    st = Structure(4, (6, 6), (1, 0), 0.5, {"x": 1}, features="poly", bias=True, products=True)
    ranked = [dataclasses.replace(st, na=2, nb=(3, 3), report=None)]
    every = _every_small(st, ranked)
    assert every[0] is ranked[0] and len(every) == 9
    assert {(c.na, c.nb) for c in every} == {(a, (b, b)) for a in (1, 2, 3) for b in (1, 2, 3)}
    assert [c.na + c.nb[0] for c in every[1:]] == sorted(c.na + c.nb[0] for c in every[1:])
    assert all(c.nk == (1, 0) and c.features == "poly" and c.bias and c.products
               and c.report is None for c in every[1:])


def test_auto_compares_no_products_around_the_units_zero():
    """Around the units' zero a product of two levels is mostly the level squared, a
    pseudo-constant the held-out tail cannot judge: ``"auto"`` compares products only around an
    operating point (the academic example keeps them around its means, above)."""
    u, y, _ = torchfuzzy.academic_example(1000, seed=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, history = identify(u[:500, None], y[:500, None], offset="none", max_order=3,
                                  progress=False)
    assert not model.output_products and not model.input_products
    assert "output_products" not in history.structure
    assert "input_products" not in history.structure
    # a structure given whole (orders, delay, α0) has no search report to say so: the same
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, history = identify(u[:500, None], y[:500, None], offset="none", na=2, nb=2,
                                  nk=1, alpha0=0.6, input_features="poly", progress=False)
    assert not model.output_products
    assert "output_products" not in (history.structure or {})


def test_the_setting_takes_auto_yes_no_and_nothing_else():
    assert Settings().output_products == "auto"
    assert Settings(output_products=True).output_products is True
    with pytest.raises(TypeError, match=r"output_products must be 'auto', True or False"):
        Settings(output_products="yes")


def _profile_case(n_fit: int, bias: bool = True):
    """The academic example (seed 2, the paper's noise) and a one-rule model with products,
    standardised on its data, as the products' α profile scores it."""
    from torchfuzzy.identification.run import TrainingData

    u, y, _ = torchfuzzy.academic_example(400, seed=2)
    U, Y = u[None, :, None], y[None, :, None]
    model = FractionalTSModel(
        1, 2, 2, 1, alpha=0.5, input_features="poly", feature_degree=2, output_products=True,
        bias=bias,
    )
    data = TrainingData(U, Y, n_fit, model.max_lag)
    model.fit_standardization(U, Y, rows=data.real)
    return model, data


@pytest.mark.parametrize("n_fit", [297, 180])  # one tail earlier too; the tail alone
def test_the_profiles_alpha_grid_runs_in_one_batch_to_each_alphas_own(n_fit):
    """The batched held-out scores of the one-rule model equal each α's own (its least squares
    and its free runs, α by α) to rounding, ``inf`` where a run leaves the divergence bound."""
    from torchfuzzy.identification.rules import _held_out_score, held_out_scores

    s = Settings()
    model, data = _profile_case(n_fit)
    assert (data.earlier() is None) == (n_fit == 180)
    rule = (torch.zeros(1, model.n_antecedents, dtype=F64), torch.ones(1, dtype=F64))
    alphas = [0.05, 0.3, 0.6, 0.9, 1.2, 1.45]

    def one_by_one() -> list[float]:
        out = []
        for a in alphas:
            model.alpha = a
            out.append(_held_out_score(model, data, s, own=True)(*rule))
        return out

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        own, batched = one_by_one(), held_out_scores(model, data, s, alphas)
    assert batched is not None and all(math.isfinite(v) for v in own[:4])
    for a, b in zip(own, batched):
        assert (math.isinf(a) and math.isinf(b)) or math.isclose(a, b, rel_tol=1e-9)
    # an output range that every run leaves: inf everywhere, both ways
    model.y_range.copy_(torch.tensor([0.0, 1e-6], dtype=F64))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        own, batched = one_by_one(), held_out_scores(model, data, s, alphas)
    assert all(math.isinf(v) for v in own) and all(math.isinf(v) for v in batched)


def test_the_batched_profile_applies_to_one_experiment_only():
    from torchfuzzy.identification.rules import held_out_scores
    from torchfuzzy.identification.run import TrainingData

    model, data = _profile_case(297)
    two = TrainingData(data.u.expand(2, -1, -1), data.y.expand(2, -1, -1), 297, model.max_lag)
    assert held_out_scores(model, two, Settings(), [0.3, 0.6]) is None


@pytest.mark.parametrize("bias", [True, False])
def test_a_one_rule_base_is_solved_the_lean_way_bit_for_bit(bias):
    """The rule search's one-rule solve skips the multi-rule design: the same θ, bit for bit."""
    from torchfuzzy.consequent import _solve_consequents
    from torchfuzzy.identification.rules import _scratch_solver

    model, data = _profile_case(297, bias=bias)
    scratch, phi, install = _scratch_solver(model, data, 1e-8)
    mu = install(torch.zeros(1, model.n_antecedents, dtype=F64), torch.ones(1, dtype=F64))
    fit = data.fit
    target = data.y[:, model.max_lag :, 0]
    general = _solve_consequents(phi[fit], mu[fit], target[fit], ridge=1e-8, bias=bias)
    assert torch.equal(scratch.consequent.theta.detach(), general)
