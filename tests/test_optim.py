"""Levenberg–Marquardt: convergence, monotone cost, Jacobians and exact resumption."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from torchfuzzy.optim import LMState, levenberg_marquardt, residual_jacobian


def rosenbrock(p):
    return torch.stack([10 * (p[1] - p[0] ** 2), 1 - p[0]])


def test_converges_on_rosenbrock_with_monotone_cost():
    result = levenberg_marquardt(rosenbrock, torch.tensor([-1.2, 1.0], dtype=torch.float64),
                                 max_iter=200, rel_tol=0.0, cost_tol=1e-24)
    torch.testing.assert_close(result.params, torch.tensor([1.0, 1.0], dtype=torch.float64))
    costs = [h["cost"] for h in result.history if h["accepted"]]
    assert all(b < a for a, b in itertools.pairwise(costs))
    assert result.reason in {"cost_tol", "lam_max"}


def test_recovers_exponential_decay_parameters():
    t = torch.linspace(0, 4, 60, dtype=torch.float64)
    y = 2.5 * torch.exp(-1.3 * t)
    result = levenberg_marquardt(lambda p: p[0] * torch.exp(-p[1] * t) - y,
                                 torch.tensor([1.0, 0.5], dtype=torch.float64), rel_tol=0.0,
                                 cost_tol=1e-28, max_iter=100)
    torch.testing.assert_close(result.params, torch.tensor([2.5, 1.3], dtype=torch.float64),
                               rtol=1e-9, atol=1e-9)


def test_jacobian_forward_matches_finite_differences_and_reverse_fallback():
    p = torch.tensor([0.3, -0.7], dtype=torch.float64)
    J = residual_jacobian(rosenbrock, p)
    eps = 1e-6
    fd = torch.stack([(rosenbrock(p + eps * e) - rosenbrock(p - eps * e)) / (2 * eps)
                      for e in torch.eye(2, dtype=torch.float64)], 1)
    torch.testing.assert_close(J, fd, rtol=1e-7, atol=1e-7)

    def branchy(q):  # data-dependent control flow: vmap cannot trace it
        return rosenbrock(q) if bool(q.sum() > -10) else -rosenbrock(q)

    torch.testing.assert_close(residual_jacobian(branchy, p), J)


def test_resume_from_interruption_gives_the_same_result():
    p0 = torch.tensor([-1.2, 1.0], dtype=torch.float64)
    full = levenberg_marquardt(rosenbrock, p0, max_iter=15, rel_tol=0.0)
    saved = {}

    def interrupt(state):
        saved["state"] = state.to_dict()
        if state.iteration == 6:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        levenberg_marquardt(rosenbrock, p0, max_iter=15, rel_tol=0.0, callback=interrupt)
    state = LMState.from_dict(saved["state"], like=p0)
    resumed = levenberg_marquardt(rosenbrock, p0, max_iter=15, rel_tol=0.0, state=state)
    assert torch.equal(resumed.params, full.params)
    assert resumed.cost == full.cost and resumed.n_iter == full.n_iter


def test_non_finite_steps_are_rejected():
    # The residual is NaN past p = 1: LM must stay on the finite side and never return NaN.
    def fn(p):
        return torch.where(p < 1.0, (p - 2.0), torch.full_like(p, math.nan))

    result = levenberg_marquardt(fn, torch.tensor([0.0], dtype=torch.float64), max_iter=30)
    assert torch.isfinite(result.params).all() and result.params.item() < 1.0
    assert math.isfinite(result.cost)
    with pytest.raises(ValueError, match="starting point is not finite"):
        levenberg_marquardt(fn, torch.tensor([3.0], dtype=torch.float64))


def test_evaluate_scores_the_trial_points_to_the_same_run():
    """``evaluate`` (the residual without derivatives) gives the costs of the start and of every
    trial point, ``fn`` only the Jacobians: the run is the one ``fn`` alone makes."""
    start = torch.tensor([-1.2, 1.0], dtype=torch.float64)
    plain = levenberg_marquardt(rosenbrock, start, max_iter=30, rel_tol=0.0)
    points = []

    def evaluate(p):
        points.append(p)
        return rosenbrock(p)

    result = levenberg_marquardt(rosenbrock, start, max_iter=30, rel_tol=0.0, evaluate=evaluate)
    assert torch.equal(result.params, plain.params) and result.history == plain.history
    assert len(points) >= 1 + len(result.history)  # the start, then every trial point
    assert any(p is result.params for p in points)
