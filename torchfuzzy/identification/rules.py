"""The rule base before the nonlinear stages: centres, widths, the rule count, and θ.

With ``rules="auto"`` SKFCM grows the rule count on the fitted rows and scores each count by a
scorer from ``SCORERS`` on the held-out rows (``rule_score``): ``"free_run"`` (the default) also
weighs SKFCM's rule base against the one-rule model and keeps it only if it lowers the held-out
free-run error by ``GROWTH_MARGIN``, so the count can end at 1 — the mean of the errors on the
held-out tail and one tail earlier (θ solved on the rows before each), where the data allow:
a rule base fitted to one short tail can fail beyond it; ``"one_step"`` is the paper's
criterion. A fixed count goes straight through satisfactory-FCM candidates → K-means → FCM; one
rule is the fractional ARX (one centre at the mean, unit width, so every membership is 1).
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from .._recursion import default_block, recursion
from ..clustering import SKFCM, fcm, fuzzy_widths, kmeans, satisfactory_candidates
from ..consequent import _solve_consequents, _solve_one_rule
from ..distributed import all_int, mean_square, row_mean, world_size
from ..model import FractionalTSModel, SimulationDivergedError
from ..simulate import (
    DIVERGENCE_FACTOR,
    _divergence_bound,
    _gl_weights,
    _out_of_bound,
    _step_terms,
)
from .guard import local_models_stable
from .history import FitHistory
from .run import TrainingData
from .settings import AUTO, Resolved, Settings
from .simulation import WindowedResidual, long_held_out

__all__ = ["SCORERS", "antecedent_candidates", "choose_antecedent", "choose_rules", "initialise"]

# A scorer gets (model, data, ridge) and returns score(centers, widths) -> float, lower is better:
# the held-out cost of that rule base with θ solved by least squares on the fitted rows.
ScoreFn = Callable[[Tensor, Tensor], float]
Scorer = Callable[[FractionalTSModel, TrainingData, float], ScoreFn]


def _scratch_solver(
    model: FractionalTSModel, data: TrainingData, ridge: float, own: bool = False
) -> tuple[FractionalTSModel, Tensor, Callable[[Tensor, Tensor], Tensor]]:
    """A copy of the model (``own``: the model itself, which the caller gives up), φ of every
    row, and a function that installs a rule base in it, solves θ on the fitted rows and
    returns the memberships of every row."""
    scratch = model if own else copy.deepcopy(model)
    fit = data.fit
    with torch.no_grad():
        phi = scratch._regressors(data.u, data.y)
        Z_all = scratch._standardise(phi)
    target = data.y[:, model.max_lag :]

    def install(centers: Tensor, widths: Tensor) -> Tensor:
        scratch.set_rules(centers, widths)
        mu = scratch.scheduler(Z_all)
        if centers.shape[0] == 1:  # every membership is 1: the lean solve
            theta = _solve_one_rule(
                phi[fit], target[..., 0][fit], ridge=ridge, bias=scratch.bias
            )[None]
        else:
            theta = _solve_consequents(
                phi[fit], mu[fit], target[..., 0][fit], ridge=ridge, bias=scratch.bias
            )
        scratch.consequent.load_solution(theta)
        return mu

    return scratch, phi, install


def one_step_scorer(model: FractionalTSModel, data: TrainingData, ridge: float) -> ScoreFn:
    """Held-out one-step MSE (the paper's criterion)."""
    scratch, phi, install = _scratch_solver(model, data, ridge)
    held = data.held
    target = data.y[:, model.max_lag :]

    @torch.no_grad()
    def score(centers: Tensor, widths: Tensor) -> float:
        mu = install(centers, widths)
        y_hat = scratch.consequent(phi[held], mu[held])
        return float(mean_square(target[held] - y_hat))

    return score


def free_run_scorer(
    model: FractionalTSModel,
    data: TrainingData,
    ridge: float,
    stable_rules: bool = True,
    own: bool = False,
) -> ScoreFn:
    """Held-out free-run MSE: the tail simulated after its measured past (on long data, the
    windows of :func:`~.simulation.long_held_out` over it, each after its measured past, as
    the simulation stage scores them); a run that diverges, or a rule base with an unstable
    local model, scores ``inf`` (what a plant model must do, SPEC §5.3). With ``own`` the
    rule bases are installed in ``model`` itself (no copy)."""
    scratch, _, install = _scratch_solver(model, data, ridge, own)
    residual = WindowedResidual(scratch)
    held = long_held_out(data)

    def simulate(u: Tensor, y_w: Tensor, u_w: Tensor) -> Tensor:
        return scratch.simulate(u, y_init=y_w, u_init=u_w)

    @torch.no_grad()
    def score(centers: Tensor, widths: Tensor) -> float:
        install(centers, widths)
        if stable_rules and scratch.n_rules > 1 and not local_models_stable(scratch):
            return math.inf
        if held is not None:
            return float(mean_square(residual(data.u, data.y, *held)))
        try:
            return float(data.held_out_free_run(simulate))
        except SimulationDivergedError:
            return math.inf

    return score


SCORERS: dict[str, Scorer] = {"one_step": one_step_scorer, "free_run": free_run_scorer}


def _both_tails(tail: ScoreFn, earlier: ScoreFn) -> ScoreFn:
    """The mean of a rule base's held-out free-run MSE on the tail and one tail earlier (each
    with θ solved on the rows before it): a rule base must hold on both."""

    def score(centers: Tensor, widths: Tensor) -> float:
        return 0.5 * (tail(centers, widths) + earlier(centers, widths))

    return score


# A larger rule base must lower the held-out cost of the best smaller one by this fraction, and
# growth stops after this many rule counts in a row that do not.
GROWTH_MARGIN = 0.02
GROWTH_PATIENCE = 2


def choose_rules(
    model: FractionalTSModel,
    data: TrainingData,
    s: Settings,
    resolved: Resolved,
    tick: Callable[[], None] | None = None,
    one_rule: float | None = None,
) -> tuple[Tensor, Tensor, list[dict], dict | None]:
    """Centres and widths on the fitted rows; an automatic count is scored on the held-out rows
    (``tick`` is called after each count grown from one: a progress bar; ``one_rule`` is the
    one-rule model's score when the caller has it: it does not depend on the antecedent).

    Returns:
        ``(centers, widths, rule_search, collapse)``: SKFCM's history and collapse report for an
        automatic count (empty and ``None`` otherwise).
    """
    with torch.no_grad():
        Z_all = model._standardise(model._regressors(data.u, data.y))
    Z_head = Z_all[data.fit]
    if _one_rule_only(s, resolved):
        # One rule: the fractional ARX (also all that the rows support for an automatic count).
        return row_mean(Z_head)[None], Z_head.new_ones(1), [], None
    if s.rules != "auto":
        return (*_fixed_count(Z_head, int(s.rules), s.alpha_w), [], None)

    if s.rule_score == "free_run":
        score = _held_out_score(model, data, s)
        return (*_grow_from_one(Z_head, score, s, resolved, tick, one_rule), None)
    score = SCORERS[s.rule_score](model, data, s.ridge)
    sk = SKFCM(delta=s.delta, alpha_w=s.alpha_w, max_clusters=resolved.max_rules)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", category=UserWarning)  # reported in the history instead
        sk.fit(Z_head, score=score)
    return sk.cluster_centers_, sk.widths_, sk.history_, sk.collapse_


def _fixed_count(Z: Tensor, n_rules: int, alpha_w: float) -> tuple[Tensor, Tensor]:
    """``n_rules`` centres by satisfactory-FCM candidates → K-means → FCM, and their widths."""
    with warnings.catch_warnings():
        # δ ≈ 0 asks for exactly `n_rules` candidates: stopping at the cap is the intent.
        warnings.simplefilter("ignore", category=UserWarning)
        cand = satisfactory_candidates(Z, delta=1e-12, alpha_w=alpha_w, max_centers=n_rules)
    km = kmeans(Z, cand.centers)
    res = fcm(Z, km.centers)
    return res.centers, fuzzy_widths(Z, res.centers, res.membership)


def _grow_from_one(
    Z: Tensor,
    score: ScoreFn,
    s: Settings,
    resolved: Resolved,
    tick: Callable[[], None] | None = None,
    one_rule: float | None = None,
) -> tuple[Tensor, Tensor, list[dict]]:
    """The rule count grown from one: c rules (candidates → K-means → FCM) replace the best so
    far only if they lower its held-out score by ``GROWTH_MARGIN``; growth ends after
    ``GROWTH_PATIENCE`` counts in a row without that, or at ``max_rules``. ``one_rule`` is the
    one rule's score, where it is known already."""
    best = (row_mean(Z)[None], Z.new_ones(1))
    best_score = score(*best) if one_rule is None else one_rule
    search = [{"n_clusters": 1, "score": _plain(best_score)}]
    misses = 0
    for c in range(2, min(resolved.grown_rules, all_int(Z.shape[0], like=Z)) + 1):
        centers, widths = _fixed_count(Z, c, s.alpha_w)
        value = score(centers, widths)
        search.append({"n_clusters": c, "score": _plain(value)})
        if tick is not None:
            tick()
        if value < best_score * (1.0 - GROWTH_MARGIN):
            best, best_score, misses = (centers, widths), value, 0
        else:
            misses += 1
            if misses >= GROWTH_PATIENCE:
                break
    return *best, search


def _plain(value: float) -> float | None:
    return value if math.isfinite(value) else None


def initialise(
    model: FractionalTSModel,
    data: TrainingData,
    s: Settings,
    resolved: Resolved,
    tick: Callable[[], None] | None = None,
) -> FitHistory:
    """Standardisation statistics, the antecedent (``"auto"``: :func:`choose_antecedent`), the
    rule base and θ by global least squares (eq 20)."""
    antecedents: list[dict] = []
    rules = None
    if s.antecedent == AUTO:
        columns, rules, antecedents = choose_antecedent(model, data, s, resolved, tick)
        model.set_antecedent(columns)
    model.fit_standardization(data.u, data.y, rows=data.real)
    if rules is None:
        rules = choose_rules(model, data, s, resolved, tick)
    centers, widths, search, collapse = rules
    model.set_rules(centers, widths)
    model.fit_consequents(data.u, data.y, ridge=s.ridge, rows=data.real)
    return FitHistory(rule_search=search, collapse=collapse, antecedents=antecedents)


def antecedent_candidates(model: FractionalTSModel) -> list[tuple[int, ...]]:
    """What ``antecedent="auto"`` compares, first the one kept on a near-tie: every φ column
    (the paper's), Δ^α y(k-1) (a NARX's nonlinearity in the output), the first lag of each
    input channel (an input's), and these together. With input features only the first two:
    the inputs' nonlinearity is then in φ already, before Δ^α, and rules scheduled by the inputs
    as well multiply parameters by the basis size (pH with cubic features: a 2-rule base of 74
    parameters on 746 rows won both held-out tails by 17 % and failed the test part)."""
    columns = model.channel_columns
    output = columns.pop("y")[:1]
    inputs = tuple(c[0] for c in columns.values() if c)
    out = [tuple(range(model.n_lagged))]
    both = (output,) if model.features is not None else (output, inputs, output + inputs)
    for candidate in both:
        if candidate and candidate not in out:
            out.append(candidate)
    return out


def choose_antecedent(
    model: FractionalTSModel,
    data: TrainingData,
    s: Settings,
    resolved: Resolved,
    tick: Callable[[], None] | None = None,
) -> tuple[tuple[int, ...], tuple | None, list[dict]]:
    """The scheduling variables: each of :func:`antecedent_candidates` gets its own rule base
    (as ``rules`` asks), scored by the held-out free-run MSE (the tail and one tail earlier,
    where the data allow); a candidate replaces the best so far only if it lowers that by
    ``GROWTH_MARGIN``. Where only one rule is possible every candidate is the same model, and
    all of φ is kept.

    Returns:
        ``(columns, rules, tried)``: the kept φ columns, their :func:`choose_rules` result
        (``None`` where nothing was compared) and, per candidate, its ``columns``, their
        ``names``, ``n_rules`` and ``score``.
    """
    candidates = antecedent_candidates(model)
    if len(candidates) == 1 or _one_rule_only(s, resolved):
        return candidates[0], None, []
    names = model.regressor_names
    grown = s.rules == AUTO and s.rule_score == "free_run"  # its search scores what we compare
    tried, rule_bases, one_rule = [], [], None
    for columns in candidates:
        model.set_antecedent(columns)
        model.fit_standardization(data.u, data.y, rows=data.real)
        rules = choose_rules(model, data, s, resolved, tick, one_rule if grown else None)
        n = int(rules[0].shape[0])
        if grown:
            one_rule = next(r["score"] for r in rules[2] if r["n_clusters"] == 1)
            one_rule = math.inf if one_rule is None else one_rule
            score = next(r["score"] for r in rules[2] if r["n_clusters"] == n)
        else:
            score = _plain(_held_out_score(model, data, s)(*rules[:2]))
        rule_bases.append(rules)
        tried.append({
            "columns": list(columns),
            "names": [names[i] for i in columns],
            "n_rules": n,
            "score": score,
        })
    keep = _kept(tried)
    return candidates[keep], rule_bases[keep], tried


def _one_rule_only(s: Settings, resolved: Resolved) -> bool:
    """One rule asked for, or all that the rows support for an automatic count."""
    return s.rules == 1 or (s.rules == AUTO and resolved.max_rules < 2)


def _held_out_score(
    model: FractionalTSModel, data: TrainingData, s: Settings, own: bool = False
) -> ScoreFn:
    """The free-run scorer on the tail and one tail earlier (where the data allow): what the
    rule growth and the antecedents are compared by. With ``own`` both install their rule
    bases in ``model`` itself, each before its run (a caller that scores one rule base at many
    α, on a model of its own, pays no copies)."""
    score = free_run_scorer(model, data, s.ridge, s.stable_rules, own=own)
    earlier = data.earlier()
    if earlier is None:
        return score
    return _both_tails(score, free_run_scorer(model, earlier, s.ridge, s.stable_rules, own=own))


def held_out_scores(
    model: FractionalTSModel, data: TrainingData, s: Settings, alphas: Sequence[float]
) -> list[float] | None:
    """:func:`_held_out_score` of the one-rule model at each α of ``alphas``, its free runs
    (the tail, and one tail earlier) all in one batch of the recursion: a run's cost is its
    per-step calls, which a batch of runs shares. The same scores as each α's own, to rounding;
    ``None`` where it does not apply (no output lag to recur on, not one experiment, not one
    process, or long data, whose held-out runs are windows). Leaves the model at the last α
    with the θ of its last split."""
    if not model.na or data.u.shape[0] != 1 or world_size() > 1 or long_held_out(data):
        return None
    splits = [data] if (earlier := data.earlier()) is None else [data, earlier]
    like = data.y
    model.set_rules(like.new_zeros(1, model.n_antecedents), like.new_ones(1))
    per_split = [_tail_runs(model, d, s.ridge, alphas) for d in splits]
    return [sum(scores) / len(scores) for scores in zip(*per_split)]


@torch.no_grad()
def _tail_runs(
    model: FractionalTSModel, data: TrainingData, ridge: float, alphas: Sequence[float]
) -> list[float]:
    """The one-rule model's held-out tail MSE at each α (``inf`` where the run diverges): θ by
    least squares on the fitted rows, then the tail run free after its measured past."""
    t0, T = data.starts[0], data.lengths[0]
    u, y = data.u[:, :T], data.y[:, :T]
    scheduler, consequent = model._require_rules()
    target = data.y[:, model.max_lag :, 0][data.fit]
    offsets, steps, weights = [], [], []
    for alpha in alphas:
        model.alpha = alpha
        phi = model._regressors(u, y)
        theta = _solve_one_rule(phi[data.fit], target, ridge=ridge, bias=model.bias)
        consequent.load_solution(theta[None])
        weights.append(_gl_weights(model, T, y.dtype))
        # the tail's input columns: the GL sums of the run start at the first sample, as φ's
        phi_u = phi[:, t0 - model.max_lag :, model.na : model.n_lagged]
        step, offset = _step_terms(model, scheduler, consequent, phi_u)
        steps.append(step.reshape(-1, step.shape[-1]))
        offsets.append(offset)
    n = len(alphas)
    runs = recursion(
        torch.cat(offsets),
        torch.stack(steps),
        y[:, :t0, 0].expand(n, t0),
        torch.stack(weights),
        1,
        default_block(T),
        slots=steps[0].shape[0] // model.na - 1,
    )[:, t0:]
    bad = _out_of_bound(runs, *_divergence_bound(model.y_range, DIVERGENCE_FACTOR))
    mse = (y[:, t0:, 0] - runs).square().mean(-1)
    return [math.inf if b else float(m) for b, m in zip(bad.any(-1).tolist(), mse)]


def _kept(tried: list[dict]) -> int:
    """The first candidate, unless a later one beats the best so far by ``GROWTH_MARGIN``."""
    keep = 0
    for i, t in enumerate(tried):
        best = tried[keep]["score"]
        if t["score"] is not None and (
            best is None or t["score"] < best * (1.0 - GROWTH_MARGIN)
        ):
            keep = i
    return keep
