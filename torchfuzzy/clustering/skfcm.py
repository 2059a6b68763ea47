"""SKFCM: candidates → K-means → FCM, growing the rule count by one (paper section 3.1, Table 1
steps 2–3; SPEC §3).

How the growth of c stops is a :class:`StopRule`, looked up by ``criterion`` in the registry
:data:`STOP_RULES` (torchdiffeq's ``SOLVERS`` pattern); a collapse of FCM's centres and the cap
end it whatever the rule. ``stop_reason_`` is one of :data:`STOP_REASONS`.

Shape:
    - ``Z``: ``(N, d)`` standardised antecedent samples.
    - after ``fit``: ``cluster_centers_`` and ``kmeans_centers_`` ``(c, d)``, ``membership_``
      ``(N, c)``, ``widths_`` ``(c,)``; a ``score`` callable receives ``(c, d)`` centres and
      ``(c,)`` widths.
"""

from __future__ import annotations

import math
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import torch
from torch import Tensor

from .._checks import check_int, check_option, check_real
from ..distributed import all_int, all_sum
from ._checks import _check_fit_samples, _check_m
from ._kernels import _collapse, _data_scale, _min_pair_distance
from .candidates import satisfactory_candidates
from .fcm import fcm, fuzzy_widths
from .kmeans import KMeansResult, kmeans

__all__ = [
    "AUTO",
    "CANDIDATES",
    "COLLAPSE",
    "CRITERIA",
    "MAX_CLUSTERS",
    "NO_IMPROVEMENT",
    "N_SAMPLES",
    "SKFCM",
    "STOP_REASONS",
    "STOP_RULES",
    "THRESHOLD",
    "CandidatesRule",
    "Decision",
    "GrowthStep",
    "ObjectiveRule",
    "ScoreRule",
    "StopRule",
]

ScoreFn = Callable[[Tensor, Tensor], float]

# Why the growth stopped (``SKFCM.stop_reason_``). A stop rule gives the first three; the
# loop itself stops on a collapse or at the cap, whatever the rule.
NO_IMPROVEMENT = "no_improvement"  # the score did not improve ``patience`` times in a row
THRESHOLD = "threshold"  # H/N reached objective_threshold
CANDIDATES = "candidates"  # no growth: the candidates' count is kept
COLLAPSE = "collapse"  # FCM put two centres on top of each other
MAX_CLUSTERS = "max_clusters"  # c reached max_clusters
N_SAMPLES = "n_samples"  # c reached N (max_clusters >= N)

#: Every value ``SKFCM.stop_reason_`` can take.
STOP_REASONS: tuple[str, ...] = (
    NO_IMPROVEMENT,
    THRESHOLD,
    CANDIDATES,
    COLLAPSE,
    MAX_CLUSTERS,
    N_SAMPLES,
)


class GrowthStep(NamedTuple):
    """What a stop rule sees after the fit at one c.

    Attributes:
        n_clusters: the c just fitted.
        centers: ``(c, d)`` FCM centres.
        widths: ``(c,)`` widths (:func:`fuzzy_widths`).
        objective_per_sample: ``H / N``, the final FCM objective (eq 16) per sample.
        max_clusters: the cap in force, ``min(max_clusters, N)``; at ``n_clusters ==
            max_clusters`` the growth ends after this step whatever the rule says.
    """

    n_clusters: int
    centers: Tensor
    widths: Tensor
    objective_per_sample: float
    max_clusters: int


class Decision(NamedTuple):
    """A stop rule's verdict on one c.

    Attributes:
        keep: this fit is the best so far; SKFCM ends with the last fit kept (the first fit
            until a rule keeps one).
        stop: a stop reason to end the growth here, or ``None`` to grow on (up to the cap).
        score: what ``history_`` records as this c's ``score`` (``None`` for rules without one).
        warning: a message SKFCM warns with. Rules do not warn themselves, so that the warning
            points at the caller of ``fit``.
    """

    keep: bool
    stop: str | None = None
    score: float | None = None
    warning: str | None = None


