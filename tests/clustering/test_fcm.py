"""Tests of torchfuzzy.clustering.fcm: fuzzy C-means (eqs 16–18), memberships and widths."""

from __future__ import annotations

import pytest
import torch

from torchfuzzy.clustering import fcm, fcm_membership, fuzzy_widths

from ._data import blobs, load_script, match_error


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


def test_bad_inputs_fcm(Z):
    with pytest.raises(TypeError, match=r"torch\.Tensor"):
        fcm(Z.numpy(), 3)
    with pytest.raises(ValueError, match="2-D"):
        fcm(Z[:, 0], 3)
    with pytest.raises(ValueError, match="2-D"):
        fcm(Z.unsqueeze(0), 3)
    bad = Z.clone()
    bad[7, 2] = float("nan")
    with pytest.raises(ValueError, match="row 7, column 2"):
        fcm(bad, 3)
    with pytest.raises(ValueError, match="only N=4 samples"):
        fcm(Z[:4], 5, random_state=0)
    with pytest.raises(ValueError, match="m must lie in"):
        fcm(Z, Z[:3], m=1.0)
    with pytest.raises(ValueError, match="m must lie in"):
        fcm(Z, Z[:3], m=0.5)
    with pytest.raises(ValueError, match=r"c >= 1|>= 1"):
        fcm(Z, 0)
    with pytest.raises(TypeError, match="random_state"):
        fcm(Z, 3, random_state="seven")
    with pytest.raises(ValueError, match="tol"):
        fcm(Z, Z[:3], tol=-1.0)


def test_bench_smoke(tmp_path):
    bench = load_script("bench_clustering")
    bench.main(["--sizes", "300", "--repeats", "1", "--iters", "3", "--out", str(tmp_path)])
    assert "ratio" in (tmp_path / "results.txt").read_text()
