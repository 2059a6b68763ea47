"""Input features for a rule base: a basis the linear search kept must pay with the rules too.

``input_features="auto"`` searches the structure with each basis (:mod:`torchfuzzy.features`;
the partition only where the cubic paid) and keeps one where the one-rule model's held-out free
run is 2 % better than without. That compares linear models: a basis can buy a linear model what
rules buy the plain φ, and then the rule base without it is the better model. On pH the cubic
basis won the linear search (one rule, held-out score 0.851), and the rule base without it, with
a constant per rule, scores 0.465 on the same held-out rows (test free-run fit −84.7 against
19.6 %).

So where a basis was kept, the structure the search found without one gets its own rule base
as well (grown, scheduled, with the constant and the orders compared, as the first), and the
basis stays only if its rule base lowers that held-out score (the rule search's: the tail and
one tail earlier) by ``BASIS_MARGIN``: a near-tie keeps the paper's φ, the simpler model.
A partition with more sets (``feature_sets="auto"``) can win the linear search by what rules
would buy a coarser one; where the rules refuse it, the coarser partitions it replaced get a
rule base in turn (on a tanh Hammerstein, five sets won the linear search and lost to the plain
rule base, while three sets beat it: test free-run fit 76.1 % against 89.0 %).

Not for long recordings (``simulation.AUTO_MIN_ROWS``), for the reason :mod:`.orders` gives.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from .orders import ORDER_MARGIN, Fitted, entry, rule_score, rules_compared
from .settings import AUTO, Settings
from .structure import Structure

__all__ = ["BASIS_MARGIN", "applies", "compare_basis"]

# A basis must lower the held-out score of the rule base without it by this fraction, as
# smaller orders and the other constant must.
BASIS_MARGIN = ORDER_MARGIN

# (structure, its rule base, the structure report with what was compared)
Result = tuple[Structure, Fitted, "dict | None"]


def applies(s: Settings, data: Any = None) -> bool:
    """Whether a kept basis is compared with rules: ``input_features="auto"``, the rule count
    grown on the held-out free run, and no recording of ``data`` (a ``TrainingData``) long
    enough for windowed held-out runs."""
    return rules_compared(s, data) and s.input_features == AUTO


def compare_basis(
    s: Settings,
    result: Result,
    plain: Structure | None,
    rule_base: Callable[[Structure], Result],
    coarser: Sequence[Structure] = (),
) -> Result:
    """The rule base of the structure with a basis (``result``) against that of ``plain``, the
    structure the search found without one (``None``: no basis was kept, nothing to compare).
    Where the rules refuse a partition that replaced coarser ones (``feature_sets="auto"``),
    those get a rule base in turn, nearest first: a finer partition can win the linear search
    by what rules would buy the coarser one.

    Returns:
        The kept ``(structure, fitted, report)``; where the two were compared, ``report`` has
        ``features_with_rules``: ``{"tried": [without, with, …], "kept": basis or "none"}``.
    """
    if plain is None or not applies(s, result[1][1]):
        return result
    try:
        rival = rule_base(plain)
    except ValueError:  # too few rows for the plain rule base: the basis stays
        return result
    plain_score = rule_score(rival[1][0], rival[1][3])

    def with_basis() -> Iterator[Result]:
        yield result
        for structure in coarser:  # built only where the finer ones were refused
            try:
                yield rule_base(structure)
            except ValueError:  # a coarser partition too few rows can take: the next one
                continue

    tried = [entry(rival[0], rival[1], plain_score)]
    kept, kept_basis = rival, "none"
    for current in with_basis():
        structure, fitted = current[0], current[1]
        score = rule_score(fitted[0], fitted[3])
        tried.append(entry(structure, fitted, score))
        # a finite score beats a diverged one; two diverged ones keep the simpler model
        if math.isfinite(score) and score < (1.0 - BASIS_MARGIN) * plain_score:
            kept, kept_basis = current, structure.features
            break
    compared = {"tried": tried, "kept": kept_basis}
    return kept[0], kept[1], {**(kept[2] or {}), "features_with_rules": compared}
