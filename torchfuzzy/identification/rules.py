"""The rule base before the nonlinear stages: centres, widths, the rule count, and θ.

With ``rules="auto"`` SKFCM grows the rule count on the fitted rows and scores each count by a
scorer from ``SCORERS`` on the held-out rows; a fixed count goes straight through
satisfactory-FCM candidates → K-means → FCM; one rule is the fractional ARX (one centre at the
mean, unit width, so every membership is 1).
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Callable

import torch
from torch import Tensor

from ..clustering import SKFCM, fcm, fuzzy_widths, kmeans, satisfactory_candidates
from ..consequent import _solve_consequents
from ..model import FractionalTSModel
from .history import FitHistory
from .run import TrainingData
from .settings import Resolved, Settings

__all__ = ["SCORERS", "choose_rules", "initialise"]

# A scorer gets (model, φ, target, n_head, ridge) and returns score(centers, widths) -> float.
Scorer = Callable[
    [FractionalTSModel, Tensor, Tensor, int, float], Callable[[Tensor, Tensor], float]
]


def one_step_scorer(
    model: FractionalTSModel, phi: Tensor, target: Tensor, n_head: int, ridge: float
) -> Callable[[Tensor, Tensor], float]:
    """Held-out one-step MSE of the rule base (centres, widths) with θ solved on the head."""
    scratch = copy.deepcopy(model)
    with torch.no_grad():
        Z_all = scratch._standardise(phi)

    def score(centers: Tensor, widths: Tensor) -> float:
        scratch.set_rules(centers, widths)
        with torch.no_grad():
            mu = scratch.scheduler(Z_all)
            theta = _solve_consequents(
                phi[:, :n_head],
                mu[:, :n_head],
                target[:, :n_head, 0],
                ridge=ridge,
                bias=scratch.bias,
            )
            scratch.consequent.load_solution(theta)
            y_hat = scratch.consequent(phi[:, n_head:], mu[:, n_head:])
            return float((target[:, n_head:] - y_hat).square().mean())

    return score


SCORERS: dict[str, Scorer] = {"one_step": one_step_scorer}


def choose_rules(
    model: FractionalTSModel, data: TrainingData, s: Settings, resolved: Resolved
) -> tuple[Tensor, Tensor, list[dict], dict | None]:
    """Centres and widths on the fitted rows; an automatic count is scored on the held-out rows.

    Returns:
        ``(centers, widths, rule_search, collapse)``: SKFCM's history and collapse report for an
        automatic count (empty and ``None`` otherwise).
    """
    n_head = data.n_fit
    with torch.no_grad():
        phi = model._regressors(data.u, data.y)
        Z_all = model._standardise(phi)
    Z_head = Z_all[:, :n_head].reshape(-1, Z_all.shape[-1])
    if s.rules == 1:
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

    score = SCORERS["one_step"](model, phi, data.y[:, model.max_lag :], n_head, s.ridge)
    sk = SKFCM(delta=s.delta, alpha_w=s.alpha_w, max_clusters=resolved.max_rules)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=UserWarning)  # reported in the history instead
        sk.fit(Z_head, score=score)
    return sk.cluster_centers_, sk.widths_, sk.history_, sk.collapse_


def initialise(
    model: FractionalTSModel, data: TrainingData, s: Settings, resolved: Resolved
) -> FitHistory:
    """Standardisation statistics, the rule base and θ by global least squares (eq 20)."""
    model.fit_standardization(data.u, data.y)
    centers, widths, search, collapse = choose_rules(model, data, s, resolved)
    model.set_rules(centers, widths)
    model.fit_consequents(data.u, data.y, ridge=s.ridge)
    return FitHistory(rule_search=search, collapse=collapse)
