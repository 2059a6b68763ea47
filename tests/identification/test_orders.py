"""Orders for a rule base: smaller structures than the linear search's, where rules pay."""

from __future__ import annotations

import math

import torch

from torchfuzzy import FractionalTSModel, fractional_narx, identify
from torchfuzzy.identification import orders
from torchfuzzy.identification.history import FitHistory
from torchfuzzy.identification.settings import Settings
from torchfuzzy.identification.structure import Structure
from torchfuzzy.metrics import fit_percent


def _fitted(n_rules: int, score: float | None, antecedent=None) -> tuple:
    model = FractionalTSModel(1, na=2, nb=2, antecedent=antecedent)
    model.set_rules(torch.zeros(n_rules, model.n_antecedents))
    history = FitHistory(rule_search=[{"n_clusters": 1, "score": 9.0},
                                      {"n_clusters": n_rules, "score": score}])
    return model, None, None, history


def test_the_kept_rule_base_is_scored_by_its_antecedent_or_its_count():
    model, _, _, history = _fitted(3, 0.5)
    assert orders.rule_score(model, history) == 0.5  # no antecedent compared: the count's
    history.antecedents = [{"columns": [0, 1, 2, 3], "score": 0.7},
                           {"columns": [0], "score": 0.4}]
    assert orders.rule_score(model, history) == 0.7  # all of φ was kept
    scheduled = FractionalTSModel(1, na=2, nb=2, antecedent=(0,))
    scheduled.set_rules(torch.zeros(3, 1))
    assert orders.rule_score(scheduled, history) == 0.4
    history.antecedents[1]["score"] = None  # diverged
    assert math.isinf(orders.rule_score(scheduled, history))


def _compare(fitted, scores, s=None, ranking_error=False):
    """compare_orders with a linear winner (8, 7) and smaller structures whose rule bases score
    ``scores`` (None: too few rows, ValueError)."""
    winner = Structure(8, (7,), (1,), 0.6)
    smaller = [Structure(3, (3,), (1,), 0.6), Structure(8, (7,), (1,), 0.6),  # the winner again
               Structure(2, (3,), (1,), 0.5), Structure(2, (2,), (1,), 0.5)]
    asked = []

    def ranking():
        if ranking_error:
            raise ValueError("every candidate diverges")
        return smaller

    def initialise(st):
        asked.append((st.na, st.nb))
        score = scores[len(asked) - 1]
        if score is None:
            raise ValueError("too few rows")
        return _fitted(2, score)

    kept, _, report = orders.compare_orders(s or Settings(), winner, fitted, ranking,
                                                 initialise)
    return kept, report, asked


def test_a_smaller_structure_is_kept_only_beating_the_winner_by_the_margin():
    fitted = _fitted(2, 1.0)
    kept, report, asked = _compare(fitted, [0.99, 0.9])
    # the two best smaller structures other than the winner, each with its rule base
    assert asked == [(3, (3,)), (2, (3,))] == [(t["na"], tuple(t["nb"])) for t in
                                               report["tried"][1:]]
    assert (kept.na, kept.nb) == (2, (3,)) and report["kept"] == {"na": 2, "nb": [3], "nk": [1]}
    assert report["tried"][0]["score"] == 1.0 and report["tried"][0]["na"] == 8
    kept, report, _ = _compare(fitted, [0.99, 0.985])  # near-ties keep the linear winner
    assert (kept.na, kept.nb) == (8, (7,)) and report["kept"]["na"] == 8
    kept, report, _ = _compare(fitted, [None, 0.5])  # a candidate that cannot be fitted drops
    assert (kept.na, kept.nb) == (2, (3,)) and len(report["tried"]) == 2
    kept, report, asked = _compare(fitted, [], ranking_error=True)
    assert kept.na == 8 and asked == [] and len(report["tried"]) == 1


def test_orders_are_compared_only_for_a_nonlinear_rule_base_on_searched_orders():
    one_rule = _fitted(1, 1.0)
    kept, report, asked = _compare(one_rule, [0.1, 0.1])
    assert kept.na == 8 and report is None and asked == []  # a linear plant: nothing tried
    for s in (Settings(na=8), Settings(nb=7), Settings(rules=3), Settings(rule_score="one_step"),
              Settings(antecedent=[0])):
        kept, report, asked = _compare(_fitted(2, 1.0), [0.1, 0.1], s=s)
        assert kept.na == 8 and report is None and asked == [], s
    assert orders.applies(Settings(antecedent=None), _fitted(2, 1.0)[0])


def test_long_recordings_keep_the_linear_orders():
    """Beyond AUTO_MIN_ROWS fitted rows (windowed held-out runs) each rule base costs tens of
    seconds: the orders are not compared there."""
    from torchfuzzy.identification.run import TrainingData
    from torchfuzzy.identification.simulation import AUTO_MIN_ROWS

    model = _fitted(2, 1.0)[0]

    def data(n_fit):
        n = n_fit + 100
        return TrainingData(torch.zeros(1, n, 1), torch.zeros(1, n, 1), n_fit, 2)

    assert orders.applies(Settings(), model, data(AUTO_MIN_ROWS))
    assert not orders.applies(Settings(), model, data(AUTO_MIN_ROWS + 1))
    fitted = (model, data(AUTO_MIN_ROWS + 1), None, _fitted(2, 1.0)[3])
    kept, report, asked = _compare(fitted, [0.1, 0.1])
    assert kept.na == 8 and report is None and asked == []


def test_a_narx_gets_its_own_orders_and_order():
    """The fractional NARX (α = 0.5, two output lags): the linear search picks na = 8, nb = 7 for
    it; a rule base on one of the smaller structures that search ranks best wins the held-out
    free run, with α at the true order, and the test part is better than at the linear orders
    with the same constant term (the rules' constant, :mod:`.constant`, already takes α near
    0.5 at na = 8: without it α̂ is 0.60 there and the test fit 3 points lower)."""
    u, y, _ = fractional_narx(1000, alpha=0.5, seed=1)
    model, history = identify(u[:500], y[:500], progress=False)
    linear = history.structure["best"]
    compared = history.structure["orders_with_rules"]
    assert (linear["na"], linear["nb"]) == (8, [7])  # the linear winner, still reported
    assert compared["tried"][0]["na"] == 8 and len(compared["tried"]) == 3
    assert model.na <= orders.SMALL_ORDER and max(model.nb) <= orders.SMALL_ORDER
    assert compared["kept"] == {"na": model.na, "nb": list(model.nb), "nk": list(model.nk)}
    assert abs(float(model.alpha.detach()) - 0.5) < 0.02
    fixed, _ = identify(u[:500], y[:500], na=8, nb=7, nk=1, bias=model.bias, progress=False)

    def test_fit(m):
        with torch.no_grad():
            y_hat = m.simulate(u[500:], y_init=y[:500], u_init=u[:500])
        return float(fit_percent(y[500:], y_hat[0, :, 0]))

    assert test_fit(model) > test_fit(fixed)
