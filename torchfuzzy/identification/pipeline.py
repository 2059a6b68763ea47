"""``identify``: validate, build, run the enabled stages, return (SPEC §4, Table 1)."""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import itertools
import math
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from .._checks import as_io, check_excitation
from ..distributed import all_int, group_of, rank, row_mean, row_offset, sharded
from ..features import BASES, InputFeatures
from ..model import FractionalTSModel
from .basis import compare_basis
from .checkpoint import DONE, load_checkpoint, restore
from .constant import compare_constant
from .guard import Guard
from .history import FitHistory
from .orders import SMALL_ORDER, compare_orders
from .prediction import prediction_stage
from .products import INPUT, OUTPUT, compare_products, start_alpha
from .recordings import sample_mask, stack_recordings
from .refit import refit_stage
from .rules import _plain, initialise
from .run import Run, TrainingData
from .separate import separate_orders_stage
from .settings import AUTO, Settings, settings_doc
from .simulation import simulation_stage
from .structure import Structure, choose_structure
from .uncertainty import uncertainty_of

__all__ = ["STAGES", "Stage", "identify"]


@dataclass(frozen=True)
class Stage:
    """A stage of the pipeline: ``run(run, data, stage_state) -> stop reason``, whether the
    settings enable it, its iteration cap (for the progress bar), and whether the guard keeps
    it only where it lowers the held-out free-run error (the refit fits those rows itself)."""

    run: Callable[[Run, TrainingData, dict | None], str]
    enabled: Callable[[Settings], bool]
    iterations: Callable[[Settings], int]
    guarded: bool = True


# In order. A checkpoint names the stage to run next; each stage's reason goes into
# FitHistory.stop_reasons under its name.
STAGES: dict[str, Stage] = {
    "prediction": Stage(prediction_stage, lambda s: s.max_iter > 0, lambda s: s.max_iter),
    "simulation": Stage(
        simulation_stage,
        lambda s: s.focus == "simulation" and s.sim_max_iter > 0,
        lambda s: s.sim_max_iter,
    ),
    "separate_orders": Stage(
        separate_orders_stage,
        lambda s: s.separate_orders and s.learn_alpha and s.sim_max_iter > 0,
        lambda s: s.sim_max_iter,
        guarded=False,
    ),
    "refit": Stage(
        refit_stage,
        lambda s: s.refit and s.sim_max_iter > 0,
        lambda s: s.sim_max_iter,
        guarded=False,
    ),
}


