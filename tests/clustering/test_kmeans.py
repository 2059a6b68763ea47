"""Tests of torchfuzzy.clustering.kmeans: Lloyd's K-means (eqs 14–15)."""

from __future__ import annotations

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
