"""Settings: one declaration from which identify's keywords, the CLI flags and the estimator's
parameters are all derived; validation is pure and unknown names are listed."""

from __future__ import annotations

import inspect
from dataclasses import fields

import pytest
import torch

from torchfuzzy import FractionalTSModel, FractionalTSRegressor, Settings, identify
from torchfuzzy.cli import build_parser
from torchfuzzy.identification.settings import setting_fields

NAMES = [f.name for f in fields(Settings)]


def _fit_parser():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return sub.choices["fit"]


def test_every_setting_reaches_identify_the_cli_and_the_estimator():
    sig = inspect.signature(identify).parameters
    assert all(sig[n].default == getattr(Settings(), n) for n in NAMES)
    assert set(NAMES) <= set(inspect.signature(FractionalTSRegressor).parameters)
    fit_defaults = vars(_fit_parser().parse_args(["data.csv", "--out", "o"]))
    for name in NAMES:
        assert fit_defaults[name] == getattr(Settings(), name), name
    assert all(text for *_, text in setting_fields())
    assert "sim_window" in (identify.__doc__ or "")


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        (["--na", "5"], {"na": 5}),
        (["--nb", "2,4"], {"nb": (2, 4)}),
        (["--rules", "auto"], {"rules": "auto"}),
        (["--rules", "4"], {"rules": 4}),
        (["--alpha-bounds", "0.1,1.2"], {"alpha_bounds": (0.1, 1.2)}),
        (["--no-learn-alpha", "--bias"], {"learn_alpha": False, "bias": True}),
        (["--bias", "no"], {"bias": False}),
        (["--no-bias"], {"bias": False}),
        (["--bias", "auto"], {"bias": "auto"}),
        ([], {"bias": "auto", "offset": "mean"}),
        (["--sim-window", "64"], {"sim_window": 64}),
        (["--sim-window", "none"], {"sim_window": None}),
        (["--antecedent", "0,2"], {"antecedent": (0, 2)}),
        (["--holdout", "0.3", "--sim-solver", "adam"], {"holdout": 0.3, "sim_solver": "adam"}),
    ],
)
def test_cli_flags_parse_into_valid_settings(flags, expected):
    args = vars(_fit_parser().parse_args(["data.csv", "--out", "o", *flags]))
    settings = Settings(**{n: args[n] for n in NAMES})
    for name, value in expected.items():
        assert getattr(settings, name) == value


@pytest.mark.parametrize(
    "flags", [["--na", "-1"], ["--rules", "0"], ["--holdout", "1"], ["--solver", "sgd"],
              ["--alpha-bounds", "1.0"], ["--sim-window", "1"], ["--nb", "2,x"],
              ["--bias", "maybe"]]
)
def test_cli_rejects_bad_setting_values(flags, capsys):
    with pytest.raises(SystemExit) as err:
        _fit_parser().parse_args(["data.csv", "--out", "o", *flags])
    assert err.value.code == 2
    assert "error" in capsys.readouterr().err


def test_validation_is_pure_and_normalises_its_own_copy():
    nb = [2, 3]
    bounds = [0.1, 1.2]
    s = Settings(nb=nb, alpha_bounds=bounds, alpha0=1, antecedent=[0, 1])
    assert nb == [2, 3] and bounds == [0.1, 1.2]  # the caller's values are untouched
    assert s.nb == (2, 3) and s.alpha_bounds == (0.1, 1.2) and s.antecedent == (0, 1)
    assert isinstance(s.alpha0, float)
    resolved = s.resolve(n_rows=30, n_regressors=5, bias=False)
    assert resolved.max_rules == 6 and s.max_rules == 20


def test_a_grown_rule_count_keeps_ten_rows_per_consequent_parameter():
    """rules="auto" grows the count only while every consequent parameter has ROWS_PER_PARAMETER
    (10) fitted rows: on the DaISy heating system 5 rules of 19 parameters on 300 rows fitted
    the held-out tail 350 times better than one rule and failed the test part (-470 %)."""
    from torchfuzzy.identification.settings import ROWS_PER_PARAMETER

    assert ROWS_PER_PARAMETER == 10
    resolved = Settings().resolve(n_rows=300, n_regressors=18, bias=True)
    assert resolved.grown_rules == 1 and resolved.max_rules == 15
    assert Settings().resolve(n_rows=750, n_regressors=7, bias=False).grown_rules == 10
    # "auto" counts the constant term it may add
    assert Settings().resolve(n_rows=140, n_regressors=6).grown_rules == 2
    assert Settings(rules=3).resolve(n_rows=300, n_regressors=5).grown_rules == 20


