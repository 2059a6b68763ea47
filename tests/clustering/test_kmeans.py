"""Tests of torchfuzzy.clustering.kmeans: Lloyd's K-means (eqs 14–15)."""

from __future__ import annotations

import importlib
import math

import pytest
import torch

from torchfuzzy.clustering import kmeans

from ._data import blobs, match_error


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


def test_bad_inputs_kmeans(Z):
    with pytest.raises(TypeError, match="floating-point dtype"):
        kmeans(Z.long(), Z[:3])
    bad = Z.clone()
    bad[7, 2] = float("inf")
    with pytest.raises(ValueError, match="finite"):
        kmeans(bad, Z[:3])
    with pytest.raises(ValueError, match="only N=4 samples"):
        kmeans(Z[:4], Z[:5])
    with pytest.raises(ValueError, match="at least one centre"):
        kmeans(Z, Z[:0])
    with pytest.raises(ValueError, match="d=3 matching Z"):
        kmeans(Z, Z[:3, :2])
    valid = "unknown empty 'drop'; valid values are 'farthest', 'keep'"
    with pytest.raises(ValueError, match=valid):
        kmeans(Z, Z[:3], empty="drop")


# -- a stride subsample above max_samples (issue 12: linear cost in the recording length) -------
def test_kmeans_iterates_on_a_subsample_and_labels_every_sample(monkeypatch):
    km = importlib.import_module("torchfuzzy.clustering.kmeans")  # the name is the function

    Z, true = blobs(n_per=1000)  # 3000 samples, every 6th iterated
    rows = []
    sq_dist = km._sq_dist
    monkeypatch.setattr(km, "_sq_dist", lambda Zc, *a: rows.append(Zc.shape[0]) or sq_dist(Zc, *a))
    res = kmeans(Z, Z[[0, 1, 2]], max_samples=500)
    assert max(rows[:-1]) == 500 and rows[-1] == 3000  # Lloyd on 500, the labels on all
    assert res.labels.shape == (3000,) and match_error(res.centers, true) < 0.3
    D = torch.cdist(Z, res.centers) ** 2
    assert torch.equal(res.labels, D.argmin(1))
    assert math.isclose(res.inertia, float(D.min(1).values.sum()), rel_tol=1e-9)
    full = kmeans(Z, Z[[0, 1, 2]], max_samples=None)
    assert float((res.centers - full.centers).abs().max()) < 0.15  # 500 of 3000 samples


def test_kmeans_below_max_samples_is_unchanged():
    Z, _ = blobs(n_per=100)
    a = kmeans(Z, Z[[0, 1, 2]], max_samples=300)
    b = kmeans(Z, Z[[0, 1, 2]], max_samples=None)
    assert torch.equal(a.centers, b.centers) and torch.equal(a.labels, b.labels)
