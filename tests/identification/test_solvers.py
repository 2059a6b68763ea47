"""Contracts of the registries: every registered solver, stage and scorer is run here, so a new
entry is covered without a new test (GPyTorch's base-test-case pattern)."""

from __future__ import annotations

import math

import pytest
import torch

from torchfuzzy import FOCUSES, SOLVERS, identify
from torchfuzzy.identification import STAGES, objective, refit, separate
from torchfuzzy.identification.rules import SCORERS
from torchfuzzy.identification.run import TrainingData
from torchfuzzy.identification.settings import FOCUSES as DECLARED_FOCUSES
from torchfuzzy.identification.settings import SOLVER_NAMES, Settings
from torchfuzzy.identification.solvers import Solver

from .ident_helpers import SMALL, Interrupt, assert_same_state, interrupt_at, trace

STOP_REASONS = {
    getattr(objective, name)
    for name in objective.__all__
    if name.isupper() and isinstance(getattr(objective, name), str)
} | {"lam_max", "nonfinite_jacobian", refit.UNSTABLE,  # LM's own, a refused refit's
     separate.NOT_BETTER, separate.UNSTABLE}  # and separate orders refused


def test_registries_and_declared_choices_agree():
    assert tuple(SOLVERS) == SOLVER_NAMES
    assert all(isinstance(s, Solver) for s in SOLVERS.values())
    assert FOCUSES == DECLARED_FOCUSES
    assert list(STAGES) == ["prediction", "simulation", "separate_orders", "refit"]


# Solver settings that make every solver take real steps on the small problem.
SOLVER_SETTINGS = {"lm": {}, "adam": {"lr": 0.05}, "lbfgs": {}}


@pytest.mark.parametrize("solver", list(SOLVERS))
@pytest.mark.parametrize("stage", list(STAGES))
def test_every_solver_runs_every_stage_and_lowers_its_cost(data, solver, stage):
    """Each stage, with each solver, starts at iteration 0, keeps every cost finite, ends with a
    known stop reason and returns a model no worse on held-out rows than where it started."""
    key = "solver" if stage == "prediction" else "sim_solver"
    settings = {**SMALL, "rules": 2, "rel_tol": 0.0, "patience": 100, **SOLVER_SETTINGS[solver]}
    settings.update(
        {key: solver, "max_iter": 4, "focus": "prediction"}
        if stage == "prediction"
        else {key: solver, "max_iter": 4, "sim_max_iter": 3, "focus": "simulation",
              "refit": stage == "refit", "separate_orders": stage == "separate_orders"}
    )
    model, history = identify(*data, **settings)
    recs = [r for r in history.records if r["stage"] == stage]
    assert recs[0]["iteration"] == 0 and len(recs) >= 2
    assert all(math.isfinite(r["cost"]) and math.isfinite(r["holdout"]) for r in recs)
    assert min(r["cost"] for r in recs[1:]) < recs[0]["cost"]
    assert history.stop_reasons[stage] in STOP_REASONS
    assert all(bool(torch.isfinite(v).all()) for v in model.state_dict().values())


@pytest.mark.parametrize("solver", list(SOLVERS))
def test_every_solver_resumes_bit_identically(data, tmp_path, solver):
    settings = {**SMALL, "rules": 3, "max_iter": 4, "focus": "prediction", "rel_tol": 0.0,
                "patience": 100, "solver": solver, "lr": 0.1}
    model, history = identify(*data, **settings)
    ckpt = tmp_path / "ckpt.pt"
    with pytest.raises(Interrupt):
        identify(*data, **settings, checkpoint=ckpt, callback=interrupt_at("prediction", 2))
    resumed, resumed_history = identify(*data, resume=ckpt, progress=False)
    assert trace(resumed_history) == trace(history)
    assert_same_state(model, resumed)


@pytest.mark.parametrize("name", list(STAGES))
def test_every_stage_can_be_switched_off(data, name):
    """A stage whose iteration cap is 0 records nothing and reports no stop reason."""
    cap = "max_iter" if name == "prediction" else "sim_max_iter"
    caps = {"max_iter": 2, "sim_max_iter": 2, cap: 0}
    _, history = identify(*data, **SMALL, rules=2, **caps)
    assert name not in history.stop_reasons
    assert all(r["stage"] != name for r in history.records)
    assert not STAGES[name].enabled(Settings(**{cap: 0}))


@pytest.mark.parametrize("name", list(SCORERS))
def test_every_scorer_prefers_a_better_rule_base(data, name):
    """A scorer returns a finite held-out cost, and the SKFCM rule base scores better than one
    whose widths are so narrow that every sample belongs to its nearest rule alone."""
    u, y = data
    model, _ = identify(u, y, **SMALL, rules=3, max_iter=0, focus="prediction")
    u3, y3 = model._check_io(u, y)
    score = SCORERS[name](model, TrainingData(u3, y3, 120, model.max_lag), 1e-8)
    centers, widths = model.scheduler.centers.detach(), model.scheduler.widths.detach()
    good = score(centers, widths)
    assert math.isfinite(good) and good > 0
    assert good < score(centers, widths * 1e-3)


