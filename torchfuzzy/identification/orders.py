"""Orders for a rule base: the linear search's, or smaller ones where the rules need fewer lags.

The structure search (:mod:`.structure`) scores the one-rule fractional ARX. On a nonlinear
plant its winner is also the linear model that best mimics the nonlinearity, and a linear
model does that with more lags: on the fractional NARX of the benchmark (α = 0.5, two output
lags) it picks na = 8, nb = 7, where its own two-lag structures with rules reach the lower
held-out free-run error and the true order. Once the rule search finds that several rules
pay, so the plant is nonlinear, the ``SMALL_CANDIDATES`` structures with orders up to
``SMALL_ORDER`` that the same linear search ranks best (at the chosen delays, input features
and constant term) each get their own rule base, grown and scheduled as the winner's was. One
replaces the winner only if its rule base lowers the held-out free-run error (the rule
search's own score: the tail and one tail earlier) by ``ORDER_MARGIN``: a near-tie keeps the
structure the linear search chose.

Only while no recording has more than ``simulation.AUTO_MIN_ROWS`` fitted rows (every DaISy
recording): beyond, the held-out runs are windows and each rule base's growth costs seconds
more per candidate (``scripts/bench_scale.py`` at 1e5 samples: 88.4 s with the comparison,
whose candidates lost, 79.9 s without it and 78.7 s before it existed, run back to back), so
long recordings keep the linear search's orders and the cost issue 12 measured.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from ..model import FractionalTSModel
from .history import FitHistory
from .rules import GROWTH_MARGIN
from .settings import AUTO, Settings
from .simulation import is_long
from .structure import Structure

__all__ = [
    "ORDER_MARGIN", "SMALL_CANDIDATES", "SMALL_ORDER", "compare_orders", "contest", "entry",
    "rule_score", "rules_compared",
]

# The largest na and nb of the smaller structures, and how many of them get a rule base.
SMALL_ORDER = 3
SMALL_CANDIDATES = 2
# A smaller structure's rule base must lower the winner's held-out score by this fraction (the
# margin a larger rule base and another antecedent must beat, for the same reason).
ORDER_MARGIN = GROWTH_MARGIN

# (model, data, resolved, history) of one structure's initialised rule base
Fitted = tuple[FractionalTSModel, Any, Any, FitHistory]


def rules_compared(s: Settings, data: Any = None) -> bool:
    """Whether rule bases can be compared with one another: the rule count grown on the
    held-out free run (its score is what they are compared by) and no recording of ``data`` (a
    ``TrainingData``) long enough for windowed held-out runs (each rule base's growth would
    cost seconds more)."""
    return (data is None or not is_long(data)) and s.rules == AUTO and s.rule_score == "free_run"


def applies(s: Settings, model: FractionalTSModel, data: Any = None) -> bool:
    """Whether the orders are compared: both searched, the rule count grown on the held-out free
    run, an antecedent that means the same at any orders (``"auto"`` or all of φ), a rule base
    of several rules (a linear plant keeps the linear search's orders), and no recording of
    ``data`` (a ``TrainingData``) long enough for windowed held-out runs."""
    return (
        rules_compared(s, data)
        and s.na == AUTO
        and s.nb == AUTO
        and (s.antecedent == AUTO or s.antecedent is None)
        and model.n_rules > 1
    )


def rule_score(model: FractionalTSModel, history: FitHistory) -> float:
    """The held-out score of the rule base ``initialise`` kept: its antecedent's (where several
    were compared), else its rule count's; ``inf`` where it diverged."""
    kept = list(model.antecedent)
    for tried in history.antecedents:
        if tried["columns"] == kept:
            return math.inf if tried["score"] is None else tried["score"]
    for count in history.rule_search:
        if count["n_clusters"] == model.n_rules:
            return math.inf if count["score"] is None else count["score"]
    return math.inf


def compare_orders(
    s: Settings,
    structure: Structure,
    fitted: Fitted,
    ranking: Callable[[], list[Structure]],
    initialise: Callable[[Structure], Fitted],
) -> tuple[Structure, Fitted, dict | None]:
    """The linear winner's rule base against those of the best smaller structures.

    Args:
        s: the settings.
        structure: the linear search's winner, whose rule base is ``fitted``.
        fitted: ``(model, data, resolved, history)`` of that rule base.
        ranking: the structures with na, nb <= ``SMALL_ORDER`` at the winner's delays, input
            features and constant term, best first (called only where the orders are compared).
        initialise: builds and initialises a structure's model (as the winner's was).

    Returns:
        ``(structure, fitted, report)``: the kept one, and what was compared (``None`` where
        nothing was).
    """
    if not applies(s, fitted[0], fitted[1]):
        return structure, fitted, None
    key = (structure.na, structure.nb, structure.nk)
    try:
        ranked = ranking()
    except ValueError:  # every smaller structure diverges on the held-out tail: none to try
        ranked = []
    smaller = [c for c in ranked if (c.na, c.nb, c.nk) != key][:SMALL_CANDIDATES]
    best, best_fitted, tried = contest(structure, fitted, smaller, initialise)
    report = {"tried": tried, "kept": {"na": best.na, "nb": list(best.nb), "nk": list(best.nk)}}
    return best, best_fitted, report


def contest(
    structure: Structure,
    fitted: Fitted,
    candidates: list[Structure],
    initialise: Callable[[Structure], Fitted],
    margin: float = ORDER_MARGIN,
) -> tuple[Structure, Fitted, list[dict]]:
    """``structure`` (whose rule base is ``fitted``) against each candidate's own rule base, in
    turn: a candidate replaces the best so far only if its :func:`rule_score` is lower by
    ``margin``, so a near-tie keeps the incumbent. A candidate whose rule base cannot be built
    (too few rows: ``ValueError``) is not one. Returns the kept structure, its rule base and
    one entry per rule base scored (the incumbent's first)."""
    best, best_fitted = structure, fitted
    best_score = rule_score(fitted[0], fitted[3])
    tried = [entry(structure, fitted, best_score)]
    for candidate in candidates:
        try:
            result = initialise(candidate)
        except ValueError:
            continue
        score = rule_score(result[0], result[3])
        tried.append(entry(candidate, result, score))
        if score < best_score * (1.0 - margin):
            best, best_fitted, best_score = candidate, result, score
    return best, best_fitted, tried


def entry(structure: Structure, fitted: Fitted, score: float) -> dict:
    """What a report says of one rule base that was scored."""
    return {
        "na": structure.na,
        "nb": list(structure.nb),
        "nk": list(structure.nk),
        "alpha0": structure.alpha0,
        "bias": structure.bias,
        "features": structure.features or "none",
        **({"sets": structure.feature_sets} if structure.features == "partition" else {}),
        "n_rules": int(fitted[0].n_rules),
        "score": score if math.isfinite(score) else None,
    }
