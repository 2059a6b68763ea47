"""Tests of torchfuzzy.consequent: TSConsequent and the weighted global LS (paper eq 20)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from torchfuzzy.consequent import IllConditionedWarning, TSConsequent, solve_consequents


def _data(batch: int, time: int, p: int, n: int, seed: int = 0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    phi = torch.randn(batch, time, p, generator=g, dtype=dtype)
    mu = torch.softmax(torch.randn(batch, time, n, generator=g, dtype=dtype), dim=-1)
    target = torch.randn(batch, time, 1, generator=g, dtype=dtype)
    return phi, mu, target


def _numpy_design(phi: np.ndarray, mu: np.ndarray, bias: bool) -> np.ndarray:
    phi = phi.reshape(-1, phi.shape[-1])
    mu = mu.reshape(-1, mu.shape[-1])
    if bias:
        phi = np.hstack([phi, np.ones((phi.shape[0], 1))])
    rows = []
    for k in range(phi.shape[0]):
        rows.append(np.concatenate([mu[k, r] * phi[k] for r in range(mu.shape[1])]))
    return np.array(rows)


@pytest.mark.parametrize("batch,time,p,n", [(1, 7, 2, 1), (3, 5, 4, 2), (2, 11, 1, 3)])
def test_forward_shape_and_value(batch: int, time: int, p: int, n: int) -> None:
    phi, mu, _ = _data(batch, time, p, n)
    c = TSConsequent(n, p, bias=True)
    theta = torch.randn(n, p + 1, dtype=torch.float64)
    c.load_solution(theta)
    out = c(phi, mu)
    assert out.shape == (batch, time, 1)
    y_l = phi @ theta[:, :p].T + theta[:, p]
    torch.testing.assert_close(out, (mu * y_l).sum(-1, keepdim=True))


def test_one_rule_matches_numpy_lstsq() -> None:
    phi, _, target = _data(2, 40, 5, 1)
    mu = torch.ones(2, 40, 1, dtype=torch.float64)
    theta = solve_consequents(phi, mu, target, ridge=0.0)
    ref = np.linalg.lstsq(phi.reshape(-1, 5).numpy(), target.reshape(-1).numpy(), rcond=None)[0]
    np.testing.assert_allclose(theta[0].numpy(), ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("bias", [False, True])
def test_several_rules_match_numpy_lstsq_on_the_design(bias: bool) -> None:
    phi, mu, target = _data(3, 30, 3, 4, seed=2)
    theta = solve_consequents(phi, mu, target, ridge=0.0, bias=bias)
    X = _numpy_design(phi.numpy(), mu.numpy(), bias)
    ref = np.linalg.lstsq(X, target.reshape(-1).numpy(), rcond=None)[0]
    assert theta.shape == (4, 3 + bias)
    np.testing.assert_allclose(theta.reshape(-1).numpy(), ref, rtol=1e-8, atol=1e-10)


def test_batches_are_flattened() -> None:
    phi, mu, target = _data(3, 20, 2, 2, seed=3)
    a = solve_consequents(phi, mu, target)
    b = solve_consequents(phi.reshape(1, 60, 2), mu.reshape(1, 60, 2), target.reshape(1, 60, 1))
    torch.testing.assert_close(a, b)


def test_ridge_is_scale_invariant() -> None:
    phi, mu, target = _data(1, 25, 3, 2, seed=4)
    scale = torch.tensor([1e-3, 1.0, 1e4], dtype=torch.float64)
    a = solve_consequents(phi, mu, target, ridge=1e-2)
    b = solve_consequents(phi * scale, mu, 7.0 * target, ridge=1e-2)
    # Rescaling a regressor column rescales its θ inversely; the target scales θ linearly.
    torch.testing.assert_close(b, 7.0 * a / scale, rtol=1e-9, atol=1e-12)
    # And the ridge does act (not a no-op).
    assert not torch.allclose(a, solve_consequents(phi, mu, target, ridge=0.0))


@pytest.mark.parametrize("spread", [1e12, 1e-12])
def test_columns_twenty_four_decades_apart_are_all_alive(spread: float) -> None:
    """Issue 16: y-lags in Pa beside u-lags in V. A column far smaller than another is not a
    dead rule's column: θ stays equivariant (it was pinned to 0 when judged against the
    largest diagonal)."""
    phi, mu, target = _data(1, 40, 2, 2, seed=5)
    scale = torch.tensor([spread, 1.0], dtype=torch.float64)
    a = solve_consequents(phi, mu, target)
    b = solve_consequents(phi * scale, mu, target)
    torch.testing.assert_close(b, a / scale, rtol=1e-8, atol=0)


def test_gradients_through_the_solve_match_finite_differences() -> None:
    phi, _, target = _data(1, 12, 2, 2, seed=5)
    phi = phi.requires_grad_(True)
    logits = torch.randn(1, 12, 2, dtype=torch.float64, requires_grad=True)

    def f(phi: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
        return solve_consequents(phi, torch.softmax(logits, -1), target, ridge=1e-6)

    assert torch.autograd.gradcheck(f, (phi, logits))


def test_dead_rule_gets_zero_consequents() -> None:
    phi, _, target = _data(1, 20, 2, 1, seed=6)
    mu = torch.cat([torch.ones(1, 20, 1), torch.zeros(1, 20, 1)], -1).double()
    theta = solve_consequents(phi, mu, target)
    assert bool(torch.isfinite(theta).all())
    torch.testing.assert_close(theta[1], torch.zeros(2, dtype=torch.float64))
    ref = np.linalg.lstsq(phi[0].numpy(), target.reshape(-1).numpy(), rcond=None)[0]
    np.testing.assert_allclose(theta[0].numpy(), ref, rtol=1e-6)


def test_rank_deficient_design_warns_and_falls_back_to_lstsq() -> None:
    phi, _, target = _data(1, 20, 1, 1, seed=7)
    phi = torch.cat([phi, phi], -1)  # duplicated column: XᵀX is singular
    mu = torch.ones(1, 20, 1, dtype=torch.float64)
    with pytest.warns(IllConditionedWarning, match="lstsq"):
        theta = solve_consequents(phi, mu, target, ridge=0.0)
    assert bool(torch.isfinite(theta).all())
    fit = phi[0] @ theta[0]
    ref = np.linalg.lstsq(phi[0].numpy(), target.reshape(-1).numpy(), rcond=None)[0]
    np.testing.assert_allclose(fit.numpy(), phi[0].numpy() @ ref, atol=1e-10)


def test_well_conditioned_problem_does_not_warn() -> None:
    phi, mu, target = _data(2, 30, 3, 2, seed=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        solve_consequents(phi, mu, target)


def test_float32() -> None:
    phi, mu, target = _data(2, 50, 3, 2, seed=9, dtype=torch.float32)
    theta = solve_consequents(phi, mu, target)
    assert theta.dtype == torch.float32
    ref = solve_consequents(phi.double(), mu.double(), target.double())
    torch.testing.assert_close(theta.double(), ref, rtol=1e-3, atol=1e-4)


def test_fit_loads_solution() -> None:
    phi, mu, target = _data(1, 30, 2, 3, seed=10)
    c = TSConsequent(3, 2).fit(phi, mu, target)
    torch.testing.assert_close(c.theta.detach(), solve_consequents(phi, mu, target))
    assert c.theta.requires_grad


def test_bad_inputs() -> None:
    phi, mu, target = _data(1, 10, 2, 2)
    with pytest.raises(ValueError, match="leading"):
        solve_consequents(phi, mu[:, :9], target)
    with pytest.raises(ValueError, match="ridge"):
        solve_consequents(phi, mu, target, ridge=-1.0)
    with pytest.warns(IllConditionedWarning, match="equations"):  # underdetermined: warn, solve
        assert torch.isfinite(solve_consequents(phi[:, :3], mu[:, :3], target[:, :3])).all()
    with pytest.raises(ValueError, match="non-finite"):
        solve_consequents(phi.clone().index_fill_(1, torch.tensor([4]), float("nan")), mu, target)
    with pytest.raises(TypeError, match="floating"):
        solve_consequents(phi.long(), mu, target)
    c = TSConsequent(2, 2)
    with pytest.raises(ValueError, match="shape"):
        c.load_solution(torch.zeros(2, 3, dtype=torch.float64))
    with pytest.raises(ValueError, match="expected phi"):
        c(phi[..., :1], mu)


# -- chunked normal equations (issue 12: linear cost in the recording length) -----------------
def _chunked(monkeypatch, rows: int):
    import torchfuzzy.consequent as cq

    monkeypatch.setattr(cq, "LS_CHUNK_ROWS", rows)
    return cq


@pytest.mark.parametrize("bias", [False, True])
def test_chunked_normal_equations_equal_the_whole_design(monkeypatch, bias: bool) -> None:
    phi, mu, target = _data(3, 101, 4, 3, seed=7)
    whole = solve_consequents(phi, mu, target, ridge=1e-8, bias=bias)
    _chunked(monkeypatch, 64)  # 303 equations: four full chunks and a ragged one
    chunked = solve_consequents(phi, mu, target, ridge=1e-8, bias=bias)
    torch.testing.assert_close(chunked, whole, rtol=1e-10, atol=0)


def test_chunked_solve_never_builds_the_whole_design(monkeypatch) -> None:
    cq = _chunked(monkeypatch, 50)
    seen = []
    design = cq._design
    monkeypatch.setattr(cq, "_design", lambda *a: seen.append(a[0].shape[0]) or design(*a))
    phi, mu, target = _data(1, 400, 3, 2, seed=8)
    solve_consequents(phi, mu, target)
    assert seen and max(seen) <= 50 and sum(seen) == 400


def test_chunked_solve_keeps_forward_and_reverse_gradients(monkeypatch) -> None:
    phi, _, target = _data(1, 90, 2, 2, seed=9)
    logits = torch.randn(1, 90, 2, dtype=torch.float64)

    def f(scale: torch.Tensor) -> torch.Tensor:
        return solve_consequents(phi * scale, torch.softmax(logits * scale, -1), target)

    one = torch.ones((), dtype=torch.float64)
    jac_whole = torch.func.jacfwd(f)(one)
    _chunked(monkeypatch, 32)
    torch.testing.assert_close(torch.func.jacfwd(f)(one), jac_whole, rtol=1e-9, atol=1e-12)
    assert torch.autograd.gradcheck(lambda s: f(s).sum(), (one.clone().requires_grad_(True),))


def test_small_problems_take_the_whole_design_bit_for_bit() -> None:
    import torchfuzzy.consequent as cq

    phi, mu, target = _data(2, 200, 3, 2, seed=10)
    assert phi.shape[0] * phi.shape[1] <= cq.LS_CHUNK_ROWS
    X = cq._design(phi, mu, False)
    y = target.reshape(-1)
    A, b, X_back = cq._normal_equations(phi, mu, y, False)
    assert X_back is not None and torch.equal(A, X.T @ X) and torch.equal(b, X.T @ y)


def _one_rule_system(seed: int, rows: int = 40, p: int = 6) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    phi = torch.randn(rows, p, generator=g, dtype=torch.float64) * torch.logspace(-3, 3, p)
    return phi, torch.randn(rows, generator=g, dtype=torch.float64)


@pytest.mark.parametrize("dead", [False, True])
def test_the_one_rule_solve_is_the_general_one_bit_for_bit(dead):
    """The structure search's lean solve of a one-rule system equals _solve_consequents with
    unit memberships exactly, a dead (all-zero) column included."""
    from torchfuzzy.consequent import _solve_consequents, _solve_one_rule

    phi, y = _one_rule_system(0)
    if dead:
        phi[:, 2] = 0.0
    general = _solve_consequents(phi, phi.new_ones(len(phi), 1), y, ridge=1e-8, bias=False)[0]
    assert torch.equal(_solve_one_rule(phi, y, ridge=1e-8), general)


def test_the_one_rule_solve_falls_back_as_the_general_one():
    """An ill-conditioned system (two equal columns, no ridge) takes the general solve's lstsq
    fallback, with its warning, to the same θ; no rows at all give zeros, as there."""
    from torchfuzzy.consequent import _solve_consequents, _solve_one_rule

    phi, y = _one_rule_system(1)
    phi[:, 1] = phi[:, 0]
    with pytest.warns(IllConditionedWarning):
        lean = _solve_one_rule(phi, y, ridge=0.0)
    with pytest.warns(IllConditionedWarning):
        general = _solve_consequents(phi, phi.new_ones(len(phi), 1), y, ridge=0.0, bias=False)[0]
    assert torch.equal(lean, general)
    empty = torch.zeros(5, 3, dtype=torch.float64)
    assert torch.equal(_solve_one_rule(empty, torch.zeros(5, dtype=torch.float64), ridge=1e-8),
                       torch.zeros(3, dtype=torch.float64))


def test_the_batched_one_rule_solve_is_each_systems_own():
    """Many systems at once give each one's θ to rounding; an ill-conditioned member is solved
    alone, with the fallback (and warning) it gets alone."""
    from torchfuzzy.consequent import _solve_one_rule, _solve_one_rule_batch

    systems = [_one_rule_system(seed) for seed in range(4)]
    systems[2][0][:, 1] = systems[2][0][:, 0]
    phi = torch.stack([s[0] for s in systems])
    y = torch.stack([s[1] for s in systems])
    with pytest.warns(IllConditionedWarning):
        batch = _solve_one_rule_batch(phi, y, ridge=0.0)
    with pytest.warns(IllConditionedWarning):
        alone = torch.stack([_solve_one_rule(p, t, ridge=0.0) for p, t in systems])
    assert torch.allclose(batch, alone, rtol=1e-9, atol=0.0)