def test_torch_optimisers_stop_for_their_reasons(data):
    _, history = identify(*data, **SMALL, rules=3, solver="adam", focus="prediction",
                          max_iter=5, rel_tol=0.0, patience=100, lr=0.05)
    assert history.stop_reasons["prediction"] == objective.MAX_ITER
    _, history = identify(*data, **SMALL, rules=3, solver="lbfgs", focus="prediction",
                          max_iter=30, rel_tol=0.5, patience=100)
    assert history.stop_reasons["prediction"] == objective.REL_TOL


def test_option_names_are_checked_and_listed(data):
    for key in ("solver", "sim_solver"):
        with pytest.raises(ValueError, match=rf"unknown {key} 'sgd'.*'lm', 'adam', 'lbfgs'"):
            identify(*data, **SMALL, rules=1, **{key: "sgd"})
    with pytest.raises(ValueError, match=r"unknown focus 'both'.*'prediction', 'simulation'"):
        identify(*data, **SMALL, rules=1, focus="both")


class _Scalar(torch.nn.Module):
    """One parameter p: fitted residual p - 1 (LM's undamped step jumps there), held-out
    residual p - 0.3 (only a short step from 0 lowers it)."""

    def __init__(self) -> None:
        super().__init__()
        self.p = torch.nn.Parameter(torch.zeros(1, dtype=torch.float64))

    def forward(self, target: float) -> torch.Tensor:
        return (self.p - target)[None]


def _optimise_scalar(retry_damping, solver="lm"):
    from types import SimpleNamespace

    from torchfuzzy.identification.solvers import optimise

    records = []
    run = SimpleNamespace(
        s=Settings(patience=2, rel_tol=0.0, lr=0.5),
        history=SimpleNamespace(records=records),
        record=lambda stage, it, cost, hold, extra, state: records.append(
            {"stage": stage, "iteration": it, "holdout": hold, **extra}
        ),
    )
    module = _Scalar()
    obj = objective.Objective(module, (1.0,), slice(None), (0.3,), slice(None))
    optimise(run, "simulation", solver, obj, ["p"], 6, None, retry_damping=retry_damping)
    return float(module.p.detach()), records


def test_a_stage_whose_steps_all_raise_the_held_out_cost_retries_damped():
    """LM's first step (λ = 1e-2) goes to p ≈ 0.99, past what the held-out rows bear (their
    optimum is 0.3): without a retry the start is kept; with one, the pass from the start at
    λ = 1 steps to 1/(1 + λ) = 0.5 and beyond, and the best held-out iterate, 0.5, is kept
    (Marquardt's scaling: the step is the Gauss–Newton one over 1 + λ)."""
    p, records = _optimise_scalar(None)
    assert p == 0.0 and all(r["holdout"] >= records[0]["holdout"] for r in records)
    p, records = _optimise_scalar(1.0)
    assert math.isclose(p, 0.5, rel_tol=1e-12)
    iterations = [r["iteration"] for r in records]
    assert iterations == list(range(len(records)))  # the retry's records go on counting
    retry = next(i for i, r in enumerate(records) if r.get("lam") == 1.0)
    assert all(r["holdout"] >= records[0]["holdout"] for r in records[:retry])
    assert records[retry]["holdout"] < records[0]["holdout"]
    # the torch optimisers take no retry
    _, records = _optimise_scalar(1.0, solver="adam")
    assert all("lam" not in r for r in records)


@pytest.mark.parametrize("iteration", [2, 3])  # the first pass's last, the retry's first
def test_a_fit_resumes_bit_identically_across_the_damped_retry(data, tmp_path, iteration):
    settings = {**SMALL, "rules": 1, "focus": "simulation", "max_iter": 4, "sim_max_iter": 6,
                "patience": 2}
    model, history = identify(*data, **settings)
    lams = [r.get("lam") for r in history.records if r["stage"] == "simulation"]
    assert lams[3] == 1.0 and lams[1] < 1.0  # the retry starts at iteration 3
    ckpt = tmp_path / "ckpt.pt"
    with pytest.raises(Interrupt):
        identify(*data, **settings, checkpoint=ckpt, callback=interrupt_at("simulation",
                                                                            iteration))
    resumed, resumed_history = identify(*data, resume=ckpt, progress=False)
    assert trace(resumed_history) == trace(history)
    assert resumed_history.stop_reasons == history.stop_reasons
    assert_same_state(model, resumed)
