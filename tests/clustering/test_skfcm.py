"""Tests of torchfuzzy.clustering.skfcm: SKFCM's growth of the rule count and its stop rules."""

from __future__ import annotations

import json
import math
import warnings

import pytest
import torch

from torchfuzzy.clustering import (
    CRITERIA,
    SKFCM,
    STOP_RULES,
    StopRule,
    kmeans,
    satisfactory_candidates,
)
from torchfuzzy.clustering.skfcm import (
    CANDIDATES,
    COLLAPSE,
    MAX_CLUSTERS,
    N_SAMPLES,
    STOP_REASONS,
    Decision,
    GrowthStep,
)

from ._data import blobs, load_script, match_error, standardise


def test_skfcm_three_clusters_objective_criterion():
    Z, true = blobs()
    Zs = standardise(Z)
    # delta=3 gives 2 candidates, so growth to 3 is exercised
    est = SKFCM(delta=3.0, alpha_w=0.5, criterion="objective", objective_threshold=0.3).fit(Zs)
    assert est.candidates_.centers.shape[0] == 2
    assert est.n_clusters_ == 3
    assert est.stop_reason_ == "threshold"
    assert [h["n_clusters"] for h in est.history_] == [2, 3]
    assert est.history_[-1]["objective_per_sample"] <= 0.3 < est.history_[0]["objective_per_sample"]
    true_s = (true - Z.mean(0)) / Z.std(0)
    assert match_error(est.cluster_centers_, true_s) < 0.1
    assert torch.allclose(est.membership_.sum(1), torch.ones(450, dtype=torch.float64))
    assert est.widths_.shape == (3,)
    assert math.isclose(float(est.objective_[-1]), est.history_[-1]["objective"])


def test_skfcm_three_clusters_score_criterion():
    Z, true = blobs()
    Zs = standardise(Z)
    true_s = (true - Z.mean(0)) / Z.std(0)
    calls = []

    def score(centers, widths):
        # a stand-in for the held-out error: distance to the true centres plus a cost per rule
        calls.append(centers.shape[0])
        return match_error(centers, true_s) + 0.01 * centers.shape[0]

    est = SKFCM(delta=3.0, alpha_w=0.5).fit(Zs, score=score)
    assert est.n_clusters_ == 3
    assert est.stop_reason_ == "no_improvement"
    assert calls == [2, 3, 4]
    assert est.history_[1]["score"] == min(h["score"] for h in est.history_)


