"""Tests of torchfuzzy.clustering.candidates: the satisfactory-FCM candidate search and
SatisfactoryFCM."""

from __future__ import annotations

import math

import pytest
import torch

from torchfuzzy.clustering import SatisfactoryFCM, satisfactory_candidates

from ._data import blobs, standardise, weighted_max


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


def test_satisfactory_fcm_on_blobs():
    Z, _ = blobs()
    Zs = standardise(Z)
    est = SatisfactoryFCM(delta=1.5, alpha_w=0.5).fit(Zs)
    assert est.n_clusters_ == est.candidates_.centers.shape[0] == 3
    assert est.cluster_centers_.shape == (3, 3) and est.membership_.shape == (450, 3)
    assert est.widths_.shape == (3,) and (est.widths_ > 0).all()
    assert est.collapse_ is None


def test_bad_inputs_candidates(Z):
    const = Z.clone()
    const[:, 1] = 3.0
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


def test_duplicate_points_are_never_candidates(Z):
    dup = torch.cat([Z, Z, Z[:10]])
    cand = satisfactory_candidates(dup, delta=0.5)
    assert len(set(cand.indices.tolist())) == cand.indices.numel()
    assert torch.pdist(cand.centers).min() > 0  # a copy of a centre is never picked


def test_candidates_on_a_stride_subsample_are_rows_of_the_whole_data():
    Z = standardise(blobs(n_per=1000)[0])  # 3000 samples, every 6th searched
    res = satisfactory_candidates(Z, delta=0.8, max_samples=500)
    assert torch.equal(Z[res.indices], res.centers)
    assert bool((res.indices % 6 == 0).all())
    assert weighted_max(Z[::6], res.centers, res.weights) < 0.8  # delta holds on the subsample
    same = satisfactory_candidates(Z, delta=0.8, max_samples=3000)
    whole = satisfactory_candidates(Z, delta=0.8, max_samples=None)
    assert torch.equal(same.indices, whole.indices)
