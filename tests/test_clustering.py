"""Tests of torchfuzzy.clustering: K-means, FCM, satisfactory candidates, SKFCM."""

from __future__ import annotations

import importlib.util
import json
import math
import sys
import warnings
from pathlib import Path

import pytest
import torch

from torchfuzzy.clustering import (
    SKFCM,
    SatisfactoryFCM,
    fcm,
    fcm_membership,
    fuzzy_widths,
    kmeans,
    satisfactory_candidates,
)

TRUE_CENTERS = [[0.0, 0.0, 0.0], [8.0, 8.0, 0.0], [0.0, 8.0, 8.0]]


def blobs(dtype=torch.float64, n_per=150, seed=0, spread=1.0, centers=None):
    g = torch.Generator().manual_seed(seed)
    true = torch.tensor(TRUE_CENTERS if centers is None else centers, dtype=torch.float64)
    Z = torch.cat(
        [
            c + spread * torch.randn(n_per, true.shape[1], generator=g, dtype=torch.float64)
            for c in true
        ]
    )
    return Z.to(dtype), true.to(dtype)


def standardise(Z):
    return (Z - Z.mean(0)) / Z.std(0)


def match_error(found, true):
    """Largest distance from a true centre to its nearest found centre."""
    return float(torch.cdist(true, found).min(1).values.max())


def weighted_max(Z, centers, weights):
    return float((torch.cdist(Z, centers) * weights).min(1).values.max())


# ----------------------------------------------------------------------------- K-means, FCM


def test_kmeans_recovers_blob_centres(dtype):
    Z, true = blobs(dtype)
    init = Z[[0, 1, 2]]  # all three from the first blob: Lloyd has to move them apart
    res = kmeans(Z, init)
    assert res.centers.dtype == dtype and res.labels.dtype == torch.int64
    assert res.converged
    assert match_error(res.centers, true) < 0.3
    # labels and inertia belong to the returned centres
    D = torch.cdist(Z, res.centers) ** 2
    assert torch.equal(res.labels, D.argmin(1))
    assert math.isclose(res.inertia, float(D.min(1).values.sum()), rel_tol=1e-4)


def test_kmeans_empty_cluster_is_relocated_deterministically():
    Z, _ = blobs()
    far = torch.full((1, 3), 1e3, dtype=torch.float64)  # a centre that no sample is nearest to
    init = torch.cat([Z[:2], far])
    res = kmeans(Z, init, max_iter=1)
    assert torch.isfinite(res.centers).all()
    assert not torch.equal(res.centers[2], far[0])
    kept = kmeans(Z, init, max_iter=1, empty="keep")
    assert torch.equal(kept.centers[2], far[0])
    again = kmeans(Z, init, max_iter=1)
    assert torch.equal(res.centers, again.centers)


def test_fcm_recovers_blob_centres_and_memberships_sum_to_one(dtype):
    Z, true = blobs(dtype)
    res = fcm(Z, Z[[0, 200, 400]])
    assert res.centers.dtype == dtype and res.membership.dtype == dtype
    assert res.converged
    assert match_error(res.centers, true) < 0.3
    tol = 1e-5 if dtype == torch.float32 else 1e-12
    assert torch.allclose(res.membership.sum(1), torch.ones(Z.shape[0], dtype=dtype), atol=tol)
    assert (res.membership >= 0).all()
    # the membership belongs to the returned centres (eq 17)
    assert torch.allclose(res.membership, fcm_membership(Z, res.centers), atol=10 * tol)