class StopRule(ABC):
    """How SKFCM chooses the number of rules: after each c, keep the fit? grow on?

    A rule is built once per ``fit`` by :meth:`from_settings`, which checks the settings it
    needs, and then asked :meth:`decide` once per c, in increasing order; it may keep state
    between calls (the best score so far). A collapse and the cap end the growth in the loop,
    before or after the rule is asked, so no rule has to handle them. Register a new rule in
    :data:`STOP_RULES` to make it a ``criterion``.
    """

    #: One line for :data:`CRITERIA`.
    description: ClassVar[str]

    @classmethod
    @abstractmethod
    def from_settings(cls, est: SKFCM, score: ScoreFn | None) -> StopRule:
        """The rule for one fit of ``est``, given ``fit``'s ``score`` argument.

        Raises:
            TypeError, ValueError: a setting the rule needs is missing or bad.
        """

    @abstractmethod
    def decide(self, step: GrowthStep) -> Decision:
        """Whether to keep the fit at ``step.n_clusters`` and whether to stop growing."""


class ScoreRule(StopRule):
    """Grow while ``score(centers, widths)`` (lower is better, e.g. the held-out one-step error
    of a model built with them) improves on the best so far by more than ``rel_tol``
    (relative); stop after ``patience`` non-improving c in a row and keep the best c. A
    non-finite score counts as no improvement, with a warning."""

    description = "grow c while a user score(centers, widths) (lower is better) improves"

    def __init__(self, score: ScoreFn, rel_tol: float, patience: int) -> None:
        self.score = score
        self.rel_tol = rel_tol
        self.patience = patience
        self.best = math.inf
        self.bad = 0
        self.first = True

    @classmethod
    def from_settings(cls, est: SKFCM, score: ScoreFn | None) -> ScoreRule:
        if score is None or not callable(score):
            raise ValueError(
                "criterion='score' needs fit(Z, score=...) with a callable "
                "score(centers, widths) -> float (lower is better); got "
                f"{type(score).__name__}. Pass one, or use criterion='objective' with "
                "objective_threshold."
            )
        return cls(score, float(est.rel_tol), int(est.patience))

    def decide(self, step: GrowthStep) -> Decision:
        s = float(self.score(step.centers, step.widths))
        warning = None
        if not math.isfinite(s):
            warning = f"score is {s} at c={step.n_clusters}; counted as no improvement."
            s = math.inf
        if self.first or s < self.best - self.rel_tol * abs(self.best):
            self.first, self.best, self.bad = False, s, 0
            return Decision(keep=True, score=s, warning=warning)
        self.bad += 1
        stop = NO_IMPROVEMENT if self.bad >= self.patience else None
        return Decision(keep=False, stop=stop, score=s, warning=warning)


class ObjectiveRule(StopRule):
    """Grow until ``H / N <= objective_threshold`` (H of eq 16 per sample, so the threshold does
    not depend on N) and keep that c; warn if the cap comes first."""

    description = "grow c until the FCM objective per sample H/N falls to objective_threshold"

    def __init__(self, threshold: float) -> None:
        self.threshold = threshold

    @classmethod
    def from_settings(cls, est: SKFCM, score: ScoreFn | None) -> ObjectiveRule:
        if est.objective_threshold is None:
            raise ValueError(
                "criterion='objective' needs objective_threshold (a threshold on H/N, the "
                "FCM objective per sample); got None."
            )
        return cls(check_real(est.objective_threshold, "objective_threshold", low=0.0))

    def decide(self, step: GrowthStep) -> Decision:
        h = step.objective_per_sample
        if h <= self.threshold:
            return Decision(keep=True, stop=THRESHOLD)
        warning = None
        if step.n_clusters >= step.max_clusters:
            warning = (
                f"H/N={h:.4g} still above objective_threshold={self.threshold} at "
                f"max_clusters={step.max_clusters}."
            )
        return Decision(keep=True, warning=warning)