def test_skfcm_is_bit_identical_across_runs(dtype):
    Z, _ = blobs(dtype)
    Zs = standardise(Z)
    kw = dict(delta=3.0, criterion="objective", objective_threshold=0.05, max_clusters=5)
    with pytest.warns(UserWarning, match="still above objective_threshold"):
        a = SKFCM(**kw).fit(Zs)
    with pytest.warns(UserWarning, match="still above objective_threshold"):
        b = SKFCM(**kw).fit(Zs.clone())
    assert a.cluster_centers_.dtype == dtype
    assert a.n_clusters_ == b.n_clusters_
    for name in ("cluster_centers_", "membership_", "widths_", "objective_", "kmeans_centers_"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    assert a.history_ == b.history_


def test_skfcm_reports_collapse_on_6d_gaussian():
    # FCM with m = 2 in dimension >= 5 pulls distinct K-means centres onto the grand mean.
    g = torch.Generator().manual_seed(0)
    Z = torch.randn(1500, 6, generator=g, dtype=torch.float64)
    km = kmeans(Z, satisfactory_candidates(Z, delta=2.0).centers)
    assert torch.pdist(km.centers).min() > 0.5  # K-means centres are distinct
    with pytest.warns(UserWarning, match="collapsed"):
        est = SKFCM(delta=2.0, criterion="objective", objective_threshold=0.0).fit(Z)
    assert est.stop_reason_ == "collapse"
    rep = est.collapse_
    assert rep is not None and rep["pairs"]
    assert rep["min_distance"] < rep["threshold"]
    assert est.history_[-1]["collapsed"]
    # reported, not merged: all centres are still there
    assert est.cluster_centers_.shape[0] == est.kmeans_centers_.shape[0] == rep["n_clusters"]
    assert torch.pdist(est.cluster_centers_).min() < 0.05 * math.sqrt(6)


def test_skfcm_collapse_ends_growth_and_keeps_last_good_fit():
    # Two separated 6-D Gaussian blobs: c = 2 is fine, c = 3 puts two centres in one blob,
    # where FCM with m = 2 collapses them.
    # (Not standardised: that would shrink the separation to 2 of 6 unit dimensions, and FCM
    # then collapses all centres to the grand mean at once.)
    Z, _ = blobs(centers=[[0.0] * 6, [20.0] + [0.0] * 5], n_per=500)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a collapse after a good fit ends growth quietly
        est = SKFCM(delta=8.0, criterion="objective", objective_threshold=0.0).fit(Z)
    assert [h["collapsed"] for h in est.history_] == [False, True]
    assert est.stop_reason_ == "collapse"
    assert est.collapse_ is not None and est.collapse_["n_clusters"] == 3
    assert est.n_clusters_ == 2


def test_skfcm_works_on_float32_and_large_d():
    g = torch.Generator().manual_seed(1)
    Z = torch.randn(300, 20, generator=g).float()
    Z[:150] += 6
    est = SKFCM(delta=5.0, criterion="objective", objective_threshold=1e9).fit(standardise(Z))
    assert est.cluster_centers_.dtype == torch.float32
    assert est.n_clusters_ >= 2 and torch.isfinite(est.membership_).all()


def test_skfcm_works_with_its_defaults():
    # Without a score or a threshold there is nothing to grow on: the satisfactory-FCM count
    # (delta=1 gives the three blobs) is kept, refined by K-means and FCM.
    Z, true = blobs()
    Zs = standardise(Z)
    est = SKFCM().fit(Zs)
    assert est.criterion == "auto"
    assert est.stop_reason_ == CANDIDATES
    assert est.n_clusters_ == est.candidates_.centers.shape[0] == 3
    assert [h["n_clusters"] for h in est.history_] == [3] and est.history_[0]["score"] is None
    assert match_error(est.cluster_centers_, (true - Z.mean(0)) / Z.std(0)) < 0.1
    # unit-variance blobs: s ≈ sqrt(2)·σ, σ the blob's spread in standardised units
    sigma = Z.std(0).reciprocal().square().mean().sqrt()
    assert torch.allclose(est.widths_, math.sqrt(2) * sigma.expand(3), rtol=0.1), est.widths_
    assert torch.allclose(est.membership_.sum(1), torch.ones(450, dtype=torch.float64))


def test_auto_criterion_is_the_rule_that_fit_is_given_the_means_for():
    Zs = standardise(blobs()[0])

    def score(centers, widths):
        return float(widths.mean()) + 0.05 * centers.shape[0]

    cases = [
        (dict(), dict(score=score), "score"),
        (dict(objective_threshold=0.3), dict(), "objective"),
        (dict(objective_threshold=0.3), dict(score=score), "score"),
        (dict(), dict(), "candidates"),
    ]
    for settings, fit_kw, rule in cases:
        auto = SKFCM(delta=3.0, **settings).fit(Zs, **fit_kw)
        named = SKFCM(delta=3.0, criterion=rule, **settings).fit(Zs, **fit_kw)
        assert torch.equal(auto.cluster_centers_, named.cluster_centers_), rule
        assert auto.history_ == named.history_ and auto.stop_reason_ == named.stop_reason_


def test_init_stores_settings_only():
    est = SKFCM(criterion="nonsense", m=-1)  # nothing checked before fit
    assert est.criterion == "nonsense" and est.m == -1
    assert not hasattr(est, "cluster_centers_")


def test_bad_inputs_skfcm(Z):
    with pytest.raises(ValueError, match="valid values are 'score', 'objective'"):
        SKFCM(criterion="bic").fit(Z)
    with pytest.raises(ValueError, match=r"needs fit\(Z, score=\.\.\.\)"):
        SKFCM(criterion="score").fit(Z)
    with pytest.raises(ValueError, match=r"needs fit\(Z, score=\.\.\.\).*got int"):
        SKFCM().fit(Z, score=3)  # "auto" takes any score as a request for the score rule
    with pytest.raises(ValueError, match="objective_threshold"):
        SKFCM(criterion="objective").fit(Z)
    with pytest.raises(ValueError, match="m must lie in"):
        SKFCM(m=1.0, criterion="objective", objective_threshold=1.0).fit(Z)
    const = Z.clone()
    const[:, 1] = 3.0
    with pytest.raises(ValueError, match=r"constant feature column\(s\) \[1\]"):
        SKFCM(criterion="objective", objective_threshold=1.0).fit(const)


def test_duplicate_points_are_fine(Z):
    dup = torch.cat([Z, Z, Z[:10]])
    est = SKFCM(delta=3.0, criterion="objective", objective_threshold=0.3).fit(dup)
    assert est.n_clusters_ == 3


def test_clustering_study_smoke(tmp_path):
    pytest.importorskip("matplotlib")
    study = load_script("clustering_study")
    out = tmp_path / "study"
    study.main(["--quick", "--out", str(out)])
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["skfcm"]["n_clusters_spread"] == 0
    assert metrics["skfcm"]["objective_spread"] == 0.0
    assert (out / "clustering_study.png").is_file()


# ----------------------------------------------------------------------------- stop-rule contract


class TestStopRuleContract:
    """What every rule in STOP_RULES must do inside SKFCM (GPyTorch's base-test-case pattern,
    parametrised over the registry, so a newly registered rule is covered without a new test).

    Each rule gets every input a rule can use: a score, an objective threshold, a cap."""

    MAX_CLUSTERS = 4

    @pytest.fixture(params=sorted(STOP_RULES))
    def name(self, request):
        return request.param

    @staticmethod
    def score(centers, widths):
        return float(widths.mean()) + 0.05 * centers.shape[0]

    def make(self, name):
        return SKFCM(
            delta=3.0, criterion=name, objective_threshold=0.3, max_clusters=self.MAX_CLUSTERS
        )

    def fit(self, name, Z):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # e.g. a threshold not met at the cap
            return self.make(name).fit(Z, score=self.score)

    def test_rule_is_a_documented_stop_rule(self, name):
        rule = STOP_RULES[name]
        assert issubclass(rule, StopRule)
        assert isinstance(CRITERIA[name], str) and CRITERIA[name] == rule.description
        with pytest.raises(ValueError, match=repr(name)):
            SKFCM(criterion=f"not-{name}").fit(standardise(blobs()[0]), score=self.score)

    def test_fit_gives_consistent_fitted_attributes(self, name, dtype):
        Z = standardise(blobs(dtype)[0])
        est = self.make(name)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            assert est.fit(Z, score=self.score) is est
        c, (N, d) = est.n_clusters_, Z.shape
        assert est.stop_reason_ in STOP_REASONS
        assert est.cluster_centers_.shape == est.kmeans_centers_.shape == (c, d)
        assert est.cluster_centers_.dtype == est.widths_.dtype == dtype
        assert est.membership_.shape == (N, c)
        tol = 1e-5 if dtype == torch.float32 else 1e-12
        assert torch.allclose(est.membership_.sum(1), torch.ones(N, dtype=dtype), atol=tol)
        assert est.widths_.shape == (c,) and bool((est.widths_ > 0).all())

    def test_history_grows_by_one_within_the_cap_and_holds_the_chosen_fit(self, name):
        est = self.fit(name, standardise(blobs()[0]))
        cs = [h["n_clusters"] for h in est.history_]
        c0 = est.candidates_.centers.shape[0]
        assert cs == list(range(c0, c0 + len(cs))) and cs[-1] <= self.MAX_CLUSTERS
        chosen = [h for h in est.history_ if h["n_clusters"] == est.n_clusters_]
        assert len(chosen) == 1 and not chosen[0]["collapsed"]
        assert chosen[0]["objective"] == float(est.objective_[-1])
        if est.stop_reason_ == MAX_CLUSTERS:
            assert cs[-1] == self.MAX_CLUSTERS

    def test_fit_is_deterministic(self, name):
        Z = standardise(blobs()[0])
        a, b = self.fit(name, Z), self.fit(name, Z.clone())
        assert torch.equal(a.cluster_centers_, b.cluster_centers_)
        assert torch.equal(a.widths_, b.widths_)
        assert a.history_ == b.history_ and a.stop_reason_ == b.stop_reason_

    def test_decide_answers_with_a_decision(self, name):
        est = self.make(name)
        rule = STOP_RULES[name].from_settings(est, self.score)
        Z = standardise(blobs()[0])
        for c in (2, 3, self.MAX_CLUSTERS):
            centers = Z[:c].clone()
            widths = torch.ones(c, dtype=Z.dtype)
            step = GrowthStep(c, centers, widths, 1.0 / c, self.MAX_CLUSTERS)
            verdict = rule.decide(step)
            assert isinstance(verdict, Decision) and isinstance(verdict.keep, bool)
            assert verdict.stop is None or verdict.stop in STOP_REASONS
            assert verdict.stop not in (COLLAPSE, MAX_CLUSTERS, N_SAMPLES)  # the loop's
            assert verdict.score is None or isinstance(verdict.score, float)
            assert verdict.warning is None or isinstance(verdict.warning, str)
            if verdict.stop is not None:
                break
