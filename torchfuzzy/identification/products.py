"""Output products in the consequents: a bilinear feedback, kept where the held-out free run pays.

The paper's consequents are linear in φ, so a term such as its academic example's
a2 Δ^α y(k-2) Δ^α y(k-1) is reached only through rules, which approximate the product piecewise
and flatten it beyond their outer centres; the free run then misses exactly the excursions the
product drives. With ``output_products`` the consequents also take Δ^α y(k-i) Δ^α y(k-j),
1 <= i <= j <= na (:func:`torchfuzzy.regressors.output_pairs`), and stay linear in θ, so least
squares still applies; the free run feeds the products back
(:mod:`torchfuzzy._recursion`).

The linear structure search cannot score them (its free run is a linear recursion), and the
orders it picks stand in for the products with more lags, at another α (academic example, seed
2: na = 4, nb = 6 at α ≈ 0). So ``output_products="auto"`` first profiles α for the kept
structure's one-rule model with and without them (least squares on the fitted rows, the rule
search's held-out free-run score, over the structure search's grid and refined by golden
section). Only where the products lower that score by ``PRODUCTS_MARGIN`` are the small
structures (na, nb <= ``SMALL_ORDER``, at the kept delays, input features and constant term)
given them too and profiled (the ``REFINED`` best refined), and the best of all must pay twice
more, each time by the margin: at its own orders against the one-rule model without them (the
best of several structures can win by its orders alone), and then with its rule base, grown as
the kept structure's was, against the kept rule base (the rule search's held-out score: the tail
and one tail earlier).

Only around an operating point (the training means, or a given one; not where ``offset="auto"``
kept the units' zero), and not for long recordings (``simulation.AUTO_MIN_ROWS``), for the
reason :mod:`.orders` gives.

The input lags' products (``input_products``: Δ^α u(k-i) Δ^α u(k-j) of each input's own lags,
a static nonlinearity after Δ^α, such as the academic example's other reading, (Δ^α u)²) are
compared the same way (:data:`INPUT`), after the output products, on the rule base those left:
the linear search cannot score them either (its φ has no column for them).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import torch

from .orders import ORDER_MARGIN, Fitted, entry, rule_score, rules_compared
from .rules import _held_out_score, _plain, held_out_scores
from .settings import AUTO, Settings
from .structure import Structure, alpha_bracket, alpha_grid, golden_section

__all__ = [
    "INPUT", "OUTPUT", "PRODUCTS_MARGIN", "Kind", "applies", "compare_products", "start_alpha",
]

# The products must lower the held-out score of the kept rule base by this fraction, as smaller
# orders, the other constant and a basis must.
PRODUCTS_MARGIN = ORDER_MARGIN

# (structure, its rule base, the structure report with what was compared)
Result = tuple[Structure, Fitted, "dict | None"]


@dataclasses.dataclass(frozen=True)
class Kind:
    """Which products are compared: the :class:`Structure` field that gives them to a
    structure, the setting (and report key) that asks for them, whether a structure has the
    lags they multiply, and how the screen at the kept orders decides: on refined profiles
    (else the grid's, each refined only once the screen passes), whether the one-rule model
    with them must also score below the kept rule base, and at which orders it runs (the kept
    ones, or more lags where those leave the products nothing to multiply)."""

    field: str
    setting: str
    has_lags: Callable[[Structure], bool]
    refined_screen: bool = True
    beat_rules: bool = False
    screened_at: Callable[[Structure], Structure] = lambda st: st


def _two_output_lags(structure: Structure) -> Structure:
    """The orders the output products' screen runs at: the kept ones with at least two output
    lags. With one, the only product is Δ^α y(k-1)², and a system whose product is
    Δ^α y(k-1) Δ^α y(k-2) has nothing to show there: the academic example (4000 samples, no
    noise) kept na = 1, the screen refused the products and the fit reached 82.1 % with α̂
    0.680 instead of the 99.8 % and 0.599 it reaches on 1000."""
    return structure if structure.na >= 2 else dataclasses.replace(structure, na=2, report=None)


OUTPUT = Kind("products", "output_products", lambda st: st.na > 0, screened_at=_two_output_lags)
# The input lags' products never feed back, so they cost a richer forcing, not a bilinear
# feedback; the same comparison decides them, after the output products'. Their screen is
# cheaper, for the comparison's cost (BENCHMARKS.md): the grid's profiles (on the DaISy
# recordings the two golden sections of a dozen free runs each were its time, and where they
# pay, the outside reading and pH, they pay by far more than the margin), and one rule with
# them must already beat the kept rule base. A static nonlinearity after Δ^α is global, not
# local to a rule: on the outside reading one rule with them scored half the kept rule base's
# held-out score or less; on pH and the fractional NARX, where it scored above it, their rule
# bases lost, and pH's 13 s fit took 3–7 s more to find that out.
INPUT = Kind(
    "input_products", "input_products", lambda st: sum(st.nb) > 0,
    refined_screen=False, beat_rules=True,
)
# (model, data, resolved) of a structure, before its rule base
Prepared = tuple[Any, Any, Any]


def applies(s: Settings, data: Any = None, kind: Kind = OUTPUT) -> bool:
    """Whether the products are compared: their setting (``output_products`` or
    ``input_products``) is ``"auto"``, the rule count grown on the held-out free run (whose
    score decides), and no recording of ``data`` (a ``TrainingData``) long enough for windowed
    held-out runs."""
    return rules_compared(s, data) and getattr(s, kind.setting) == AUTO


def compare_products(
    s: Settings,
    result: Result,
    candidates: Callable[[Structure], list[Structure]],
    prepare: Callable[[Structure], Prepared],
    rule_base: Callable[[Structure], Result],
    *,
    around_zero: bool = False,
    kind: Kind = OUTPUT,
) -> Result:
    """The kept rule base (``result``) against the rule base of the best structure with output
    products (``kind=INPUT``: with input products, the same way).

    Args:
        s: the settings.
        result: ``(structure, fitted, report)`` of the kept rule base.
        candidates: the small structures to give the products (the pipeline's: every one of
            orders up to ``SMALL_ORDER``, the linear search's best first), called only where the
            screen at the kept orders passes.
        prepare: builds a structure's model and data (without rules).
        rule_base: grows and schedules a structure's rule base, as the kept one's was.
        around_zero: the fit works around the units' zero (``offset="none"``, or ``"auto"``
            kept it): nothing is compared.
        kind: :data:`OUTPUT` or :data:`INPUT`.

    Returns:
        The kept ``(structure, fitted, report)``; where the products were compared, ``report``
        has ``output_products`` (or ``input_products``): ``{"at_kept_orders": {"with",
        "without"} (and, for the input products, "rule_base", the kept one's score),
        "profiled": [...], "without_products": the best one's orders without them, "tried":
        [kept, with products], "kept": bool}`` (scores ``None`` where a run diverged).
    """
    structure, fitted, report = result
    if (
        getattr(structure, kind.field)
        or not kind.has_lags(structure)
        or not applies(s, fitted[1], kind)
    ):
        return result
    if around_zero:
        # Around the units' zero (offset="auto" kept it) a product of two levels is mostly the
        # square of the output's level, a pseudo-constant the held-out tail cannot judge (the
        # heating system at u + 1000 V, y + 273.15: kept on its tail, −116.5 % on the test part
        # against 60.3 % without): the products are compared around an operating point only.
        return result

    def profile(c: Structure, products: bool, refined: bool = True) -> _Profile | None:
        try:
            out = _Profile(dataclasses.replace(c, **{kind.field: products}), prepare, s)
        except ValueError:  # too few rows for these orders with the products
            return None
        if refined:
            out.refine()
        return out

    kept_score = rule_score(fitted[0], fitted[3])
    tried = [entry(structure, fitted, kept_score)]
    # First at the kept orders (for the output products, with two output lags at least), with
    # and without them: where they do not pay there, the other structures are not profiled (on
    # the DaISy recordings they paid nowhere, and this costs a quarter of profiling every small
    # structure).
    screened = kind.screened_at(structure)
    at_kept = (profile(screened, True, kind.refined_screen),
               profile(screened, False, kind.refined_screen))
    if at_kept[0] is None or at_kept[1] is None:
        return result
    screen = {"with": _plain(at_kept[0].best[0]), "without": _plain(at_kept[1].best[0])}
    if screened is not structure:  # not at the kept orders themselves
        screen["orders"] = _key(screened)
    profiles, linear = [at_kept[0]], at_kept[1]
    pays = _pays(at_kept[0], at_kept[1])
    if kind.beat_rules:
        screen["rule_base"] = _plain(kept_score)
        pays = pays and at_kept[0].best[0] < kept_score
    if pays and not kind.refined_screen:  # from here on as with a refined screen
        for p in at_kept:
            p.refine()
    if pays:
        try:
            small = candidates(structure)
        except ValueError:  # every small structure diverges on the held-out tail
            small = []
        keys = {(screened.na, screened.nb, screened.nk)}
        others = []
        for c in small:
            if kind.has_lags(c) and (c.na, c.nb, c.nk) not in keys:
                keys.add((c.na, c.nb, c.nk))
                other = profile(c, True, refined=False)
                others += [] if other is None else [other]
        # α refined between its grid neighbours for the REFINED best, as the structure search
        for other in sorted(others, key=lambda p: p.best[0])[:REFINED]:
            other.refine()
        profiles += others
    listed = [{**_key(p.structure), "alpha0": p.best[1], "score": _plain(p.best[0])}
              for p in profiles]
    best = min(profiles, key=lambda p: (p.best[0], p.structure.na + sum(p.structure.nb)))
    if best is not profiles[0]:
        # The products must pay at their own orders: the best of several structures, each with
        # its own α, can win on the held-out tail by its orders alone (a tanh Hammerstein: the
        # products at na = nb = 3 beat the kept na = 4, nb = 8 by what three lags without them
        # also gained).
        linear = profile(best.structure, False) or best
    rival = None
    if pays and _pays(best, linear):  # never where the screen refused them
        try:
            rival = rule_base(dataclasses.replace(best.structure, alpha0=best.best[1]))
        except ValueError:  # too few rows for its rule base
            rival = None
    kept = result
    if rival is not None:
        score = rule_score(rival[1][0], rival[1][3])
        tried.append(entry(rival[0], rival[1], score))
        if math.isfinite(score) and score < (1.0 - PRODUCTS_MARGIN) * kept_score:
            kept = rival
    compared = {
        "at_kept_orders": screen,
        "profiled": listed,
        "without_products": {**_key(linear.structure), "alpha0": linear.best[1],
                             "score": _plain(linear.best[0])},
        "tried": tried,
        "kept": getattr(kept[0], kind.field),
    }
    # A rival at other orders comes from a structure with no search report of its own: the
    # fit's report keeps what the search compared (bases, offset, options), the rival's own
    # comparisons over it.
    return kept[0], kept[1], {**(report or {}), **(kept[2] or {}), kind.setting: compared}


def start_alpha(
    structure: Structure, prepare: Callable[[Structure], Prepared], s: Settings
) -> Structure:
    """``structure`` with its α start profiled for its one-rule model with the products it has,
    where their setting asks for them (``True``).

    Such a structure comes from the linear search, whose α has no product columns and can lie
    where the products' model has no basin: on the noise-free outside reading of the academic
    example it was 1.5e-6, where the order's sigmoid is flat, and LM stayed there. So α starts
    where the one-rule model with them scores best, as the rival of ``"auto"`` does (which
    comes with that start, so is left alone). The pipeline calls it for every structure it
    grows a rule base for: the kept one, the bases', the other constant's and the smaller
    orders'. A fixed ``alpha0``, a fixed α, or a profile that diverges everywhere leaves the
    structure as it is."""
    asked = (structure.products and s.output_products is True) or (
        structure.input_products and s.input_products is True
    )
    if not asked or s.alpha0 != AUTO or not s.learn_alpha:
        return structure
    try:
        profile = _Profile(structure, prepare, s)
    except ValueError:  # too few rows for these orders with the products: the fit says so
        return structure
    profile.refine()
    if not math.isfinite(profile.best[0]):
        return structure
    return dataclasses.replace(structure, alpha0=profile.best[1])


def _pays(with_products: _Profile, without: _Profile) -> bool:
    """Whether the products lower the one-rule held-out score by ``PRODUCTS_MARGIN``."""
    score = with_products.best[0]
    return math.isfinite(score) and score < (1.0 - PRODUCTS_MARGIN) * without.best[0]


def _key(c: Structure) -> dict:
    return {"na": c.na, "nb": list(c.nb), "nk": list(c.nk)}


# How many of the structures with products get α refined beyond the grid.
REFINED = 2


class _Profile:
    """The one-rule model of ``structure`` against α: θ by least squares on the fitted rows,
    scored as the rule search scores a rule base, first at each α of the structure search's
    grid inside the bounds (the given α alone where it is fixed); ``best`` is
    ``(score, α)``, the lowest score, the smaller α on a tie."""

    def __init__(
        self, structure: Structure, prepare: Callable[[Structure], Prepared], s: Settings
    ) -> None:
        self.structure, self.s = structure, s
        self.model, self.data, _ = prepare(structure)
        # One rule's membership is 1 wherever its centre is, so the antecedent's statistics need
        # no refit per α; the output range (the divergence bound) and the features' range do not
        # depend on α.
        self.model.fit_standardization(self.data.u, self.data.y, rows=self.data.real)
        like = self.data.y
        self.rule = (like.new_zeros(1, self.model.n_antecedents), like.new_ones(1))
        lo, hi = s.alpha_bounds
        self.grid: Sequence[float] = [a for a in alpha_grid(s.alpha_bounds) if lo < a < hi]
        if s.alpha0 != AUTO or not s.learn_alpha:
            self.grid = [structure.alpha0]
        self.best = (math.inf, structure.alpha0)
        # the grid's runs in one batch where they can be, else α by α
        scores = held_out_scores(self.model, self.data, s, self.grid)
        self.batched = scores is not None  # a property of the model and data, not of α
        if scores is None:
            for a in self.grid:
                self(a)
        else:
            for a, score in zip(self.grid, scores):
                self._keep(a, score)

    @torch.no_grad()
    def __call__(self, alpha: float) -> float:
        # The golden section asks for one α at a time: the grid's batched one-rule runs at that
        # α alone give the same score as the general scorer without its per-run overhead (the
        # validated simulate, a scratch solver; 3 % of the median fit, BENCHMARKS.md).
        if self.batched:
            (score,) = held_out_scores(self.model, self.data, self.s, [alpha])
        else:
            self.model.alpha = alpha
            score = _held_out_score(self.model, self.data, self.s, own=True)(*self.rule)
        self._keep(alpha, score)
        return score

    def _keep(self, alpha: float, score: float) -> None:
        if score < self.best[0]:
            self.best = (score, float(alpha))

    def refine(self) -> None:
        """Golden-section search of α around the best grid point (:func:`alpha_bracket`)."""
        if len(self.grid) < 2 or not math.isfinite(self.best[0]):
            return
        golden_section(self, *alpha_bracket(self.grid, self.best[1], self.s.alpha_bounds))
