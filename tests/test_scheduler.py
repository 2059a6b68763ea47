"""Tests of torchfuzzy.scheduler.GaussianScheduler (paper eq 10)."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchfuzzy.scheduler import (
    GaussianScheduler,
    _log_memberships,
    _log_memberships_quadratic,
)


@settings(max_examples=15, deadline=None)
@given(batch=st.integers(1, 3), time=st.integers(1, 9), n_rules=st.integers(1, 5),
       d=st.integers(1, 4), per_dim=st.booleans())
def test_shapes_and_normalisation(batch: int, time: int, n_rules: int, d: int,
                                  per_dim: bool) -> None:
    torch.manual_seed(batch * 100 + time)
    s = GaussianScheduler(n_rules, d, per_dimension_width=per_dim)
    s.centers = torch.randn(n_rules, d, dtype=torch.float64)
    s.widths = torch.rand(s.raw_widths.shape, dtype=torch.float64) + 0.5
    z = torch.randn(batch, time, d, dtype=torch.float64)
    mu = s(z)
    assert mu.shape == (batch, time, n_rules)
    assert torch.allclose(mu.sum(-1), torch.ones(batch, time, dtype=torch.float64))
    assert bool((mu >= 0).all())
    assert s.log_memberships(z).shape == (batch, time, n_rules)


def test_log_memberships_match_eq10() -> None:
    torch.manual_seed(0)
    s = GaussianScheduler(3, 2)
    c = torch.randn(3, 2, dtype=torch.float64)
    w = torch.tensor([0.5, 1.0, 2.0], dtype=torch.float64)
    s.centers, s.widths = c, w
    z = torch.randn(1, 4, 2, dtype=torch.float64)
    expected = torch.stack(
        [-((z - c[i]) ** 2).sum(-1) / w[i] ** 2 for i in range(3)], dim=-1)
    torch.testing.assert_close(s.log_memberships(z), expected)
    mu = torch.exp(expected)
    torch.testing.assert_close(s(z), mu / mu.sum(-1, keepdim=True))


@pytest.mark.parametrize("per_dim", [False, True])
@pytest.mark.parametrize("seed", range(3))
def test_both_forms_of_eq10_give_the_same_memberships(per_dim: bool, seed: int) -> None:
    """The quadratic form in raw φ units (what the free run feeds back) against the difference
    form in standardised z, on an antecedent subset of φ's columns, also split between the two
    forms as the free run splits it (output lags quadratic, input lags difference)."""
    g = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    n_rules = 2 + seed
    antecedent = torch.randperm(7, generator=g)[:4].tolist()  # a subset, in any order
    d = len(antecedent)
    centers = torch.randn(n_rules, d, generator=g, dtype=f64)
    widths = torch.rand((n_rules, d) if per_dim else (n_rules,), generator=g, dtype=f64) + 0.5
    mean = 2.0 * torch.randn(d, generator=g, dtype=f64)  # of the antecedent columns
    std = 1.5 * torch.rand(d, generator=g, dtype=f64) + 0.5
    phi = 2.0 * torch.randn(3, 9, 7, generator=g, dtype=f64)  # a raw regressor, 7 columns
    x = phi[..., antecedent]
    z = (x - mean) / std
    s = GaussianScheduler(n_rules, d, per_dimension_width=per_dim)
    s.centers, s.widths = centers, widths
    expected = s(z)

    def normalised(logits: torch.Tensor) -> torch.Tensor:
        return torch.softmax(logits, dim=-1)

    torch.testing.assert_close(normalised(_log_memberships(z, centers, widths)), expected,
                               rtol=0, atol=1e-12)
    quad, lin, const = _log_memberships_quadratic(centers, widths, mean, std)
    logits = (x * x) @ quad.T + x @ lin.T + const
    torch.testing.assert_close(logits, _log_memberships(z, centers, widths), rtol=1e-12,
                               atol=1e-11)
    torch.testing.assert_close(normalised(logits), expected, rtol=0, atol=1e-12)
    k = 2  # the first k antecedent columns quadratic, the rest in the difference form
    w2 = widths if per_dim else widths[:, None].expand(n_rules, d)
    quad, lin, const = _log_memberships_quadratic(centers[:, :k], w2[:, :k], mean[:k], std[:k])
    split = (_log_memberships(z[..., k:], centers[:, k:], w2[:, k:])
             + (x[..., :k] ** 2) @ quad.T + x[..., :k] @ lin.T + const)
    torch.testing.assert_close(normalised(split), expected, rtol=0, atol=1e-12)


def test_per_dimension_width() -> None:
    s = GaussianScheduler(2, 2, per_dimension_width=True)
    s.widths = torch.tensor([[1.0, 2.0], [3.0, 0.5]], dtype=torch.float64)
    z = torch.tensor([[[1.0, 1.0]]], dtype=torch.float64)
    expected = torch.tensor([[[-(1 + 0.25), -(1 / 9 + 4.0)]]], dtype=torch.float64)
    torch.testing.assert_close(s.log_memberships(z), expected)


def test_far_away_inputs_stay_normalised() -> None:
    s = GaussianScheduler(3, 2)
    s.centers = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    s.widths = torch.full((3,), 0.1, dtype=torch.float64)
    z = torch.tensor([[[1e6, 0.0], [0.0, -1e8], [3e5, 3e5]]], dtype=torch.float64)
    # exp of the log-memberships underflows to 0 for every rule ...
    assert bool((torch.exp(s.log_memberships(z)) == 0).all())
    mu = s(z)
    # ... yet the normalised memberships are finite, sum to 1, and the nearest rule takes them.
    assert bool(torch.isfinite(mu).all())
    torch.testing.assert_close(mu.sum(-1), torch.ones(1, 3, dtype=torch.float64))
    assert mu.argmax(-1).tolist() == [[1, 0, 1]]


def test_widths_are_stored_as_log_widths_and_setters_round_trip() -> None:
    s = GaussianScheduler(2, 3)
    s.widths = torch.tensor([0.5, 4.0], dtype=torch.float64)
    torch.testing.assert_close(s.raw_widths.detach(),
                               torch.log(torch.tensor([0.5, 4.0], dtype=torch.float64)))
    torch.testing.assert_close(s.widths.detach(), torch.tensor([0.5, 4.0], dtype=torch.float64))
    s.widths = 2.0
    torch.testing.assert_close(s.widths.detach(), torch.full((2,), 2.0, dtype=torch.float64))
    c = torch.arange(6, dtype=torch.float64).reshape(2, 3)
    s.centers = c
    torch.testing.assert_close(s.centers.detach(), c)


def test_learnable_flags() -> None:
    s = GaussianScheduler(2, 2)
    assert s.raw_widths.requires_grad and not s.centers.requires_grad
    s = GaussianScheduler(2, 2, learn_centers=True, learn_widths=False)
    assert s.centers.requires_grad and not s.raw_widths.requires_grad


def test_gradcheck() -> None:
    torch.manual_seed(1)
    s = GaussianScheduler(3, 2, per_dimension_width=True, learn_centers=True)
    s.centers = torch.randn(3, 2, dtype=torch.float64)
    z = torch.randn(2, 3, 2, dtype=torch.float64, requires_grad=True)

    def f(z: torch.Tensor, c: torch.Tensor, raw: torch.Tensor) -> torch.Tensor:
        return torch.func.functional_call(s, {"centers_param": c, "raw_widths": raw}, (z,))

    c = s.centers.detach().clone().requires_grad_(True)
    raw = (0.3 * torch.randn(3, 2, dtype=torch.float64)).requires_grad_(True)
    assert torch.autograd.gradcheck(f, (z, c, raw))


def test_bad_inputs() -> None:
    s = GaussianScheduler(2, 3)
    with pytest.raises(ValueError, match="3 features"):
        s(torch.zeros(1, 4, 2, dtype=torch.float64))
    with pytest.raises(ValueError, match="shape"):
        s.centers = torch.zeros(3, 3, dtype=torch.float64)
    with pytest.raises(ValueError, match="positive"):
        s.widths = torch.tensor([1.0, -1.0], dtype=torch.float64)
    with pytest.raises(ValueError, match="non-finite"):
        s.centers = torch.tensor([[0.0, float("nan"), 0.0], [0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="n_rules"):
        GaussianScheduler(0, 2)


def test_follows_input_dtype() -> None:
    s = GaussianScheduler(2, 2)
    assert s(torch.zeros(1, 3, 2, dtype=torch.float32)).dtype == torch.float32
    s = s.to(torch.float32)
    assert s.raw_widths.dtype == torch.float32