def identify(
    u: Tensor | Sequence[tuple[Tensor, Tensor]],
    y: Tensor | None = None,
    settings: Settings | None = None,
    *,
    device: str | torch.device | None = None,
    dtype: torch.dtype = torch.float64,
    validation: tuple[Tensor, Tensor] | Sequence[tuple[Tensor, Tensor]] | None = None,
    logger: Any = None,
    checkpoint: str | os.PathLike | None = None,
    checkpoint_every: int = 1,
    resume: str | os.PathLike | None = None,
    progress: bool | None = None,
    callback: Callable[[dict], None] | None = None,
    operating_point: tuple[Any, Any] | None = None,
    process_group: Any = None,
    **overrides: Any,
) -> tuple[FractionalTSModel, FitHistory]:
    """Fit a fractional TS fuzzy model to training data.

        Pipeline, on the training data only: Δ^α regressors at α0 and the standardised antecedent;
        the rules (SKFCM centres, widths and, with ``rules="auto"``, the count scored on a held-out
        tail of the training rows); θ by weighted global least squares (eq 20); then the stages of
        ``STAGES`` that the settings enable — the prediction stage (α and widths on the one-step
        cost, eqs 21–24), with ``focus="simulation"`` the simulation stage (α, widths and θ on
        the free-run error), with ``separate_orders=True`` an order for the output and one per
        input, kept where the held-out free run says so (:mod:`.separate`), and, with
        ``refit=True``, the refit (the same on every training row,
        to convergence: :mod:`.refit`). Every stage accepts only finite steps and keeps the
        iterate with the best held-out cost, so the returned model is never NaN.

        Several recordings: give ``u`` as a list of ``(u, y)`` pairs (and no ``y``), each
        ``(time, n_inputs)``/``(time,)`` or ``(1, time, ·)`` and of any length. Each is its own
        experiment, with its own zero initial history and warm-up, none glued to another; each
        holds out the tail ``holdout`` fraction of its own rows. A batch ``(batch, time, ·)``
        is the same for recordings of one length.

        Args:
            u: training inputs ``(batch, time, n_inputs)``, ``(time, n_inputs)`` or ``(time,)``;
                or a list of ``(u, y)`` recordings.
            y: training output ``(batch, time, 1)``, ``(time, 1)`` or ``(time,)`` (``None``
                with a list of recordings).
            settings: a :class:`Settings`; keywords override its fields (or the defaults).
            device, dtype: where and in which precision to fit (default: the data's device,
                float64).
            validation: optional ``(u, y)``, or a list of ``(u, y)`` recordings, whose one-step J
                is logged each iteration (monitoring only; nothing is decided on it).
            logger: a :class:`torchfuzzy.monitoring.Logger` (e.g. TensorBoardLogger), or ``None``.
            checkpoint: file written every ``checkpoint_every`` iterations (atomically).
            resume: a checkpoint file to continue from, to the same result as an uninterrupted
                run; the settings are taken from it.
            progress: show a tqdm bar (``None``: only when stderr is a terminal).
            callback: called with each iteration's record (raising interrupts the fit).
            operating_point: ``(u0, y0)``, the input levels and output level the model works
                around, instead of what the ``offset`` setting computes from the data.
            process_group: a ``torch.distributed`` group to fit on, each process giving its own
                share of the recordings (:func:`torchfuzzy.distributed.shard`); default: the
                default group where ``torch.distributed`` is initialised with several processes
                (``torchrun``). Every sum over samples is all-reduced, every process returns the
                same model, and only rank 0 writes the checkpoint, logs and shows progress
                (:mod:`torchfuzzy.distributed`).
            **overrides: settings by name (below; also ``torchfuzzy fit --help``).

        Settings:
    {settings}

        Returns:
            ``(model, history)``: the fitted :class:`FractionalTSModel` and a :class:`FitHistory`,
            whose ``alpha_uncertainty`` says how closely the training data determine α̂ (its
            standard error and 95 % interval, :mod:`.uncertainty`).

        Raises:
            TypeError, ValueError: bad data (NaN, mismatched shapes, too short; naming the
                recording of a list), an unknown setting
                or solver or focus (the valid names are listed), alpha0 outside its bounds, more
                rules than the data allow, a bad holdout.
    """
    group = group_of(process_group)
    with sharded(group):
        u_t, y_t, lengths, first = _training_signals(u, y)
        check_excitation(u_t, y_t)  # the end padding repeats samples: ranges are unchanged
        device = u_t.device if device is None else torch.device(device)
        u_t, y_t = u_t.to(device=device, dtype=dtype), y_t.to(device=device, dtype=dtype)
        ckpt = None if resume is None else load_checkpoint(resume)
        s = Settings(**ckpt["settings"]) if ckpt else Settings.from_keywords(settings, **overrides)
        lead = rank() == 0  # one process writes, logs and shows progress for the group
        show = _show_progress(progress) and lead
        # The whole fit runs in deviations from the operating point; the model gets it at the end.
        with _phase(show, "structure search", "candidates") as tick:
            u0, y0, structure, plain, coarser = _structure_and_offset(
                s, u_t, y_t, lengths, operating_point, ckpt, tick
            )
        u_t, y_t = u_t - u0, y_t - y0
        # where the fit works around: a searched structure's report says; a fixed one keeps the
        # first option (the training means for offset="auto")
        around = (structure.report or {}).get("offset") or (
            "given" if operating_point is not None else "mean" if s.offset == AUTO else s.offset
        )
        # antecedent="auto" is chosen with the rules; a resumed fit takes its checkpoint's
        antecedent = s.antecedent if s.antecedent != AUTO else None
        if ckpt is not None:
            antecedent = ckpt["model_settings"]["antecedent"]

        def prepare(st: Structure) -> tuple[FractionalTSModel, TrainingData, Any]:
            """The model of structure ``st``, the split of its rows, its data limits."""
            model = _build(s, st, u_t.shape[-1], antecedent).to(device=device, dtype=dtype)
            n_fit = [
                _n_fit(s, n, model.max_lag, None if lengths is None else first + i)
                for i, n in enumerate(lengths or (u_t.shape[1],) * u_t.shape[0])
            ]
            data = TrainingData(u_t, y_t, n_fit, model.max_lag, lengths)
            resolved = s.resolve(all_int(int(data.fit.sum())), model.n_regressors, model.bias)
            return model, data, resolved

        if ckpt is None:
            searched_small: dict[tuple, list[Structure]] = {}

            def smaller(st: Structure) -> list[Structure]:
                """:func:`_smaller_structures` of ``st``, searched once per delays, basis and
                constant (the orders' and both products' comparisons ask for the same ones)."""
                key = (st.nk, st.features, st.feature_sets, st.bias)
                if key not in searched_small:
                    searched_small[key] = _smaller_structures(s, u_t, y_t, lengths, st)
                fields = {"products": st.products, "input_products": st.input_products}
                return [dataclasses.replace(c, **fields) for c in searched_small[key]]

            with _phase(show and s.rules == "auto", "rule search", "rule counts") as tick:

                def initialised(st: Structure) -> tuple:
                    st = start_alpha(st, prepare, s)  # products asked for: their own α start
                    model, data, resolved = prepare(st)
                    torch.manual_seed(s.seed)  # each structure's rule search from one state
                    return model, data, resolved, initialise(model, data, s, resolved, tick)

                def rule_base(st: Structure) -> tuple[Structure, tuple, dict | None]:
                    """The rule base of ``st``, then the other constant's and the smaller
                    orders' where they apply: the kept structure, its rule base, and the
                    structure report with what was compared."""
                    fitted = initialised(st)
                    report = st.report  # the linear search's, also where it is overruled
                    st, fitted, constant = compare_constant(s, st, fitted, initialised)
                    st, fitted, orders = compare_orders(
                        s,
                        st,
                        fitted,
                        lambda: smaller(st),
                        initialised,
                    )
                    if orders is not None and report is not None:
                        report = {**report, "orders_with_rules": orders}
                    if constant is not None:  # also for fixed orders, which report nothing else
                        report = {**(report or {}), "constant_with_rules": constant}
                    return st, fitted, report

                structure, fitted, searched = compare_basis(
                    s, rule_base(structure), plain, rule_base, coarser
                )
                def small_with_products(st: Structure) -> list[Structure]:
                    if s.na != AUTO or s.nb != AUTO:
                        return []
                    try:
                        ranked = smaller(st)
                    except ValueError:  # every small structure diverges without the products
                        ranked = []
                    return _every_small(st, ranked)

                result = (structure, fitted, searched)
                for kind in (OUTPUT, INPUT):  # the output products, then the inputs'
                    result = compare_products(
                        s, result, small_with_products, prepare, rule_base,
                        around_zero=around == "none", kind=kind,
                    )
                structure, fitted, searched = result
            model, data, resolved, history = fitted
            history.structure = searched
            stage, stage_state = next(iter(STAGES)), None
        else:
            model, data, resolved = prepare(structure)
            torch.manual_seed(s.seed)
            history, stage, stage_state = restore(model, ckpt, u_t.shape[-1], resume)
        val = None
        if validation is not None:
            u_v, y_v, rows = _validation(validation, model.max_lag)
            u_v, y_v = u_v.to(device=device, dtype=dtype), y_v.to(device=device, dtype=dtype)
            val = (u_v - u0, y_v - y0)
            val = (*val, None if rows is None else rows.to(device))
        history.n_rules = int(model.n_rules)
        run = Run(
            model,
            history,
            s,
            resolved,
            checkpoint=checkpoint if lead else None,
            checkpoint_every=checkpoint_every,
            logger=logger if lead else None,
            callback=callback,
            progress=_progress_bar(s, show),
            validation=val,
            operating_point=(u0, y0),
        )
        if s.guard:
            guard_state = None if ckpt is None else ckpt.get("guard")
            run.guard = Guard(model, data, s.ridge, guard_state, stable_rules=s.stable_rules)
        model = _run_stages(run, data, stage, stage_state)
        # on the training data, in the deviations the whole fit ran in
        history.alpha_uncertainty = uncertainty_of(
            model, data.u, data.y, data.lengths, s.learn_alpha
        ).to_dict()
        history.fit_seconds = run.elapsed()
        model.set_operating_point(u0, y0)
        model.zero_grad(set_to_none=True)
        return model, history


