"""The scheduling variables: ``antecedent="auto"`` chooses them on the held-out free run."""

from __future__ import annotations

import pytest
import torch

from torchfuzzy import FractionalTSModel, fractional_narx, identify
from torchfuzzy.identification.rules import _kept, antecedent_candidates
from torchfuzzy.identification.settings import Settings
from torchfuzzy.metrics import fit_percent


def test_channel_columns_are_phis_blocks_in_order():
    m = FractionalTSModel(2, na=2, nb=(2, 3), nk=(1, 0))
    assert m.channel_columns == {"y": (0, 1), "u1": (2, 3), "u2": (4, 5, 6)}
    names = m.regressor_names
    assert [names[i] for i in m.channel_columns["u2"]] == ["Δu2(k)", "Δu2(k-1)", "Δu2(k-2)"]
    poly = FractionalTSModel(1, na=1, nb=2, input_features="poly", feature_degree=2)
    assert poly.channel_columns == {"y": (0,), "u": (1, 2), "u^2": (3, 4)}
    assert FractionalTSModel(1, na=0, nb=2).channel_columns == {"y": (), "u": (0, 1)}


def test_the_candidates_are_all_of_phi_the_first_output_lag_the_first_input_lags_and_both():
    m = FractionalTSModel(2, na=2, nb=(2, 3))
    assert antecedent_candidates(m) == [(0, 1, 2, 3, 4, 5, 6), (0,), (2, 4), (0, 2, 4)]
    # duplicates go: with one lag of each, "both" is all of φ
    assert antecedent_candidates(FractionalTSModel(1, na=1, nb=1)) == [(0, 1), (0,), (1,)]
    # no output lag: the input's first lag only
    assert antecedent_candidates(FractionalTSModel(1, na=0, nb=2)) == [(0, 1), (0,)]
    # with input features the inputs' nonlinearity is in φ: the output's lag is the only other
    poly = FractionalTSModel(1, na=1, nb=2, input_features="poly", feature_degree=2)
    assert antecedent_candidates(poly) == [(0, 1, 2, 3, 4), (0,)]


def test_set_antecedent_drops_the_rule_base_and_keeps_dtype_and_device():
    m = FractionalTSModel(1, na=2, nb=2, n_rules=3).double()
    m.set_antecedent((0,))
    assert m.antecedent == (0,) and m.n_rules is None and m.n_antecedents == 1
    assert m.z_mean.shape == m.z_std.shape == (1,) and m.z_mean.dtype == torch.float64
    assert float(m.z_std) == 1.0 and float(m.z_mean) == 0.0
    m.set_rules(torch.zeros(2, 1, dtype=torch.float64))
    assert m.scheduler.centers.shape == (2, 1)
    # the model it becomes saves and loads like one built with that antecedent
    built = FractionalTSModel(1, na=2, nb=2, antecedent=(0,)).double()
    built.set_rules(torch.zeros(2, 1, dtype=torch.float64))
    built.load_state_dict(m.state_dict())
    # the rule table says what the centres schedule
    m.consequent.load_solution(torch.zeros(2, 4, dtype=torch.float64))
    assert m.rules().antecedent == ("Δy(k-1)",)
    assert "Rules scheduled by: Δy(k-1)\n" in m.rules().to_markdown()
    assert m.set_antecedent(None).antecedent == (0, 1, 2, 3)
    for bad in ((), (0, 0), (4,), (-1,)):
        with pytest.raises(ValueError, match="distinct indices of φ's 4 columns"):
            m.set_antecedent(bad)


def test_a_candidate_must_beat_the_best_so_far_by_the_margin():
    def tried(*scores):
        return [{"score": s} for s in scores]

    assert _kept(tried(1.0, 0.99, 1.5)) == 0  # a near-tie keeps all of φ
    assert _kept(tried(1.0, 0.9, 0.89, 0.5)) == 3
    assert _kept(tried(1.0, 0.9, 0.885)) == 1  # within 2 % of the best so far, not of the first
    assert _kept(tried(None, 2.0, None)) == 1  # a diverged rule base loses to any other
    assert _kept(tried(None, None)) == 0


def test_antecedent_settings_accept_auto_all_and_columns():
    assert Settings().antecedent == "auto"
    assert Settings(antecedent=[0, 2]).antecedent == (0, 2)
    assert Settings(antecedent=None).antecedent is None
    kind = Settings.__dataclass_fields__["antecedent"].metadata["kind"]
    assert [kind.parse(t) for t in ("auto", "all", "none", "0,2")] == ["auto", None, None, (0, 2)]
    assert kind.metavar == "auto|all|I[,I…]"
    with pytest.raises(TypeError, match="'auto', None or a non-empty sequence"):
        Settings(antecedent="first")


def test_a_narx_is_scheduled_by_its_output_lag():
    """A fractional NARX nonlinear in Δ^α y(k-1) (tanh and a product with Δ^α u(k-1)): all of φ
    as the antecedent (the paper's) spreads the rules over directions the nonlinearity does not
    vary in; "auto" keeps a candidate with Δ^α y(k-1), whose rule base fits the held-out free
    run better, and the test part with it."""
    u, y, _ = fractional_narx(1000, alpha=0.5, seed=1)
    settings = {"na": 2, "nb": 2, "nk": 1, "progress": False}
    paper, _ = identify(u[:500], y[:500], antecedent=None, **settings)
    model, history = identify(u[:500], y[:500], **settings)
    assert 0 in model.antecedent and model.antecedent != paper.antecedent
    tried = {tuple(a["columns"]): a for a in history.antecedents}
    assert list(tried) == antecedent_candidates(paper)
    assert tried[model.antecedent]["score"] < 0.98 * tried[paper.antecedent]["score"]
    assert tried[model.antecedent]["n_rules"] == model.n_rules >= 2
    assert model.settings()["antecedent"] == model.antecedent  # saved, so load rebuilds it

    def test_fit(m):
        with torch.no_grad():
            y_hat = m.simulate(u[500:], y_init=y[:500], u_init=u[:500])
        return float(fit_percent(y[500:], y_hat[0, :, 0]))

    assert test_fit(model) > test_fit(paper) + 1.0


def test_one_rule_compares_nothing():
    u, y, _ = fractional_narx(400, alpha=0.5, seed=2)
    model, history = identify(u, y, na=2, nb=2, nk=1, rules=1, progress=False)
    assert history.antecedents == [] and model.antecedent == tuple(range(model.n_regressors))
