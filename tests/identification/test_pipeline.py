"""identify(): LM descent, recovery of a known fractional ARX, Jacobians, determinism,
finiteness, input errors and TensorBoard logging."""

from __future__ import annotations

import itertools
import math
import warnings
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn
from torch.func import functional_call

from torchfuzzy import (
    FOCUSES,
    TensorBoardLogger,
    identify,
    read_scalars,
)
from torchfuzzy.identification import simulation
from torchfuzzy.identification.objective import FreeRunResidual
from torchfuzzy.optim import residual_jacobian

from .ident_helpers import (
    FULL,
    SMALL,
    assert_same_state,
    fractional_arx,
    trace,
)


def test_lm_cost_never_increases_within_a_stage(full_fit):
    """Within each pass of a stage (a damped retry starts again from the stage's start)."""
    _, history = full_fit
    for stage in FOCUSES:
        recs = [r for r in history.records if r["stage"] == stage]
        assert recs[0]["iteration"] == 0 and len(recs) >= 3, stage
        for attempt in sorted({r["attempt"] for r in recs[1:]}):
            passed = [recs[0]] + [r for r in recs[1:] if r["attempt"] == attempt]
            costs = [r["cost"] for r in passed]
            assert all(math.isfinite(c) for c in costs)
            assert all(b <= a for a, b in itertools.pairwise(costs)), (stage, costs)
            accepted = [r["cost"] for r in passed[1:] if r["accepted"]]
            assert all(b < a for a, b in itertools.pairwise(accepted)), (stage, accepted)
        assert sum(bool(r["accepted"]) for r in recs[1:]) >= 2
        assert recs[-1]["cost"] < recs[0]["cost"]


def test_determinism_two_fits_are_bit_identical(data, full_fit):
    model, history = full_fit
    model2, history2 = identify(*data, **FULL)
    assert_same_state(model, model2)
    assert trace(history) == trace(history2)
    assert history.stop_reasons == history2.stop_reasons


# -- recovery of a known system ------------------------------------------------------------------
@pytest.mark.parametrize("ridge", [0.0, 1e-8])
def test_recovers_alpha_and_theta_of_a_noise_free_fractional_arx(ridge):
    a, b, alpha = (-0.4, 0.1), (0.5, 0.25), 0.7
    u, y = fractional_arx(300, alpha, a, b)
    model, history = identify(u, y, na=2, nb=2, nk=1, rules=1, focus="prediction", alpha0=0.5,
                              offset="none", rel_tol=0.0, cost_tol=1e-30, max_iter=100,
                              patience=1000, ridge=ridge, progress=False)
    rules = model.rules()
    assert abs(rules.alpha - alpha) < 1e-6, history.records[-3:]
    torch.testing.assert_close(rules.a, torch.tensor([a], dtype=torch.float64), rtol=0, atol=1e-6)
    torch.testing.assert_close(rules.b, torch.tensor([b], dtype=torch.float64), rtol=0, atol=1e-6)
    assert history.records[-1]["cost"] < 1e-14