def _run_stages(
    run: Run, data: TrainingData, stage: str, stage_state: dict | None
) -> FractionalTSModel:
    """Run the enabled stages from ``stage`` on (checkpointing after each), under the guard
    when there is one; returns the model to keep."""
    model, s, guard, history = run.model, run.s, run.guard, run.history
    names = list(STAGES)
    try:
        for i in range(names.index(stage) if stage in STAGES else len(names), len(names)):
            name, st = names[i], STAGES[names[i]]
            if st.enabled(s):
                guarded = guard is not None and st.guarded
                if guarded and stage_state is None:  # not when resuming mid-stage
                    guard.before(model)
                history.stop_reasons[name] = st.run(run, data, stage_state)
                if guarded:
                    guard.after(name, model)
            stage_state = None
            run.save(names[i + 1] if i + 1 < len(names) else DONE, None)
    finally:
        if run.progress is not None:
            run.progress.close()
    if guard is not None:
        model = guard.final(model)
        history.guard = guard.report()
        history.n_rules = int(model.n_rules)
    return model


def _build(
    s: Settings, structure: Structure, n_inputs: int, antecedent: Sequence[int] | None
) -> FractionalTSModel:
    lo, hi = s.alpha_bounds
    return FractionalTSModel(
        n_inputs,
        structure.na,
        structure.nb,
        structure.nk,
        # A resumed α may sit on a saturated sigmoid's bound; the state is loaded over it.
        alpha=min(max(structure.alpha0, lo + 1e-9 * (hi - lo)), hi - 1e-9 * (hi - lo)),
        alpha_bounds=s.alpha_bounds,
        bias=structure.bias,
        antecedent=antecedent,
        per_dimension_width=s.per_dimension_width,
        learn_centers=s.learn_centers,
        input_features=structure.features,
        feature_degree=s.feature_degree,
        feature_sets=structure.feature_sets or _sets(s)[0],
        output_products=structure.products,
        input_products=structure.input_products,
    )


