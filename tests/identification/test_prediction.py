"""The prediction stage on long data: memberships in chunks, and one residual evaluation per
accepted Levenberg–Marquardt point (issue 12), each to the same numbers as before."""

from __future__ import annotations

import torch
from torch.func import functional_call, jacfwd

from torchfuzzy import identify
from torchfuzzy.identification import objective
from torchfuzzy.identification.objective import Objective, OneStepResidual
from torchfuzzy.identification.run import TrainingData

from .ident_helpers import SMALL, trace


def test_memberships_in_chunks_are_the_memberships_of_all_rows(data, monkeypatch):
    """Above MEMBERSHIP_CHUNK rows the scheduler runs over chunks of time steps: the same
    memberships, residuals and one-step Jacobian, bit for bit, as over all rows at once."""
    u, y = data
    model, _ = identify(u, y, **SMALL, rules=3, max_iter=0, focus="prediction")
    u3, y3 = u[None, :, None].double(), y[None, :, None].double()
    phi = model._regressors(u3, y3)
    whole = model.scheduler(model._standardise(phi))
    fit = TrainingData(u3, y3, 150, model.max_lag).fit
    res = OneStepResidual(model, 1e-8, varpro=True, fit=fit)
    names = ["model.gl.raw_alpha", "model.scheduler.raw_widths"]
    params = dict(res.named_parameters())
    p0 = torch.cat([params[n].detach().reshape(-1) for n in names])

    def fn(p):
        split = {names[0]: p[:1].reshape(params[names[0]].shape),
                 names[1]: p[1:].reshape(params[names[1]].shape)}
        return functional_call(res, split, (u3, y3))

    r_whole, J_whole = fn(p0).detach(), jacfwd(fn)(p0)
    monkeypatch.setattr(objective, "MEMBERSHIP_CHUNK", 16)  # 198 rows: 13 chunks
    assert torch.equal(objective.memberships(model, phi), whole)
    assert torch.equal(fn(p0).detach(), r_whole)
    torch.testing.assert_close(jacfwd(fn)(p0), J_whole, rtol=1e-12, atol=0.0)


def test_an_accepted_point_is_scored_from_the_residuals_lm_computed(data, monkeypatch):
    """The held-out stop scores each accepted LM point from the residuals that LM's trial
    evaluation already computed (no second evaluation): the same costs and model."""
    settings = {**SMALL, "rules": 2, "max_iter": 4, "focus": "prediction", "rel_tol": 0.0,
                "patience": 100}
    costs = Objective.costs
    given = []

    def spy(self, params=None, fitted=None):
        given.append(fitted is not None)
        return costs(self, params, fitted)

    def recompute(self, params=None, fitted=None):
        return costs(self, params)

    monkeypatch.setattr(Objective, "costs", spy)
    model, history = identify(*data, **settings)
    assert sum(given) == 4  # every iteration after the start
    monkeypatch.setattr(Objective, "costs", recompute)
    again, history_again = identify(*data, **settings)
    assert trace(history) == trace(history_again)
    assert torch.equal(model.consequent.theta, again.consequent.theta)


def test_lms_residual_of_the_fitted_rows_alone_is_the_masks(data, monkeypatch):
    """On long data whose fitted rows are each experiment's first n, LM's residual (and so its
    Jacobian) runs the memberships and ŷ over those rows alone: the same values as the whole
    residual's fitted rows."""
    u, y = data
    model, _ = identify(u, y, **SMALL, rules=3, max_iter=0, focus="prediction")
    u3, y3 = u[None, :, None].double(), y[None, :, None].double()
    fit = TrainingData(u3, y3, 150, model.max_lag).fit
    names = ["model.gl.raw_alpha", "model.scheduler.raw_widths"]

    def jacobian(res):
        obj = Objective(res, (u3, y3), fit, (u3, y3), ~fit)
        params = dict(res.named_parameters())
        p0 = torch.cat([params[n].detach().reshape(-1) for n in names])

        def fn(p):
            return obj.fit({names[0]: p[:1].reshape(params[names[0]].shape),
                            names[1]: p[1:].reshape(params[names[1]].shape)})

        return fn(p0).detach(), jacfwd(fn)(p0)

    r_mask, J_mask = jacobian(OneStepResidual(model, 1e-8, varpro=True, fit=fit))
    monkeypatch.setattr(objective, "MEMBERSHIP_CHUNK", 16)  # 198 rows count as long
    res = OneStepResidual(model, 1e-8, varpro=True, fit=fit)
    assert res.head == 150
    r_head, J_head = jacobian(res)
    assert torch.equal(r_head, r_mask)
    torch.testing.assert_close(J_head, J_mask, rtol=1e-12, atol=0.0)
    two = torch.stack([fit[0], fit[0] & (torch.arange(fit.shape[1]) < 120)])
    assert OneStepResidual(model, 1e-8, varpro=True, fit=two).head is None  # not one slice
