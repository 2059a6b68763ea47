"""The constant term of a rule base: chosen with the rules, where the linear search cannot see it.

``bias="auto"`` is first decided by the structure search (:mod:`.structure`), on the one-rule
fractional ARX. For one linear model around the training means a constant is rarely worth its
parameter. In a rule base it is another thing: a constant per rule makes each local model
affine, a tangent of the nonlinearity where its rule holds instead of a line through the
operating point, and that is the Takagi–Sugeno model as it is usually fitted. On the pH
recording (a titration curve between the flows and the output) the linear search keeps no
constant, and the same structure's rule base with one lowers the held-out free-run score from
0.547 to 0.465.

So once the rule search finds that several rules pay, the chosen structure's rule base with the
other choice of constant is grown and scheduled as the first was (same seed, same stages), and
replaces it only if its held-out score (the rule search's own: the tail and one tail earlier)
is lower by ``CONSTANT_MARGIN``. This runs before the orders are compared (:mod:`.orders`), whose
smaller structures then take the kept constant.

Not for long recordings (``simulation.AUTO_MIN_ROWS``), for the reason :mod:`.orders` gives.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from ..model import FractionalTSModel
from .orders import ORDER_MARGIN, Fitted, contest, rules_compared
from .settings import AUTO, Settings
from .structure import Structure

__all__ = ["CONSTANT_MARGIN", "applies", "compare_constant"]

# The other constant must lower the held-out score by this fraction, as smaller orders must.
CONSTANT_MARGIN = ORDER_MARGIN


def applies(s: Settings, model: FractionalTSModel, data: Any = None) -> bool:
    """Whether the constant is compared with rules: ``bias="auto"``, the rule count grown on the
    held-out free run, a rule base of several rules (for one rule the structure search has
    compared both already), and no recording of ``data`` long enough for windowed held-out
    runs."""
    return rules_compared(s, data) and s.bias == AUTO and model.n_rules > 1


def compare_constant(
    s: Settings,
    structure: Structure,
    fitted: Fitted,
    initialise: Callable[[Structure], Fitted],
) -> tuple[Structure, Fitted, dict | None]:
    """The rule base of ``structure`` (``fitted``) against that of the same structure with the
    other choice of constant term.

    Returns:
        ``(structure, fitted, report)``: the kept one, and ``{"tried": [...], "kept": bias}``
        (``None`` where nothing was compared).
    """
    if not applies(s, fitted[0], fitted[1]):
        return structure, fitted, None
    other = dataclasses.replace(structure, bias=not structure.bias)
    best, best_fitted, tried = contest(structure, fitted, [other], initialise, CONSTANT_MARGIN)
    return best, best_fitted, {"tried": tried, "kept": best.bias}