def _training_signals(u: Any, y: Any) -> tuple[Tensor, Tensor, tuple[int, ...] | None, int]:
    """``(u, y, lengths, first)`` as ``(batch, time, ·)`` from a tensor pair (``lengths`` None)
    or, with ``y=None``, a list of recordings (padded at the end; ``lengths`` their real samples,
    and errors name the recording, counted over every process's: this one's first is
    ``first``)."""
    if y is not None:
        u_t, y_t = as_io(u, y)
        return u_t, y_t, None, 0
    if isinstance(u, Tensor) or not isinstance(u, Sequence):
        raise TypeError(
            "identify(u, y) needs y; or give a list of (u, y) recordings as u, without y"
        )
    first = row_offset(len(u))[0]
    u_t, y_t, lengths = stack_recordings(u, first=first)
    m = u_t.shape[-1]
    if all_int(m, "min") != all_int(m, "max"):
        raise ValueError(
            f"the recordings of this process (from recording {first} on) have {m} input "
            "column(s), another process's have a different number: every recording must have "
            "the same inputs"
        )
    return u_t, y_t, lengths, first


def _validation(validation: Any, max_lag: int) -> tuple[Tensor, Tensor, Tensor | None]:
    """The monitoring data: one ``(u, y)`` pair, or a list of recordings with the mask of their
    real regression rows."""
    if isinstance(validation, list):
        u_v, y_v, lengths = stack_recordings(validation, "validation recording")
        return u_v, y_v, sample_mask(lengths, u_v.shape[1], u_v.device)[:, max_lag:]
    u_v, y_v = as_io(*validation, u_name="validation u", y_name="validation y")
    return u_v, y_v, None


def _holdout_start(s: Settings, n_samples: int) -> int:
    """First sample of the held-out tail for choices made before the model exists."""
    return min(n_samples - 1, max(1, round(n_samples * (1.0 - s.holdout))))


def _held_out_starts(
    s: Settings, u: Tensor, lengths: tuple[int, ...] | None
) -> tuple[int | list[int], Tensor]:
    """``(t0, real)``: the held-out start (one per recording of a list) and the mask of the
    real samples, ``(batch, time)``."""
    if lengths is None:  # one length: one held-out start
        return _holdout_start(s, u.shape[1]), torch.ones_like(u[..., 0], dtype=torch.bool)
    t0 = [_holdout_start(s, n) for n in lengths]
    return t0, sample_mask(lengths, u.shape[1], u.device)


