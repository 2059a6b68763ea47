"""The rule base before the nonlinear stages: centres, widths, the rule count, and θ.

With ``rules="auto"`` SKFCM grows the rule count on the fitted rows and scores each count by a
scorer from ``SCORERS`` on the held-out rows (``rule_score``): ``"free_run"`` (the default) also
weighs SKFCM's rule base against the one-rule model and keeps it only if it lowers the held-out
free-run error by ``GROWTH_MARGIN``, so the count can end at 1; ``"one_step"`` is the paper's
criterion. A fixed count goes straight through satisfactory-FCM candidates → K-means → FCM; one
rule is the fractional ARX (one centre at the mean, unit width, so every membership is 1).
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Callable

import torch
from torch import Tensor

from ..clustering import SKFCM, fcm, fuzzy_widths, kmeans, satisfactory_candidates
from ..consequent import _solve_consequents
from ..model import FractionalTSModel, SimulationDivergedError
from .guard import local_models_stable
from .history import FitHistory
from .run import TrainingData
from .settings import Resolved, Settings

__all__ = ["SCORERS", "choose_rules", "initialise"]

# A scorer gets (model, data, ridge) and returns score(centers, widths) -> float, lower is better:
# the held-out cost of that rule base with θ solved by least squares on the fitted rows.
ScoreFn = Callable[[Tensor, Tensor], float]
Scorer = Callable[[FractionalTSModel, TrainingData, float], ScoreFn]


def _scratch_solver(
    model: FractionalTSModel, data: TrainingData, ridge: float
) -> tuple[FractionalTSModel, Callable[[Tensor, Tensor], Tensor]]:
    """A copy of the model and a function that installs a rule base in it, solves θ on the
    fitted rows and returns the memberships of every row."""
    scratch = copy.deepcopy(model)
    n_head = data.n_fit
    with torch.no_grad():
        phi = scratch._regressors(data.u, data.y)
        Z_all = scratch._standardise(phi)
    target = data.y[:, model.max_lag :]

    def install(centers: Tensor, widths: Tensor) -> Tensor:
        scratch.set_rules(centers, widths)
        mu = scratch.scheduler(Z_all)
        theta = _solve_consequents(
            phi[:, :n_head], mu[:, :n_head], target[:, :n_head, 0], ridge=ridge, bias=scratch.bias
        )
        scratch.consequent.load_solution(theta)
        return mu

    return scratch, install


def one_step_scorer(model: FractionalTSModel, data: TrainingData, ridge: float) -> ScoreFn:
    """Held-out one-step MSE (the paper's criterion)."""
    scratch, install = _scratch_solver(model, data, ridge)
    n_head = data.n_fit
    with torch.no_grad():
        phi = scratch._regressors(data.u, data.y)
    target = data.y[:, model.max_lag :]

    @torch.no_grad()
    def score(centers: Tensor, widths: Tensor) -> float:
        mu = install(centers, widths)
        y_hat = scratch.consequent(phi[:, n_head:], mu[:, n_head:])
        return float((target[:, n_head:] - y_hat).square().mean())

    return score


def free_run_scorer(model: FractionalTSModel, data: TrainingData, ridge: float) -> ScoreFn:
    """Held-out free-run MSE: the tail simulated after its measured past; a run that diverges,
    or a rule base with an unstable local model, scores ``inf`` (what a plant model must do,
    SPEC §5.3)."""
    scratch, install = _scratch_solver(model, data, ridge)
    t0 = model.max_lag + data.n_fit
    u, y = data.u, data.y

    @torch.no_grad()
    def score(centers: Tensor, widths: Tensor) -> float:
        install(centers, widths)
        if scratch.n_rules > 1 and not local_models_stable(scratch):
            return math.inf
        try:
            y_sim = scratch.simulate(u[:, t0:], y_init=y[:, :t0], u_init=u[:, :t0])
        except SimulationDivergedError:
            return math.inf
        return float((y[:, t0:] - y_sim).square().mean())

    return score


SCORERS: dict[str, Scorer] = {"one_step": one_step_scorer, "free_run": free_run_scorer}

# A larger rule base must lower the held-out cost of the one-rule model by this fraction.
GROWTH_MARGIN = 0.02


def choose_rules(
    model: FractionalTSModel, data: TrainingData, s: Settings, resolved: Resolved
) -> tuple[Tensor, Tensor, list[dict], dict | None]:
    """Centres and widths on the fitted rows; an automatic count is scored on the held-out rows.

    Returns:
        ``(centers, widths, rule_search, collapse)``: SKFCM's history and collapse report for an
        automatic count (empty and ``None`` otherwise).
    """
    with torch.no_grad():
        Z_all = model._standardise(model._regressors(data.u, data.y))
    Z_head = Z_all[:, : data.n_fit].reshape(-1, Z_all.shape[-1])
    if s.rules == 1 or (s.rules == "auto" and resolved.max_rules < 2):
        # One rule: the fractional ARX (also all that the rows support for an automatic count).
        return Z_head.mean(0, keepdim=True), Z_head.new_ones(1), [], None
    if s.rules != "auto":
        with warnings.catch_warnings():
            # δ ≈ 0 asks for exactly `rules` candidates: stopping at the cap is the intent.
            warnings.simplefilter("ignore", category=UserWarning)
            cand = satisfactory_candidates(
                Z_head, delta=1e-12, alpha_w=s.alpha_w, max_centers=int(s.rules)
            )
        km = kmeans(Z_head, cand.centers)
        res = fcm(Z_head, km.centers)
        return res.centers, fuzzy_widths(Z_head, res.centers, res.membership), [], None

    score = SCORERS[s.rule_score](model, data, s.ridge)
    sk = SKFCM(delta=s.delta, alpha_w=s.alpha_w, max_clusters=resolved.max_rules)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=UserWarning)  # reported in the history instead
        sk.fit(Z_head, score=score)
    if s.rule_score == "one_step":  # the paper: SKFCM's count stands
        return sk.cluster_centers_, sk.widths_, sk.history_, sk.collapse_
    # Grown from one: SKFCM's rule base is kept only if it beats the one-rule model clearly.
    one = (Z_head.mean(0, keepdim=True), Z_head.new_ones(1))
    single = score(*one)
    search = [{"n_clusters": 1, "score": single}, *sk.history_]
    best = min((r["score"] for r in sk.history_ if r.get("score") is not None), default=math.inf)
    if not best < single * (1.0 - GROWTH_MARGIN):
        return *one, search, sk.collapse_
    return sk.cluster_centers_, sk.widths_, search, sk.collapse_


def initialise(
    model: FractionalTSModel, data: TrainingData, s: Settings, resolved: Resolved
) -> FitHistory:
    """Standardisation statistics, the rule base and θ by global least squares (eq 20)."""
    model.fit_standardization(data.u, data.y)
    centers, widths, search, collapse = choose_rules(model, data, s, resolved)
    model.set_rules(centers, widths)
    model.fit_consequents(data.u, data.y, ridge=s.ridge)
    return FitHistory(rule_search=search, collapse=collapse)
