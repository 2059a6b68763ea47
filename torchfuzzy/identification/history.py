"""The record of one identification (what each stage did, and why it stopped)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

__all__ = ["FitHistory"]


@dataclass
class FitHistory:
    """What happened during :func:`~torchfuzzy.identification.identify`.

    Attributes:
        records: one dict per iteration: ``stage``, ``iteration``, ``cost`` (J on the training
            data for that stage), ``holdout`` (J on the held-out rows), ``alpha``, and ``lam``
            (LM damping) where it applies.
        rule_search: one dict per rule count SKFCM tried (``n_clusters``, ``score``, …).
        n_rules: the rule count used.
        stop_reasons: why each stage stopped (the constants of
            :mod:`torchfuzzy.identification.objective`).
        collapse: SKFCM's collapse report, or ``None``.
        fit_seconds: wall time of the whole fit (all stages, across resumptions).
        structure: how the ``"auto"`` orders, delays and α0 were chosen (the best candidate,
            how many were tried, the held-out free-run profile over α), or ``None``.
        guard: with ``guard=True``, the held-out free-run MSE after each stage, the one-rule
            reference's, the stages whose result was reverted, and which model was kept.
        antecedents: with ``antecedent="auto"``, each candidate's φ ``columns``, their
            ``names``, its ``n_rules`` and held-out ``score`` (empty where one rule was all
            the data allowed, or the antecedent was given).
        alpha_uncertainty: α's standard error and 95 % interval on the training data
            (:class:`~torchfuzzy.identification.uncertainty.AlphaUncertainty` as a dict:
            ``alpha``, ``se``, ``ci95``, ``n_rows``, ``n_parameters``, ``rms``, ``reason``).
    """

    records: list[dict] = field(default_factory=list)
    rule_search: list[dict] = field(default_factory=list)
    n_rules: int = 0
    stop_reasons: dict[str, str] = field(default_factory=dict)
    collapse: dict | None = None
    fit_seconds: float = 0.0
    structure: dict | None = None
    guard: dict | None = None
    antecedents: list[dict] = field(default_factory=list)
    alpha_uncertainty: dict | None = None

    def alpha_trace(self) -> list[float]:
        """α after each iteration, all stages in order."""
        return [r["alpha"] for r in self.records]

    def to_dict(self) -> dict:
        return asdict(self)