def _structure_and_offset(
    s: Settings,
    u: Tensor,
    y: Tensor,
    lengths: tuple[int, ...] | None,
    given: tuple[Any, Any] | None,
    ckpt: dict | None,
    tick: Callable[[], None] | None = None,
) -> tuple[Tensor, Tensor, Structure, Structure | None, list[Structure]]:
    """The operating point, the constant term, the input features and the structure, the
    structure without input features where ``input_features="auto"`` kept a basis (``None``
    otherwise), which :mod:`.basis` compares again with rules, and the coarser partitions a
    finer one replaced (``feature_sets="auto"``; nearest first), which it falls back on.

    With ``bias="auto"`` the structure search runs without and with a constant term in the
    model (as an ARX search tries each structure with and without one), and with
    ``offset="auto"`` around the training means and around zero: the first of these options
    (no constant, the training means) is kept unless another lowers the held-out free-run error
    by ``OFFSET_MARGIN``. With ``input_features="auto"``
    each basis is then searched at that operating point and kept only if it lowers the
    held-out error by ``FEATURE_MARGIN`` (``SCREEN_BASIS`` first: where it does not, the
    others are skipped). A resumed fit takes all of it from its checkpoint
    (the model's own offsets stay zero during a fit)."""
    if ckpt is not None:
        ms = ckpt["model_settings"]
        u0, y0 = (t.to(u) for t in ckpt["operating_point"])
        return u0, y0, Structure(
            # separate orders (a list) are restored with the state: α_y stands for them here
            ms["na"], tuple(ms["nb"]), tuple(ms["nk"]),
            ms["alpha"][0] if isinstance(ms["alpha"], list) else ms["alpha"],
            features=ms.get("input_features"), bias=bool(ms["bias"]),
            feature_sets=ms.get("feature_sets"),
            products=bool(ms.get("output_products", False)),
            input_products=bool(ms.get("input_products", False)),
        ), None, []
    t0, real = _held_out_starts(s, u, lengths)
    offsets = ["mean", "none"] if s.offset == "auto" and given is None else [s.offset]
    biases = [False, True] if s.bias == AUTO else [s.bias]
    first = None if s.input_features in ("none", "auto") else s.input_features
    searched = []
    for offset, bias in itertools.product(offsets, biases):
        u0, y0 = _operating_point(offset, u, y, real, given)
        sb = dataclasses.replace(s, bias=bias)
        structure = _search(sb, u - u0, y - y0, t0, lengths, first, tick)
        searched.append((u0, y0, structure, offset, sb))
    scores = _option_scores([option[2] for option in searched])
    compared = [
        {"offset": o, "bias": sb.bias, "rmse": _rmse(st), "score": score}
        for (_, _, st, o, sb), score in zip(searched, scores)
    ]
    # (the training means, no constant) first: every other option must beat the best so far by
    # OFFSET_MARGIN, so a near-tie goes to the model that is the same in any units and simplest
    keep = 0
    for i, score in enumerate(scores):
        if score < (1.0 - OFFSET_MARGIN) * scores[keep]:
            keep = i
    u0, y0, structure, offset, s = searched[keep]
    plain = None  # the structure without input features, where "auto" kept a basis
    coarser: list[Structure] = []  # the partitions a finer one replaced, nearest first
    bases: list[dict] = []  # what input_features="auto" compared, with each held-out RMSE
    finer = s.input_features == "partition" and len(_sets(s)) > 1
    if s.input_features == "auto" or finer:
        # A fixed structure is not searched, but the bases are still compared on it.
        fixed = structure.report is None
        if fixed:
            structure = _search(s, u - u0, y - y0, t0, lengths, first, tick, score_fixed=True)
        screened = None  # the polynomial's verdict: does the gain vary with the level?
        settled = None  # each set count's RMSE, once the partition's were compared
        if s.input_features == "auto":
            bases.append({"features": "none", "rmse": _plain(_rmse(structure))})
        for basis in BASES if s.input_features == "auto" else ():
            if basis != SCREEN_BASIS and screened is False:
                bases.append({"features": basis, "rmse": None, "skipped": f"{SCREEN_BASIS} did "
                              "not lower the held-out RMSE: the gain does not vary with the level"})
                continue
            try:
                candidate = _search(
                    s, u - u0, y - y0, t0, lengths, basis, tick, score_fixed=fixed
                )
            except ValueError as err:  # a basis the data cannot support (a constant input, too
                # few samples per set) is not a candidate; asked for by name, it raises
                bases.append({"features": basis, "rmse": None, "skipped": str(err)})
                continue
            bases.append({"features": basis, "rmse": _plain(_rmse(candidate))})
            better = _rmse(candidate) < (1.0 - FEATURE_MARGIN) * _rmse(structure)
            if basis == SCREEN_BASIS:
                screened = better
            elif (
                not better
                and structure.features == SCREEN_BASIS
                and _rmse(candidate) < _rmse(structure)
                and len(_sets(s)) > 1
            ):
                # The partition's fewest sets already score below the cubic, within the
                # margin: undecided at three sets, so the partition competes at its best set
                # count (a saturation's two kinks need five or seven: the known-truth seed 2
                # kept the cubic at 1.5 % and got 73.9 % on the test part, 88.6 % with seven
                # sets). Where it then pays, its set counts are settled.
                refined, finer_than, tried = _finer_partitions(
                    s, candidate, u - u0, y - y0, t0, lengths, tick
                )
                bases[-1]["finer_sets"] = tried
                if _rmse(refined) < (1.0 - FEATURE_MARGIN) * _rmse(structure):
                    better, candidate, coarser, settled = True, refined, finer_than, tried
            if better:
                structure, plain = candidate, plain or structure
        if structure.features == "partition":
            if settled is None:
                structure, coarser, settled = _finer_partitions(
                    s, structure, u - u0, y - y0, t0, lengths, tick
                )
            if len(settled) > 1 and structure.report is not None:
                structure.report["partition_sets"] = settled
    # asked for: every structure compared has them
    asked = (("products", s.output_products), ("input_products", s.input_products))
    forced = {field: True for field, setting in asked if setting is True}
    if forced:
        structure = dataclasses.replace(structure, **forced)
        plain = None if plain is None else dataclasses.replace(plain, **forced)
        coarser = [dataclasses.replace(st, **forced) for st in coarser]
    reports = [st.report for st in (structure, plain, *coarser) if st is not None and st.report]
    for report in reports:
        if bases:
            report["bases"] = bases
        report["offset"] = "given" if given is not None else offset
        report["bias"] = s.bias
        # what "auto" compared, so that a user sees what the choice rests on
        if len(compared) > 1:
            report["options"] = [
                {k: _plain(v) if isinstance(v, float) else v for k, v in c.items()}
                for c in compared
            ]
        if len(offsets) > 1:  # each offset's best held-out RMSE (the CLI's note rests on it)
            report["offset_rmse"] = {
                o: _plain(min(c["rmse"] for c in compared if c["offset"] == o)) for o in offsets
            }
    return u0, y0, structure, plain, coarser


