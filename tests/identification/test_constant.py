"""The constant term of a rule base, compared with the rules (``bias="auto"``)."""

from __future__ import annotations

import torch

from torchfuzzy import FractionalTSModel, identify
from torchfuzzy.identification import constant
from torchfuzzy.identification.history import FitHistory
from torchfuzzy.identification.settings import Settings
from torchfuzzy.identification.structure import Structure
from torchfuzzy.metrics import fit_percent

from .ident_helpers import saturating_sensor


def _fitted(n_rules: int, score: float | None, bias: bool = False, data=None) -> tuple:
    model = FractionalTSModel(1, na=2, nb=2, bias=bias)
    model.set_rules(torch.zeros(n_rules, model.n_antecedents))
    history = FitHistory(rule_search=[{"n_clusters": 1, "score": 9.0},
                                      {"n_clusters": n_rules, "score": score}])
    return model, data, None, history


def _compare(fitted, score, s=None, bias=False):
    """compare_constant on a structure with constant ``bias`` whose rule base is ``fitted``; the
    other constant's rule base scores ``score`` (None: too few rows, ValueError)."""
    winner = Structure(2, (2,), (1,), 0.5, bias=bias)
    asked = []

    def initialise(st):
        asked.append(st)
        if score is None:
            raise ValueError("too few rows")
        return _fitted(3, score, st.bias)

    kept, kept_fitted, report = constant.compare_constant(
        s or Settings(), winner, fitted, initialise
    )
    return kept, kept_fitted, report, asked


def test_the_other_constant_is_kept_only_beating_the_margin():
    fitted = _fitted(2, 1.0)
    kept, kept_fitted, report, asked = _compare(fitted, 0.9)
    # the same structure, only the constant changed, with its own rule base
    assert [(st.na, st.nb, st.nk, st.alpha0, st.bias) for st in asked] == [
        (2, (2,), (1,), 0.5, True)
    ]
    assert kept.bias and kept_fitted[0].bias and report["kept"] is True
    assert [(t["bias"], t["n_rules"], t["score"]) for t in report["tried"]] == [
        (False, 2, 1.0), (True, 3, 0.9)
    ]
    kept, kept_fitted, report, _ = _compare(fitted, 0.985)  # a near-tie keeps the search's
    assert not kept.bias and kept_fitted is fitted and report["kept"] is False
    kept, kept_fitted, report, _ = _compare(fitted, None)  # cannot be fitted: not a candidate
    assert not kept.bias and kept_fitted is fitted and len(report["tried"]) == 1
    # the other way round: a constant the linear search kept can be dropped
    kept, _, report, asked = _compare(_fitted(2, 1.0, bias=True), 0.5, bias=True)
    assert not asked[0].bias and not kept.bias and report["kept"] is False


def test_the_constant_is_compared_only_for_an_automatic_constant_and_several_rules():
    kept, _, report, asked = _compare(_fitted(1, 1.0), 0.1)
    assert report is None and asked == [] and not kept.bias  # one rule: the search compared
    for s in (Settings(bias=False), Settings(bias=True), Settings(rules=3),
              Settings(rule_score="one_step")):
        kept, _, report, asked = _compare(_fitted(2, 1.0), 0.1, s=s)
        assert report is None and asked == [], s
    # fixed orders or antecedent do not matter: φ's columns are the same with a constant
    assert constant.applies(Settings(na=2, nb=2, nk=1, antecedent=[0]), _fitted(2, 1.0)[0])


def test_long_recordings_keep_the_searched_constant():
    from torchfuzzy.identification.run import TrainingData
    from torchfuzzy.identification.simulation import AUTO_MIN_ROWS

    def data(n_fit):
        n = n_fit + 100
        return TrainingData(torch.zeros(1, n, 1), torch.zeros(1, n, 1), n_fit, 2)

    assert constant.applies(Settings(), _fitted(2, 1.0)[0], data(AUTO_MIN_ROWS))
    kept, _, report, asked = _compare(_fitted(2, 1.0, data=data(AUTO_MIN_ROWS + 1)), 0.1)
    assert report is None and asked == [] and not kept.bias


def test_a_saturating_sensor_gets_affine_rules():
    """A Wiener plant whose one-rule search keeps no constant: with rules, local models that are
    tangents of the saturation (a constant each) win the held-out free run, and the test part
    follows."""
    u, y = saturating_sensor(600, seed=1)
    model, history = identify(u[:300], y[:300], progress=False)
    compared = history.structure["constant_with_rules"]
    assert [t["bias"] for t in compared["tried"]] == [False, True]
    assert compared["kept"] is True and model.bias and model.n_rules > 1
    scores = [t["score"] for t in compared["tried"]]
    assert scores[1] < (1.0 - constant.CONSTANT_MARGIN) * scores[0]
    plain, _ = identify(u[:300], y[:300], bias=False, progress=False)

    def test_fit(m):
        with torch.no_grad():
            y_hat = m.simulate(u[300:], y_init=y[:300], u_init=u[:300])
        return float(fit_percent(y[300:], y_hat[0, :, 0]))

    assert test_fit(model) > test_fit(plain) + 5.0