class CandidatesRule(StopRule):
    """No growth: keep the count ``c0`` of the satisfactory-FCM candidates, refined by K-means
    and FCM. The candidate search (``delta``, ``alpha_w``) is the satisfactory FCM's own choice
    of the number of clusters; without a score or an objective threshold there is no accuracy
    index to grow on (SPEC §3 step 4)."""

    description = "no growth: keep the number of satisfactory-FCM candidates c0"

    @classmethod
    def from_settings(cls, est: SKFCM, score: ScoreFn | None) -> CandidatesRule:
        return cls()

    def decide(self, step: GrowthStep) -> Decision:
        return Decision(keep=True, stop=CANDIDATES)


#: The ways to choose the number of rules in :class:`SKFCM` (SPEC §3 step 4): ``criterion`` name
#: → :class:`StopRule` class.
STOP_RULES: dict[str, type[StopRule]] = {
    "score": ScoreRule,
    "objective": ObjectiveRule,
    "candidates": CandidatesRule,
}

#: The default ``criterion``: not a rule, but a choice among them from what ``fit`` is given.
AUTO = "auto"

#: ``criterion`` name → what it does.
CRITERIA: dict[str, str] = {
    **{name: rule.description for name, rule in STOP_RULES.items()},
    AUTO: "'score' if fit gets a score, else 'objective' if objective_threshold is set, "
    "else 'candidates'",
}


def _resolve_criterion(criterion: str, score: ScoreFn | None, threshold: float | None) -> str:
    """The rule name ``criterion`` stands for (``AUTO`` picks one; any other name is itself)."""
    if criterion != AUTO:
        return criterion
    if score is not None:
        return "score"
    if threshold is not None:
        return "objective"
    return "candidates"


@dataclass
class _Fit:
    n_clusters: int
    kmeans_centers: Tensor | None
    centers: Tensor
    membership: Tensor
    objective: Tensor
    n_iter: int
    widths: Tensor


def _split_init(Z: Tensor, km: KMeansResult) -> Tensor:
    """c+1 initial centres for K-means: split the cluster of largest squared error in two.

    The two halves start at ``c_j ± sqrt(2/π)·σ·v`` along the cluster's principal direction v
    (σ² its variance there; ± sqrt(2/π)σ are the means of the two halves of a Gaussian). This is
    deterministic and, unlike the farthest point, does not push new centres to the data edge.
    """
    C, labels = km.centers, km.labels
    c = C.shape[0]
    diff = Z - C[labels]
    sse = torch.zeros(c, dtype=Z.dtype, device=Z.device).index_add_(0, labels, (diff * diff).sum(1))
    j = int(all_sum(sse).argmax())  # sums over every process's samples in a sharded fit
    members = diff[labels == j]
    n_members = all_int(members.shape[0], like=Z)
    if n_members < 2:
        v = torch.zeros(Z.shape[1], dtype=Z.dtype, device=Z.device)
        v[0] = 1.0
        step = torch.zeros((), dtype=Z.dtype, device=Z.device)
    else:
        cov = all_sum(members.T @ members) / n_members
        evals, evecs = torch.linalg.eigh(cov)
        v = evecs[:, -1]
        v = v * torch.sign(v[v.abs().argmax()])  # fix eigh's arbitrary sign
        step = math.sqrt(2.0 / math.pi) * evals[-1].clamp(min=0).sqrt()
    new = torch.cat([C, (C[j] - step * v).unsqueeze(0)], 0)
    new[j] = C[j] + step * v
    return new