# input_features="auto" keeps a basis only if the held-out free-run RMSE falls by this fraction:
# more columns always fit the training rows better.
FEATURE_MARGIN = 0.02
# input_features="auto" searches this basis first; where it does not pay, no other is searched.
# The cubic and three Gaussian sets bend the input's gain alike: on the DaISy recordings and the
# known-truth suite the sets lowered the held-out RMSE by 2 % exactly where the cubic did
# (BENCHMARKS.md), so a recording whose gain does not vary with the input's level spends one
# search on the question, not two.
SCREEN_BASIS = "poly"
# offset="auto" keeps the units' zero, and bias="auto" the constant term, only if it lowers the
# held-out free-run RMSE of the model around the training means without one by this fraction:
# that model is the same in any units, the units' zero depends on where they put it, and a
# constant is one more parameter, so a near-tie goes to the former.
OFFSET_MARGIN = 0.02


def _every_small(st: Structure, ranked: list[Structure]) -> list[Structure]:
    """Every structure of orders up to ``SMALL_ORDER`` at ``st``'s delays, basis, constant and
    products, those of ``ranked`` (the linear search's best) first, the rest fewest lags first.
    The products' comparison profiles them all: the linear search cannot score the products,
    so its five best are no filter for them (on the academic example's seed 3 the system's own
    na = nb = 2 was not among them)."""
    listed = {(c.na, c.nb) for c in ranked}
    orders = range(1, SMALL_ORDER + 1)
    rest = [
        dataclasses.replace(st, na=a, nb=(b,) * len(st.nb), report=None)
        for a, b in sorted(itertools.product(orders, orders), key=sum)
        if (a, (b,) * len(st.nb)) not in listed
    ]
    return ranked + rest


def _smaller_structures(
    s: Settings, u: Tensor, y: Tensor, lengths: tuple[int, ...] | None, winner: Structure
) -> list[Structure]:
    """The structures of orders up to ``SMALL_ORDER`` at the winner's delays, input features
    and constant term, best first by the same held-out linear search (:mod:`.orders`)."""
    t0, _ = _held_out_starts(s, u, lengths)
    small = dataclasses.replace(
        s, na=AUTO, nb=AUTO, nk=winner.nk, max_order=SMALL_ORDER, bias=winner.bias
    )
    searched = _search(small, u, y, t0, lengths, winner.features, sets=winner.feature_sets)
    return [
        Structure(c["na"], tuple(c["nb"]), tuple(c["nk"]), c["alpha"],
                  features=winner.features, bias=winner.bias, feature_sets=winner.feature_sets,
                  products=winner.products, input_products=winner.input_products)
        for c in searched.report["ranking"]
    ]