def test_round_trip_through_a_plain_dict():
    s = Settings(nb=(2, 3), rules=4, sim_window=32)
    assert Settings(**s.to_dict()) == s
    assert Settings.from_keywords(s, na=1) == Settings(**{**s.to_dict(), "na": 1})


@pytest.mark.parametrize(
    ("kwargs", "err", "match"),
    [
        ({"max_iters": 3}, TypeError, r"unknown setting\(s\) 'max_iters'; valid names are na, "),
        ({"na": 1.5}, TypeError, r"na must be an int >= 0, got float 1.5"),
        ({"learn_alpha": 1}, TypeError, r"learn_alpha must be True or False"),
        ({"holdout": 1.0}, ValueError, r"holdout must lie in \(0.0, 1.0\)"),
        ({"alpha_bounds": (1.0, 0.5)}, ValueError, r"alpha_bounds must have lo < hi"),
        ({"alpha0": 2.0}, ValueError, r"alpha0=2.0 must lie strictly inside"),
        ({"sim_window": 1}, ValueError, r"sim_window must be None or an int >= 2"),
        ({"rules": "many"}, ValueError, r"rules must be 'auto' or an int >= 1"),
        ({"nb": "3"}, TypeError, r"nb must be an int or a sequence of ints"),
    ],
)
def test_bad_settings_say_what_is_wrong(kwargs, err, match):
    with pytest.raises(err, match=match):
        Settings.from_keywords(**kwargs)


def test_resolve_refuses_more_rules_than_rows():
    with pytest.raises(ValueError, match=r"rules=10 needs 50 consequent parameters"):
        Settings(rules=10).resolve(n_rows=40, n_regressors=5, bias=False)


def test_rule_growth_stops_at_the_count_the_rows_support():
    """A held-out score that keeps falling with the count still stops at ``grown_rules``."""
    from torchfuzzy.identification.rules import _grow_from_one
    from torchfuzzy.identification.settings import Resolved

    g = torch.Generator().manual_seed(0)
    Z = torch.randn(200, 2, generator=g, dtype=torch.float64)
    calls = []

    def score(centers, widths):
        calls.append(centers.shape[0])
        return 1.0 / centers.shape[0]

    *_, search = _grow_from_one(Z, score, Settings(), Resolved(max_rules=20, grown_rules=3))
    assert calls == [1, 2, 3] and [s["n_clusters"] for s in search] == [1, 2, 3]


def test_one_tail_earlier_splits_each_recording_at_its_held_out_start():
    from torchfuzzy.identification.run import TrainingData

    u, y = torch.zeros(2, 100, 1), torch.zeros(2, 100, 1)
    data = TrainingData(u, y, [60, 50], 2, lengths=[100, 80])  # tails of 38 and 28 rows
    early = data.earlier()
    assert early.lengths == (62, 52) and early.n_fit == (22, 22)
    assert early.held.sum(1).tolist() == [38, 28] == data.held.sum(1).tolist()
    assert early.u.shape[1] == 62
    assert TrainingData(u, y, 40, 2).earlier() is None  # 40 fitted rows, 58 held out


def test_the_rule_growth_scores_the_tail_and_one_tail_earlier(monkeypatch):
    """rule_score="free_run": each count's score is the mean of its held-out free-run MSE on
    the tail and one tail earlier, so a rule base has to hold on both."""
    from torchfuzzy.identification import rules
    from torchfuzzy.identification.run import TrainingData
    from torchfuzzy.identification.settings import Resolved

    def scorer(model, data, ridge, stable_rules=True, own=False):
        early = data.y.shape[1] < 100
        # more rules fit the tail better and one tail earlier worse
        return lambda c, w: (3.0 + c.shape[0]) if early else 4.0 / c.shape[0]

    monkeypatch.setattr(rules, "free_run_scorer", scorer)
    g = torch.Generator().manual_seed(0)
    u = torch.randn(1, 100, 1, generator=g, dtype=torch.float64)
    y = torch.randn(1, 100, 1, generator=g, dtype=torch.float64)
    model = FractionalTSModel(1, 1, 1, 1, alpha=0.5).double()
    data = TrainingData(u, y, 70, model.max_lag)
    model.fit_standardization(data.u, data.y, rows=data.real)
    centers, _, search, _ = rules.choose_rules(model, data, Settings(), Resolved(20, 5))
    assert [r["score"] for r in search] == [4.0, 3.5, (4.0 / 3 + 6.0) / 2, 4.0]
    assert centers.shape[0] == 2  # then two counts in a row without 2 % less: growth ends
