"""Input features for a rule base (``input_features="auto"``): a basis must pay with rules too."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from torchfuzzy import FractionalTSModel, identify
from torchfuzzy.identification import basis
from torchfuzzy.identification.history import FitHistory
from torchfuzzy.identification.settings import Settings
from torchfuzzy.identification.structure import Structure
from torchfuzzy.metrics import fit_percent


def _result(score: float | None, features: str | None, n_rules: int = 2, data=None,
            na: int = 2) -> tuple:
    structure = Structure(na, (2,), (1,), 0.5, report={"input_features": features or "none"},
                          features=features)
    model = FractionalTSModel(1, na=2, nb=2, input_features=features)
    model.set_rules(torch.zeros(n_rules, model.n_antecedents))
    history = FitHistory(rule_search=[{"n_clusters": 1, "score": 9.0},
                                      {"n_clusters": n_rules, "score": score}])
    return structure, (model, data, None, history), dict(structure.report)


def _compare(score, plain_score, s=None, plain=True, data=None):
    """compare_basis on a rule base with the cubic basis scoring ``score`` and the plain
    structure's scoring ``plain_score`` (``"error"``: it cannot be built)."""
    result = _result(score, "poly", data=data)
    asked = []

    def rule_base(st):
        asked.append(st)
        if plain_score == "error":
            raise ValueError("too few rows")
        return _result(plain_score, None, n_rules=3, na=st.na)

    plain_structure = Structure(3, (2,), (1,), 0.4) if plain else None
    kept = basis.compare_basis(s or Settings(input_features="auto"), result, plain_structure,
                               rule_base)
    return result, kept, asked


def test_a_basis_is_kept_only_beating_the_plain_rule_base_by_the_margin():
    result, kept, asked = _compare(0.5, 1.0)
    assert [(st.na, st.features) for st in asked] == [(3, None)]  # the plain structure's own
    assert kept[0] is result[0] and kept[1] is result[1]
    compared = kept[2]["features_with_rules"]
    assert compared["kept"] == "poly"
    assert [(t["features"], t["n_rules"], t["score"]) for t in compared["tried"]] == [
        ("none", 3, 1.0), ("poly", 2, 0.5)
    ]
    assert kept[2]["input_features"] == "poly"  # the kept structure's own report, extended
    _, kept, _ = _compare(0.985, 1.0)  # a near-tie keeps the paper's φ
    assert kept[0].features is None and kept[0].na == 3
    assert kept[2]["input_features"] == "none" and kept[2]["features_with_rules"]["kept"] == "none"
    _, kept, _ = _compare(None, 1.0)  # the basis's rule base diverged
    assert kept[0].features is None
    _, kept, _ = _compare(0.5, None)  # the plain one diverged
    assert kept[0].features == "poly"
    assert kept[2]["features_with_rules"]["tried"][0]["score"] is None
    _, kept, _ = _compare(None, None)  # both: the simpler
    assert kept[0].features is None
    result, kept, _ = _compare(0.5, "error")  # no plain rule base: nothing compared
    assert kept is result


def test_a_basis_is_compared_only_where_auto_chose_it_and_the_rules_are_grown():
    result, kept, asked = _compare(0.5, 0.1, plain=False)  # no basis was kept: nothing to do
    assert kept is result and asked == []
    for s in (Settings(input_features="poly"), Settings(input_features="auto", rules=3),
              Settings(input_features="auto", rule_score="one_step")):
        result, kept, asked = _compare(0.5, 0.1, s=s)
        assert kept is result and asked == [], s


def test_long_recordings_keep_the_searched_basis():
    from torchfuzzy.identification.run import TrainingData
    from torchfuzzy.identification.simulation import AUTO_MIN_ROWS

    def data(n_fit):
        n = n_fit + 100
        return TrainingData(torch.zeros(1, n, 1), torch.zeros(1, n, 1), n_fit, 2)

    assert basis.applies(Settings(input_features="auto"), data(AUTO_MIN_ROWS))
    result, kept, asked = _compare(1.0, 0.1, data=data(AUTO_MIN_ROWS + 1))
    assert kept is result and asked == []


def test_on_ph_the_rules_refuse_the_cubic_basis_and_take_a_constant(ph_path: Path):
    """DaISy pH (a titration curve between two flows and the output): with input_features="auto"
    the linear search keeps the cubic basis, whose rule base stays at one rule; the rule base
    without it, with a constant per rule (local affine models), scores lower on the held-out
    free run and is kept, and its test free run beats the best linear peer's (N4SID, −86.6 %,
    SPEC §5.3) by far."""
    table = np.loadtxt(ph_path)
    u, y = torch.from_numpy(table[:, :2]), torch.from_numpy(table[:, 2])
    model, history = identify(u[:1000], y[:1000], input_features="auto", progress=False)
    compared = history.structure["features_with_rules"]
    assert [t["features"] for t in compared["tried"]] == ["none", "poly"]
    plain, cubic = (t["score"] for t in compared["tried"])
    assert plain < (1.0 - basis.BASIS_MARGIN) * cubic and cubic is not None
    assert compared["kept"] == "none" and model.features is None
    assert history.structure["input_features"] == "none"
    assert history.structure["constant_with_rules"]["kept"] is True and model.bias
    with torch.no_grad():
        y_hat = model.simulate(u[1000:], y_init=y[:1000], u_init=u[:1000])
    assert math.isfinite(fit := float(fit_percent(y[1000:], y_hat[0, :, 0]))) and fit > 0.0


def test_a_refused_finer_partition_falls_back_on_the_coarser_ones_it_replaced():
    """feature_sets="auto": five sets may win the linear search by what rules would buy three;
    where the rules refuse the finer partition, the coarser ones get a rule base in turn."""

    def partition(sets: int) -> Structure:
        return Structure(2, (2,), (1,), 0.5, report={"input_features": "partition"},
                         features="partition", feature_sets=sets)

    def run(scores: dict) -> tuple:
        finer = _result(scores[5], "partition")
        finer = (partition(5), *finer[1:])
        asked = []

        def rule_base(st):
            asked.append((st.features, st.feature_sets))
            got = _result(scores[st.feature_sets], st.features, n_rules=3)
            return (st, *got[1:])

        kept = basis.compare_basis(Settings(input_features="auto"), finer,
                                   Structure(3, (2,), (1,), 0.4), rule_base,
                                   [partition(3)])
        return finer, kept, asked

    finer, kept, asked = run({None: 1.0, 5: 0.99, 3: 0.5})  # five refused, three kept
    assert asked == [(None, None), ("partition", 3)]
    assert kept[0].feature_sets == 3 and kept[2]["features_with_rules"]["kept"] == "partition"
    tried = kept[2]["features_with_rules"]["tried"]
    assert [(t["features"], t.get("sets"), t["score"]) for t in tried] == [
        ("none", None, 1.0), ("partition", 5, 0.99), ("partition", 3, 0.5)]
    finer, kept, asked = run({None: 1.0, 5: 0.5, 3: 0.1})  # five kept: three never built
    assert kept[0] is finer[0] and asked == [(None, None)]
    _, kept, asked = run({None: 1.0, 5: 0.99, 3: 0.995})  # both refused: the plain φ
    assert kept[0].features is None and len(kept[2]["features_with_rules"]["tried"]) == 3