# -- the Jacobian LM uses ------------------------------------------------------------------------
class VarProResidual(nn.Module):
    """One-step residual with θ re-solved by least squares inside (what LM differentiates)."""

    def __init__(self, model: nn.Module, ridge: float) -> None:
        super().__init__()
        self.model = model
        self.ridge = ridge

    def forward(self, u: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        phi, mu, target = self.model.design(u, y)
        theta = self.model.solve_theta(u, y, ridge=self.ridge)
        y_hat = (mu * (phi @ theta.T)).sum(-1)
        return (target[..., 0] - y_hat).reshape(-1)


def test_autograd_jacobian_matches_central_differences(data):
    u, y = data
    model, _ = identify(u, y, **SMALL, rules=3, max_iter=0, focus="prediction")
    model.scheduler.widths = model.scheduler.widths * torch.tensor([0.7, 1.0, 1.4])
    u3 = u[None, :, None].double()
    y3 = y[None, :, None].double()
    res = VarProResidual(model, ridge=1e-8)
    names = ["model.gl.raw_alpha", "model.scheduler.raw_widths"]
    params = dict(res.named_parameters())
    shapes = [params[n].shape for n in names]
    p0 = torch.cat([params[n].detach().reshape(-1) for n in names])

    def fn(p: torch.Tensor) -> torch.Tensor:
        return functional_call(res, {"model.gl.raw_alpha": p[0].reshape(shapes[0]),
                                     "model.scheduler.raw_widths": p[1:].reshape(shapes[1])},
                               (u3, y3))

    J = residual_jacobian(fn, p0)
    assert J.shape == (y.shape[0] - model.max_lag, 4)
    eps = 1e-6
    cols = []
    for i in range(p0.numel()):
        e = torch.zeros_like(p0)
        e[i] = eps
        with torch.no_grad():
            cols.append((fn(p0 + e) - fn(p0 - e)) / (2 * eps))
    J_fd = torch.stack(cols, dim=1)
    assert bool((J.abs().amax(0) > 1e-4).all()), "every parameter must move the residual"
    torch.testing.assert_close(J, J_fd, rtol=1e-5, atol=1e-7 * float(J_fd.abs().max()))


# -- never NaN -----------------------------------------------------------------------------------
def test_diverging_trial_points_are_rejected_and_the_model_stays_finite(data, monkeypatch):
    """Every other LM trial point of the free-run stage diverges (an all-inf residual, what
    _FreeRunResidual returns on SimulationDivergedError): LM must reject them and go on. (No
    damped retry: the injected faults follow the count of calls, so a retry's start, which
    pass 0 found finite, could be made to diverge.)"""
    monkeypatch.setattr(simulation, "RETRY_DAMPING", None)
    original = FreeRunResidual.forward
    calls = {"trial": 0, "diverged": 0}

    def forward(self, *args):
        r = original(self, *args)
        raw = self.model.gl.raw_alpha
        plain = not torch._C._functorch.is_functorch_wrapped_tensor(raw)
        if plain and not raw.requires_grad and torch.is_grad_enabled():  # an LM trial point
            calls["trial"] += 1
            if calls["trial"] % 2 == 0:
                calls["diverged"] += 1
                return torch.full_like(r, math.inf)
        return r

    monkeypatch.setattr(FreeRunResidual, "forward", forward)
    model, history = identify(*data, **SMALL, rules=2, max_iter=2, sim_max_iter=3, rel_tol=0.0,
                              patience=100)
    assert calls["diverged"] >= 2
    sim = [r for r in history.records if r["stage"] == "simulation"]
    assert len(sim) == 4 and sum(bool(r["accepted"]) for r in sim[1:]) >= 2
    assert all(math.isfinite(r["cost"]) and math.isfinite(r["holdout"]) for r in history.records)
    assert all(bool(torch.isfinite(v).all()) for v in model.state_dict().values())
    assert sim[-1]["cost"] < sim[0]["cost"]


def test_unstable_system_skips_the_free_run_stage_with_a_warning():
    g = torch.Generator().manual_seed(0)
    n = 200
    u = torch.randn(n, generator=g, dtype=torch.float64)
    y = torch.zeros(n, dtype=torch.float64)
    for k in range(1, n):  # slightly unstable, mildly nonlinear
        y[k] = 1.01 * y[k - 1] + 0.5 * u[k - 1] + 0.3 * torch.tanh(y[k - 1]) * u[k - 1]
    y = y / y.abs().max() + 0.05 * torch.randn(n, generator=g, dtype=torch.float64)
    with pytest.warns(RuntimeWarning, match="diverges in free run"):
        model, history = identify(u, y, **{**SMALL, "alpha0": 1.2}, rules=2, max_iter=5,
                                  sim_max_iter=5)
    assert history.stop_reasons["simulation"] == "diverged_at_start"
    assert all(math.isfinite(r["cost"]) for r in history.records)
    assert all(bool(torch.isfinite(v).all()) for v in model.state_dict().values())


# -- bad input -----------------------------------------------------------------------------------
def test_bad_input_is_rejected_with_clear_errors(data):
    u, y = data
    cases = [
        ((u[:5], y[:5]), {}, ValueError, r"5 samples.*max_lag=2"),
        ((u[:12], y[:12]), {"holdout": 0.99}, ValueError, r"holdout=0.99"),
        ((u, y), {"holdout": 0.0}, ValueError, r"holdout must lie in \(0.0, 1.0\)"),
        ((u, y), {"rules": 60, "input_features": "none"}, ValueError,
             r"rules=60 needs 240 consequent parameters"),
        ((u, y), {"rules": 0}, ValueError, r"rules must be 'auto' or an int >= 1"),
        ((u, y), {"alpha0": 1.5}, ValueError, r"alpha0=1.5 must lie strictly inside"),
        ((u, y), {"alpha0": 0.2, "alpha_bounds": (0.3, 1.0)}, ValueError, r"alpha_bounds"),
        ((u, y), {"max_iter": -1}, ValueError, r"max_iter must be an int >= 0"),
        ((u, y), {"ridge": -1.0}, ValueError, r"ridge must lie in \[0.0, inf\)"),
        ((u, y), {"max_iters": 3}, TypeError, r"unknown setting\(s\) 'max_iters'.*max_iter"),
        ((u, y), {"na": 1.5}, TypeError, r"na must be an int >= 0, got float 1.5"),
        ((u, y[:-1]), {}, ValueError, r"same batch size and length"),
        ((u, torch.stack([y, y], -1)), {}, ValueError, r"y must have 1 channel"),
        ((u[None, None, :, None], y), {}, ValueError, r"u must have shape \(time,\)"),
        ((torch.ones(200, dtype=torch.int64), y), {}, TypeError, r"real floating-point"),
    ]
    u_nan = u.clone()
    u_nan[17] = math.nan
    y_inf = y.clone()
    y_inf[3] = math.inf
    cases += [((u_nan, y), {}, ValueError, r"u contains 1 non-finite value.*index \(0, 17, 0\)"),
              ((u, y_inf), {}, ValueError, r"y contains 1 non-finite value")]
    for args, kwargs, err, match in cases:
        with pytest.raises(err, match=match):
            identify(*args, **{**SMALL, "rules": 2, "max_iter": 0, **kwargs})


# -- monitoring ----------------------------------------------------------------------------------
def test_tensorboard_scalars_follow_the_records(data, tmp_path):
    u, y = data
    logger = TensorBoardLogger(tmp_path / "tb")
    _, history = identify(u, y, **SMALL, rules=2, max_iter=3, focus="prediction", rel_tol=0.0,
                          patience=100, logger=logger, validation=(u, y))
    logger.close()
    scalars = read_scalars(tmp_path / "tb")
    n = len(history.records)
    assert n == 4
    for tag in ("alpha", "J/prediction", "J_holdout/prediction", "J/validation", "lambda",
                "widths/mean", "rules"):
        assert tag in scalars, sorted(scalars)
    assert [s for s, _ in scalars["J/prediction"]] == list(range(1, n + 1))
    assert len(scalars["alpha"]) == n
    for (_, logged), rec in zip(scalars["alpha"], history.records):
        assert logged == pytest.approx(rec["alpha"], rel=1e-6)
    for (_, logged), rec in zip(scalars["J/prediction"], history.records):
        assert logged == pytest.approx(rec["cost"], rel=1e-6)
    assert all(v == 2.0 for _, v in scalars["rules"])


def test_fit_history_and_progress_free_defaults(full_fit):
    _, history = full_fit
    d = history.to_dict()
    assert set(d) >= {"records", "rule_search", "n_rules", "stop_reasons", "fit_seconds"}
    assert history.alpha_trace() == [r["alpha"] for r in history.records]
    assert history.n_rules == 2 and history.fit_seconds > 0
    assert set(history.stop_reasons) == {"prediction", "simulation"}


def test_no_warnings_beyond_known_ones(data, recwarn):
    warnings.simplefilter("always")
    identify(*data, **SMALL, rules=2, max_iter=1, sim_max_iter=1)
    ours = [w for w in recwarn if "torchfuzzy" in str(w.filename) or
            Path(str(w.filename)).name.startswith("test_")]
    assert not ours, [str(w.message) for w in ours]


def test_progress_covers_the_structure_and_rule_searches(capsys):
    """Issue 10/16: the phases before the stages (seconds to minutes on long data) show a
    counter too; progress=False prints nothing."""
    from torchfuzzy.datasets import fractional_hammerstein

    u, y, _ = fractional_hammerstein(240, alpha=0.5, seed=1)
    settings = {"max_order": 2, "max_delay": 1, "max_iter": 1, "sim_max_iter": 1}
    identify(u, y, progress=True, **settings)
    err = capsys.readouterr().err
    assert "structure search" in err and "candidates" in err and "rule search" in err
    identify(u, y, progress=False, **settings)
    assert capsys.readouterr().err == ""


@settings(max_examples=4, deadline=None, derandomize=True)
@given(
    log_su=st.integers(-12, 12),
    log_sy=st.integers(-12, 12),
    shift_u=st.sampled_from([0.0, 5.0, -1e3, 1e6]),
    shift_y=st.sampled_from([0.0, 273.15, -40.0, 101325.0]),
)
def test_the_fit_does_not_depend_on_the_units_of_u_or_y(log_su, log_sy, shift_u, shift_y):
    """Issue 16: under the default settings, scaling u or y by any factor in [1e-12, 1e12] and
    moving its zero (by up to 1e6 of its own spread: further, float64 has no digits left for
    the signal) gives the same fit % and α̂. The output in Pa instead of kPa once dropped the
    input part of φ as 'dead'; the units' zero once chose the operating point."""
    from torchfuzzy import fit_percent
    from torchfuzzy.datasets import fractional_hammerstein

    u, y, _ = fractional_hammerstein(300, alpha=0.5, seed=1)
    kw = {"max_order": 2, "max_delay": 1, "max_iter": 5, "sim_max_iter": 5, "progress": False}

    def fit(su, sy, cu, cy):
        uu, yy = (u + cu) * su, (y + cy) * sy
        model, _ = identify(uu[:200], yy[:200], **kw)
        with torch.no_grad():
            ys = model.simulate(uu[200:, None], y_init=yy[:200, None], u_init=uu[:200, None])
        return float(fit_percent(yy[200:], ys[0, :, 0])), float(model.alpha.detach())

    base_fit, base_alpha = fit(1.0, 1.0, 0.0, 0.0)
    got_fit, got_alpha = fit(10.0**log_su, 10.0**log_sy, shift_u, shift_y)
    assert got_fit == pytest.approx(base_fit, rel=1e-6)
    assert got_alpha == pytest.approx(base_alpha, rel=1e-6, abs=1e-9)


def test_offsets_do_not_change_the_default_fit():
    """Issue 16, offsets: under the defaults (the training means, a constant term where it
    helps), 101325 + y (Pa) and 5 + u give the same fit % and α̂. (offset='auto' also tries the
    units' own zero, which is information the user gives — 0 V is the lamp off — so it may
    rightly choose differently on shifted data.)"""
    from torchfuzzy import fit_percent
    from torchfuzzy.datasets import fractional_hammerstein

    u, y, _ = fractional_hammerstein(300, alpha=0.5, seed=1)
    kw = {"max_order": 2, "max_delay": 1, "max_iter": 5, "sim_max_iter": 5, "progress": False}
    results = []
    for cu, cy in ((0.0, 0.0), (5.0, 101325.0)):
        uu, yy = u + cu, y + cy
        model, _ = identify(uu[:200], yy[:200], **kw)
        with torch.no_grad():
            ys = model.simulate(uu[200:, None], y_init=yy[:200, None], u_init=uu[:200, None])
        results.append((float(fit_percent(yy[200:], ys[0, :, 0])), float(model.alpha.detach())))
    assert results[1][0] == pytest.approx(results[0][0], rel=1e-6)
    assert results[1][1] == pytest.approx(results[0][1], rel=1e-6, abs=1e-9)


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda u, y: (torch.stack([u, torch.full_like(u, 3.0)], -1), y),
         r"input 2 does not vary on the training data \(range 0 around 3\)"),
        (lambda u, y: (u, 1e5 + 1e-12 * y), r"the output does not vary"),
        (lambda u, y: (u * 1e-310, y), r"input 1 has values of at most .*e-310.*underflow"),
        (lambda u, y: (u, y * 1e300), r"the output has values up to .*e\+300.*overflow"),
    ],
)
def test_data_that_cannot_identify_anything_is_refused_by_name(make, match):
    """Issue 16: a constant input gave -223 793 % with exit 0, data x 1e-310 NaN metrics."""
    u, y = fractional_arx(120, 0.5, (-0.4, 0.1), (0.5, 0.25))
    with pytest.raises(ValueError, match=match):
        identify(*make(u, y), progress=False)