class SKFCM:
    """SKFCM hybrid clustering: candidates → K-means → FCM, growing c by one (SPEC §3, Table 1).

    1. :func:`satisfactory_candidates` gives ``c0`` deterministic candidate centres.
    2. :func:`kmeans` refines them (removes the farthest-point "marginalisation", paper Fig. 1).
    3. :func:`fcm` starts from the K-means centres (U computed, not drawn).
    4. The rule count grows by one: K-means on ``c + 1`` clusters, initialised by splitting the
       cluster of largest squared error along its principal direction (deterministic, not the
       farthest point), then FCM again. Growth stops

       - when the stop rule named by ``criterion`` (see :data:`STOP_RULES`) says so:
         ``"score"`` (:class:`ScoreRule`) when ``score(centers, widths)`` (lower is better, e.g.
         the held-out one-step error of a model built with them) fails to improve on the best so
         far by more than ``rel_tol`` (relative) ``patience`` times in a row; the best c is
         kept; ``"objective"`` (:class:`ObjectiveRule`) at the first c with
         ``H / N <= objective_threshold`` (H of eq 16 per sample, so the threshold does not
         depend on N); that c is kept; ``"candidates"`` (:class:`CandidatesRule`) at once:
         no growth, ``c0`` is kept. The default, ``"auto"``, is ``"score"`` when ``fit`` gets
         a ``score``, else ``"objective"`` when ``objective_threshold`` is set, else
         ``"candidates"``, so ``SKFCM().fit(Z)`` works with every default;
       - at ``max_clusters`` (with a warning if the objective threshold was not met);
       - when FCM collapses centres onto each other (a pair closer than ``collapse_tol`` × the
         RMS radius of Z — FCM with m = 2 in dimension >= 5 does this). The collapsed fit is not
         kept (unless it is the first one), nothing is merged, and ``collapse_`` reports it.

    Args:
        delta: candidate-search threshold (absolute, units of ``Z``), > 0.
        alpha_w: weight decay of new candidates, in (0, 1).
        criterion: ``"auto"`` (default) or a name in :data:`STOP_RULES`: ``"score"``,
            ``"objective"`` or ``"candidates"`` (see :data:`CRITERIA`).
        objective_threshold: threshold on ``H / N`` for ``criterion="objective"`` (and for
            ``"auto"`` without a score).
        m: FCM weighting exponent, > 1.
        rel_tol: relative improvement of the score below which growth stops, >= 0.
        patience: consecutive non-improving c before stopping, >= 1.
        max_clusters: cap on c, >= 2.
        collapse_tol: collapse distance relative to the RMS radius of Z, >= 0.
        fcm_tol, fcm_max_iter: FCM stopping rule (see :func:`fcm`).
        kmeans_tol, kmeans_max_iter: K-means stopping rule (see :func:`kmeans`).

    Attributes (after ``fit``):
        cluster_centers_ ``(c, d)``: FCM centres of the chosen c.
        membership_ ``(N, c)``, n_clusters_, objective_ (FCM history of H at the chosen c),
        n_iter_ (FCM iterations at the chosen c), widths_ ``(c,)`` (:func:`fuzzy_widths`),
        kmeans_centers_ ``(c, d)``: the K-means centres FCM started from,
        candidates_: :class:`CandidateResult`,
        history_: one dict per c tried, with ``n_clusters``, ``objective`` (final H),
        ``objective_per_sample``, ``score`` (or None), ``fcm_n_iter``, ``kmeans_n_iter``,
        ``min_center_distance``, ``collapsed``,
        collapse_: ``None`` or a dict ``{n_clusters, pairs, min_distance, threshold}`` for the
        collapse that ended the growth,
        stop_reason_: one of :data:`STOP_REASONS`: ``"no_improvement"``, ``"threshold"``,
        ``"candidates"``, ``"max_clusters"``, ``"collapse"`` or ``"n_samples"``.
    """

    def __init__(
        self,
        delta: float = 1.0,
        alpha_w: float = 0.5,
        *,
        criterion: str = AUTO,
        objective_threshold: float | None = None,
        m: float = 2.0,
        rel_tol: float = 1e-3,
        patience: int = 1,
        max_clusters: int = 30,
        collapse_tol: float = 1e-2,
        fcm_tol: float = 1e-6,
        fcm_max_iter: int = 300,
        kmeans_tol: float = 1e-4,
        kmeans_max_iter: int = 300,
    ) -> None:
        self.delta = delta
        self.alpha_w = alpha_w
        self.criterion = criterion
        self.objective_threshold = objective_threshold
        self.m = m
        self.rel_tol = rel_tol
        self.patience = patience
        self.max_clusters = max_clusters
        self.collapse_tol = collapse_tol
        self.fcm_tol = fcm_tol
        self.fcm_max_iter = fcm_max_iter
        self.kmeans_tol = kmeans_tol
        self.kmeans_max_iter = kmeans_max_iter

    def _validate(self, score: ScoreFn | None) -> StopRule:
        criterion = check_option(self.criterion, (*STOP_RULES, AUTO), "criterion")
        _check_m(self.m)
        check_real(self.rel_tol, "rel_tol", low=0.0)
        check_int(self.patience, "patience", 1)
        check_int(self.max_clusters, "max_clusters", 2)
        check_real(self.collapse_tol, "collapse_tol", low=0.0)
        criterion = _resolve_criterion(criterion, score, self.objective_threshold)
        return STOP_RULES[criterion].from_settings(self, score)

    def _one(self, Z: Tensor, init: Tensor) -> tuple[_Fit, KMeansResult]:
        km = kmeans(Z, init, max_iter=self.kmeans_max_iter, tol=self.kmeans_tol)
        res = fcm(Z, km.centers, m=float(self.m), tol=self.fcm_tol, max_iter=self.fcm_max_iter)
        widths = fuzzy_widths(Z, res.centers, res.membership, float(self.m))
        fit = _Fit(
            n_clusters=km.centers.shape[0],
            kmeans_centers=km.centers,
            centers=res.centers,
            membership=res.membership,
            objective=res.objective,
            n_iter=res.n_iter,
            widths=widths,
        )
        return fit, km

    def fit(self, Z: Tensor, score: ScoreFn | None = None) -> SKFCM:
        """Choose the centres, the number of rules and the initial widths.

        Args:
            Z: standardised antecedent samples ``(N, d)``.
            score: ``score(centers (c, d), widths (c,)) -> float``, lower is better; required
                for ``criterion="score"`` (which ``"auto"`` picks when it is given), ignored by
                the other rules. A non-finite score counts as no improvement (with a warning).

        Returns:
            self.

        Raises:
            TypeError, ValueError: bad input or settings.
        """
        Z = _check_fit_samples(Z)
        rule = self._validate(score)
        N = all_int(Z.shape[0], like=Z)  # every process's samples in a sharded fit
        max_clusters = min(int(self.max_clusters), N)
        threshold_collapse = float(self.collapse_tol) * _data_scale(Z)

        cand = satisfactory_candidates(
            Z, delta=self.delta, alpha_w=self.alpha_w, max_centers=max_clusters
        )
        history: list[dict[str, Any]] = []
        best: _Fit | None = None
        collapse = None
        init = cand.centers
        while True:
            fit, km = self._one(Z, init)
            c = fit.n_clusters
            H = float(fit.objective[-1])
            found = _collapse(fit.centers, threshold_collapse)
            rec: dict[str, Any] = {
                "n_clusters": c,
                "objective": H,
                "objective_per_sample": H / N,
                "score": None,
                "fcm_n_iter": fit.n_iter,
                "kmeans_n_iter": km.n_iter,
                "min_center_distance": _min_pair_distance(fit.centers),
                "collapsed": found is not None,
            }
            history.append(rec)
            if found is not None:
                collapse, stop = found, COLLAPSE
                if best is None:
                    best = fit
                    warnings.warn(
                        f"SKFCM: FCM collapsed centres {found['pairs']} at the first c={c} "
                        f"(min distance {found['min_distance']:.3g} < {threshold_collapse:.3g}); "
                        "the fit is kept, see collapse_. Try a larger delta or a smaller m.",
                        stacklevel=2,
                    )
                break
            verdict = rule.decide(GrowthStep(c, fit.centers, fit.widths, H / N, max_clusters))
            rec["score"] = verdict.score
            if verdict.warning is not None:
                warnings.warn(f"SKFCM: {verdict.warning}", stacklevel=2)
            if verdict.keep or best is None:
                best = fit
            if verdict.stop is not None:
                stop = verdict.stop
                break
            if c >= max_clusters:
                stop = MAX_CLUSTERS if c < N else N_SAMPLES
                break
            init = _split_init(Z, km)

        self.candidates_ = cand
        self.kmeans_centers_ = best.kmeans_centers
        self.cluster_centers_ = best.centers
        self.membership_ = best.membership
        self.n_clusters_ = best.n_clusters
        self.objective_ = best.objective
        self.n_iter_ = best.n_iter
        self.widths_ = best.widths
        self.history_ = history
        self.collapse_ = collapse
        self.stop_reason_ = stop
        return self