def _search(
    s: Settings,
    u: Tensor,
    y: Tensor,
    t0: int | list[int],
    lengths: tuple[int, ...] | None,
    basis: str | None,
    tick: Callable[[], None] | None = None,
    *,
    score_fixed: bool = False,
    sets: int | None = None,
) -> Structure:
    """choose_structure on the inputs' features (``basis``, a partition of ``sets`` sets, by
    default the settings' first) or on the inputs themselves; with ``score_fixed`` a fixed
    structure gets its held-out RMSE too (to compare bases on it)."""
    repeats = 1
    sets = sets or _sets(s)[0]
    if basis is not None:
        features = InputFeatures(u.shape[-1], basis, degree=s.feature_degree, sets=sets).to(u)
        real = u if lengths is None else u[sample_mask(lengths, u.shape[1], u.device)][None]
        u, repeats = features.fit(real)(u), features.per_input
    structure = choose_structure(
        s, u, y, t0, lengths=lengths, repeats=repeats, tick=tick, score_fixed=score_fixed
    )
    if basis is not None:
        structure = dataclasses.replace(
            structure, features=basis, feature_sets=sets if basis == "partition" else None
        )
    if structure.report is not None:
        structure.report["input_features"] = basis or "none"
        if basis == "partition":
            structure.report["feature_sets"] = sets
    return structure


# feature_sets="auto": the partition's set counts, fewest first. The bases are compared with the
# first; where the partition is kept, each finer one must then beat the best so far by
# FEATURE_MARGIN. Three sets bend the gain once across the range; a saturation or a dead zone
# has two kinks, which five or seven place.
AUTO_FEATURE_SETS = (3, 5, 7)


def _finer_partitions(
    s: Settings,
    structure: Structure,
    u: Tensor,
    y: Tensor,
    t0: int | list[int],
    lengths: tuple[int, ...] | None,
    tick: Callable[[], None] | None,
) -> tuple[Structure, list[Structure], list[dict]]:
    """The finer partitions of ``_sets(s)`` at the orders and delays of ``structure`` (a
    partition of the fewest sets; α profiled again), each kept only if it lowers the held-out
    RMSE of the best so far by ``FEATURE_MARGIN``: ``(the best, the partitions it replaced,
    nearest first, each set count's RMSE)``. Searching the orders anew for each cost as much
    again and, on the known-truth tanh Hammerstein, chose worse ones (BENCHMARKS.md).

    Where a finer partition was kept and the settings search the orders, they are searched
    once more at its set count, and the result kept if it lowers the held-out RMSE by
    ``FEATURE_MARGIN`` again (the report's ``orders_at_sets``): the orders found with the
    fewest sets also make up for that partition's coarse gain curve (the saturation Hammerstein
    s2 kept na = 10, nb = 1 with three sets, and α̂ 0.674 where the truth is 0.8; searched
    again with seven sets, the system's own na = nb = 2 lowers the tail's RMSE by 8 %)."""
    at = dataclasses.replace(s, na=structure.na, nb=structure.nb, nk=structure.nk)
    tried = [{"sets": structure.feature_sets, "rmse": _plain(_rmse(structure))}]
    coarser: list[Structure] = []
    for sets in _sets(s)[1:]:
        try:
            candidate = _search(
                at, u, y, t0, lengths, "partition", tick, score_fixed=True, sets=sets
            )
        except ValueError:  # finer than the data allow, and so is any finer one
            break
        tried.append({"sets": sets, "rmse": _plain(_rmse(candidate))})
        if _rmse(candidate) < (1.0 - FEATURE_MARGIN) * _rmse(structure):
            structure, coarser = candidate, [structure, *coarser]
    if coarser and s.na == AUTO and s.nb == AUTO:  # the orders searched again at its count
        again = _search(s, u, y, t0, lengths, "partition", tick, sets=structure.feature_sets)
        found = structure
        if _rmse(again) < (1.0 - FEATURE_MARGIN) * _rmse(found):
            structure = again
        if structure.report is not None:  # what was compared, either way
            structure.report["orders_at_sets"] = {
                "sets": found.feature_sets,
                "found": {"na": found.na, "nb": list(found.nb), "nk": list(found.nk),
                          "rmse": _plain(_rmse(found))},
                "searched": {"na": again.na, "nb": list(again.nb), "nk": list(again.nk),
                             "rmse": _plain(_rmse(again))},
                "kept": structure is again,
            }
    return structure, coarser, tried