@pytest.mark.parametrize("m", [1.5, 2.0, 3.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fcm_objective_never_increases(m, seed):
    g = torch.Generator().manual_seed(seed)
    Z = torch.randn(400, 4, generator=g, dtype=torch.float64)
    res = fcm(Z, 5, m=m, tol=0.0, max_iter=60, random_state=seed)
    H = res.objective
    assert H.shape == (res.n_iter + 1,)
    assert (H[1:] <= H[:-1] * (1 + 1e-12)).all(), H


def test_fcm_random_init_is_reproducible_and_seeded():
    Z, _ = blobs()
    a = fcm(Z, 3, random_state=7, max_iter=3, tol=0.0)
    b = fcm(Z, 3, random_state=7, max_iter=3, tol=0.0)
    c = fcm(Z, 3, random_state=8, max_iter=3, tol=0.0)
    assert torch.equal(a.centers, b.centers)
    assert not torch.equal(a.centers, c.centers)


def test_fcm_sample_on_a_centre_gives_no_nan(dtype):
    Z, _ = blobs(dtype)
    Z = torch.cat([Z, Z[:1], Z[:1]])  # duplicates are fine too
    U = fcm_membership(Z, Z[[0, 0, 5]])  # two coincident centres on sample 0
    assert torch.isfinite(U).all()
    assert torch.allclose(U[0], torch.tensor([0.5, 0.5, 0.0], dtype=dtype), atol=1e-6)
    res = fcm(Z, Z[[0, 200, 400]], max_iter=5)
    assert torch.isfinite(res.centers).all() and torch.isfinite(res.membership).all()


def test_fcm_stops_on_relative_tolerance():
    Z, _ = blobs()
    res = fcm(Z, Z[[0, 200, 400]], tol=1e-3)
    H = res.objective
    assert res.converged
    assert abs(H[-1] - H[-2]) <= 1e-3 * H[-2]
    assert (H[1:-1] - H[:-2]).abs().min() > 1e-3 * H[:-2].min() or len(H) == 2


def test_fuzzy_widths_formula():
    Z, _ = blobs()
    res = fcm(Z, Z[[0, 200, 400]])
    s = fuzzy_widths(Z, res.centers, res.membership)
    Um = res.membership**2
    D = torch.cdist(Z, res.centers) ** 2
    expected = torch.sqrt(2 * (Um * D).sum(0) / (Z.shape[1] * Um.sum(0)))
    assert torch.allclose(s, expected, rtol=1e-8)
    # unit-variance blobs: sqrt(2)·σ with σ ≈ 1 (slightly more: fuzzy tails)
    assert ((s > 1.3) & (s < 1.8)).all(), s


# ----------------------------------------------------------------------------- candidates


@pytest.mark.parametrize("delta", [0.3, 0.8, 1.5])
@pytest.mark.parametrize("alpha_w", [0.4, 0.7])
def test_candidates_stop_exactly_at_delta(delta, alpha_w):
    g = torch.Generator().manual_seed(3)
    Z = torch.randn(500, 3, generator=g, dtype=torch.float64)
    res = satisfactory_candidates(Z, delta=delta, alpha_w=alpha_w)
    c = res.centers.shape[0]
    assert res.reached_delta and c >= 2
    assert torch.equal(res.centers, Z[res.indices])
    w = alpha_w ** torch.arange(c, dtype=torch.float64)
    assert torch.allclose(res.weights, w)
    # stop condition holds with all c centres ...
    assert weighted_max(Z, res.centers, w) < delta
    # ... and did not hold with one fewer (unless c is the minimum of 2)
    if c > 2:
        assert weighted_max(Z, res.centers[:-1], w[:-1]) >= delta
    assert res.max_distances.shape == (c,)
    assert math.isclose(float(res.max_distances[-1]), weighted_max(Z, res.centers, w), rel_tol=1e-9)
    # each new centre is the argmax of the weighted distance to the previous ones
    for k in range(2, c):
        d = (torch.cdist(Z, res.centers[:k]) * w[:k]).min(1).values
        assert int(d.argmax()) == int(res.indices[k])


def test_candidates_first_two_centres():
    Z, _ = blobs()
    res = satisfactory_candidates(Z, delta=1.0)
    first = int(((Z - Z.mean(0)) ** 2).sum(1).argmin())
    assert int(res.indices[0]) == first
    assert int(res.indices[1]) == int(((Z - Z[first]) ** 2).sum(1).argmax())


def test_candidates_cap_warns():
    Z, _ = blobs()
    with pytest.warns(UserWarning, match="max_centers=3"):
        res = satisfactory_candidates(Z, delta=1e-6, alpha_w=0.9, max_centers=3)
    assert res.centers.shape[0] == 3 and not res.reached_delta


# ----------------------------------------------------------------------------- estimators


def test_satisfactory_fcm_on_blobs():
    Z, _ = blobs()
    Zs = standardise(Z)
    est = SatisfactoryFCM(delta=1.5, alpha_w=0.5).fit(Zs)
    assert est.n_clusters_ == est.candidates_.centers.shape[0] == 3
    assert est.cluster_centers_.shape == (3, 3) and est.membership_.shape == (450, 3)
    assert est.widths_.shape == (3,) and (est.widths_ > 0).all()
    assert est.collapse_ is None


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


def test_init_stores_settings_only():
    est = SKFCM(criterion="nonsense", m=-1)  # nothing checked before fit
    assert est.criterion == "nonsense" and est.m == -1
    assert not hasattr(est, "cluster_centers_")


# ----------------------------------------------------------------------------- bad input


@pytest.fixture
def Z():
    return standardise(blobs()[0])


def test_bad_inputs_kmeans_fcm(Z):
    with pytest.raises(TypeError, match=r"torch\.Tensor"):
        fcm(Z.numpy(), 3)
    with pytest.raises(TypeError, match="floating-point dtype"):
        kmeans(Z.long(), Z[:3])
    with pytest.raises(ValueError, match="2-D"):
        fcm(Z[:, 0], 3)
    with pytest.raises(ValueError, match="2-D"):
        fcm(Z.unsqueeze(0), 3)
    bad = Z.clone()
    bad[7, 2] = float("nan")
    with pytest.raises(ValueError, match="row 7, column 2"):
        fcm(bad, 3)
    bad[7, 2] = float("inf")
    with pytest.raises(ValueError, match="finite"):
        kmeans(bad, Z[:3])
    with pytest.raises(ValueError, match="only N=4 samples"):
        fcm(Z[:4], 5, random_state=0)
    with pytest.raises(ValueError, match="only N=4 samples"):
        kmeans(Z[:4], Z[:5])
    with pytest.raises(ValueError, match="m must lie in"):
        fcm(Z, Z[:3], m=1.0)
    with pytest.raises(ValueError, match="m must lie in"):
        fcm(Z, Z[:3], m=0.5)
    with pytest.raises(ValueError, match=r"c >= 1|>= 1"):
        fcm(Z, 0)
    with pytest.raises(ValueError, match="at least one centre"):
        kmeans(Z, Z[:0])
    with pytest.raises(ValueError, match="d=3 matching Z"):
        kmeans(Z, Z[:3, :2])
    with pytest.raises(TypeError, match="random_state"):
        fcm(Z, 3, random_state="seven")
    with pytest.raises(ValueError, match="unknown empty 'drop'; valid values are 'farthest', 'k"):
        kmeans(Z, Z[:3], empty="drop")
    with pytest.raises(ValueError, match="tol"):
        fcm(Z, Z[:3], tol=-1.0)


def test_bad_inputs_estimators(Z):
    with pytest.raises(ValueError, match="valid values are 'score', 'objective'"):
        SKFCM(criterion="bic").fit(Z)
    with pytest.raises(ValueError, match=r"needs fit\(Z, score=\.\.\.\)"):
        SKFCM().fit(Z)
    with pytest.raises(ValueError, match="objective_threshold"):
        SKFCM(criterion="objective").fit(Z)
    with pytest.raises(ValueError, match="m must lie in"):
        SKFCM(m=1.0, criterion="objective", objective_threshold=1.0).fit(Z)
    const = Z.clone()
    const[:, 1] = 3.0
    with pytest.raises(ValueError, match=r"constant feature column\(s\) \[1\]"):
        SKFCM(criterion="objective", objective_threshold=1.0).fit(const)
    with pytest.raises(ValueError, match="constant"):
        SatisfactoryFCM().fit(const)
    with pytest.raises(ValueError, match="at least 2 samples"):
        satisfactory_candidates(Z[:1], delta=1.0)
    with pytest.raises(ValueError, match="alpha_w must lie in"):
        satisfactory_candidates(Z, delta=1.0, alpha_w=1.0)
    with pytest.raises(ValueError, match="delta must lie in"):
        satisfactory_candidates(Z, delta=0.0)
    with pytest.raises(TypeError, match="floating-point"):
        SatisfactoryFCM().fit(Z.to(torch.int32))


def test_duplicate_points_are_fine(Z):
    dup = torch.cat([Z, Z, Z[:10]])
    est = SKFCM(delta=3.0, criterion="objective", objective_threshold=0.3).fit(dup)
    assert est.n_clusters_ == 3
    cand = satisfactory_candidates(dup, delta=0.5)
    assert len(set(cand.indices.tolist())) == cand.indices.numel()
    assert torch.pdist(cand.centers).min() > 0  # a copy of a centre is never picked


# ----------------------------------------------------------------------------- scripts


def _load_script(name):
    path = Path(__file__).resolve().parents[1] / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"_script_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_clustering_study_smoke(tmp_path):
    pytest.importorskip("matplotlib")
    study = _load_script("clustering_study")
    out = tmp_path / "study"
    study.main(["--quick", "--out", str(out)])
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["skfcm"]["n_clusters_spread"] == 0
    assert metrics["skfcm"]["objective_spread"] == 0.0
    assert (out / "clustering_study.png").is_file()


def test_bench_smoke(tmp_path):
    bench = _load_script("bench_clustering")
    bench.main(["--sizes", "300", "--repeats", "1", "--iters", "3", "--out", str(tmp_path)])
    assert "ratio" in (tmp_path / "results.txt").read_text()