def _sets(s: Settings) -> tuple[int, ...]:
    """The partition set counts the settings allow, fewest first."""
    return AUTO_FEATURE_SETS if s.feature_sets == AUTO else (s.feature_sets,)


def _option_scores(structures: list[Structure]) -> list[float]:
    """What the operating-point and constant-term options are compared on: each winner's
    held-out free-run RMSE. An option whose every candidate diverged one tail earlier (rolling
    origin: fitted on the rows before it; its search then fell back to the tail alone) loses to
    one that did not; where every option's did, none has shown it is better than the first
    (the simplest), which is kept. Where the recordings are too short for an earlier tail, the
    tails alone decide."""
    scores = [_rmse(st) for st in structures]
    earlier = [(st.report or {}).get("earlier") for st in structures]
    if len(structures) < 2 or any(e is None for e in earlier):
        return scores
    if all(e["diverged"] for e in earlier):
        return [scores[0]] + [math.inf] * (len(scores) - 1)
    return [math.inf if e["diverged"] else v for v, e in zip(scores, earlier)]


def _rmse(structure: Structure) -> float:
    """The held-out free-run RMSE of a searched structure (``inf`` for a fixed one)."""
    if structure.report is None:
        return math.inf
    return structure.report["best"]["rmse"] or math.inf


def _operating_point(
    offset: str, u: Tensor, y: Tensor, real: Tensor, given: tuple[Any, Any] | None
) -> tuple[Tensor, Tensor]:
    """``(u0, y0)`` as ``(n_inputs,)`` and ``(1,)`` tensors like ``u``: given, the training
    means over the real samples (``real``, ``(batch, time)``; ``"mean"``, and ``"auto"`` where
    the structure is fixed), or zeros."""
    if given is not None:
        u0 = torch.as_tensor(given[0], dtype=u.dtype, device=u.device).reshape(-1)
        y0 = torch.as_tensor(given[1], dtype=u.dtype, device=u.device).reshape(-1)
        if u0.numel() not in (1, u.shape[-1]) or y0.numel() != 1:
            raise ValueError(
                f"operating_point must be (u0, y0) with one level per input ({u.shape[-1]}) and "
                f"one output level, got {given!r}"
            )
        return u0.expand(u.shape[-1]), y0
    if offset in ("mean", "auto"):
        return row_mean(u[real]), row_mean(y[real])
    return u.new_zeros(u.shape[-1]), y.new_zeros(1)


def _n_fit(s: Settings, n_samples: int, max_lag: int, recording: int | None = None) -> int:
    """Fitted rows of an experiment; the rest of its rows (the tail) are held out."""
    rows = n_samples - max_lag
    n_fit = round(rows * (1.0 - s.holdout))
    if rows < 4 or not 1 <= n_fit < rows:
        what = "the training data have" if recording is None else f"recording {recording} has"
        raise ValueError(
            f"{what} {n_samples} samples, {rows} regression rows after the "
            f"lags (max_lag={max_lag}); with holdout={s.holdout} that leaves {n_fit} to fit "
            f"and {rows - n_fit} to hold out. Use more data, smaller orders or another holdout."
        )
    return n_fit


def _show_progress(progress: bool | None) -> bool:
    return progress if progress is not None else bool(getattr(sys.stderr, "isatty", bool)())


@contextlib.contextmanager
def _phase(show: bool, desc: str, unit: str) -> Iterator[Callable[[], None] | None]:
    """A tqdm counter for a phase whose length is not known ahead (the structure search, the
    rule growth): yields its ``tick``, or ``None`` when progress is off."""
    if not show:
        yield None
        return
    from tqdm.auto import tqdm

    bar = tqdm(desc=desc, unit=f" {unit}", leave=False)
    try:
        yield lambda: bar.update(1)
    finally:
        bar.close()


def _progress_bar(s: Settings, show: bool) -> Any:
    if not show:
        return None
    from tqdm.auto import tqdm

    total = sum(st.iterations(s) for st in STAGES.values() if st.enabled(s))
    return tqdm(total=total, desc="identify", leave=False)


def _signature() -> inspect.Signature:
    """identify's signature with every setting as a keyword, for help() and IDEs."""
    from .settings import setting_fields

    sig = inspect.signature(identify)
    params = [p for p in sig.parameters.values() if p.kind is not p.VAR_KEYWORD]
    params += [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default)
        for name, default, *_ in setting_fields()
    ]
    return sig.replace(parameters=params)


identify.__doc__ = (identify.__doc__ or "").replace("{settings}", settings_doc())
identify.__signature__ = _signature()  # type: ignore[attr-defined]
