"""Fit, evaluate and report one identification experiment (what the scripts and the CLI run).

:func:`evaluate` gives the SPEC §5 metrics (MSE, RMSE, fit %, error range) on the training and
test parts, for one-step prediction and for free-run simulation. :func:`run_experiment` splits the
data in time, fits the fuzzy model and two baselines on the training part (an integer-order ARX
and a one-rule fractional ARX of the same orders), and writes ``metrics.json``, the rule tables,
the model and the figures into one directory.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor

from ._checks import as_io
from ._io import finite_json, write_json_atomic, write_text_atomic
from ._rundir import RunDir
from .distributed import gather_list, group_of, sharded
from .identification import FitHistory, alpha_profile, identify
from .metrics import report
from .model import FractionalTSModel, SimulationDivergedError

__all__ = [
    "alpha_profile",
    "count_parameters",
    "evaluate",
    "finite_json",
    "format_summary",
    "run_academic",
    "run_experiment",
    "run_recordings",
    "write_json_atomic",
    "write_text_atomic",
]


def count_parameters(model: FractionalTSModel) -> int:
    """Numbers that define the model: θ, centres, widths and α; one rule's centre and width
    are not among them (its membership is 1 everywhere), so a one-rule model counts as the
    fractional ARX it is."""
    return sum(
        p.numel()
        for name, p in model.named_parameters()
        if model.n_rules > 1 or not name.startswith("scheduler.")
    )


def _simulate_report(
    model: FractionalTSModel, u: Tensor, y: Tensor, u_w: Tensor | None, y_w: Tensor | None
) -> tuple[dict, Tensor | None]:
    """Free-run metrics of ``model`` on (u, y) after the warm-up (u_w, y_w) (``None``: at rest);
    a divergence is reported, not raised."""
    try:
        y_sim = model.simulate(u, y_w, u_w)
    except SimulationDivergedError as err:
        return {
            "diverged": True,
            "diverged_at_step": err.step,
            "mse": None,
            "rmse": None,
            "fit": None,
            "error_range": None,
        }, None
    return {**report(y, y_sim), "diverged": False}, y_sim


@torch.no_grad()
def evaluate(model: FractionalTSModel, u: Tensor, y: Tensor, n_train: int) -> tuple[dict, dict]:
    """Metrics on ``[0, n_train)`` (train) and ``[n_train, T)`` (test), one-step and free run.

    One-step predictions use the measured past (the test part's first predictions use the end of
    the training data). The training free run starts from the first ``max_lag`` measured
    samples; the test free run has the whole measured training part as warm-up, so the GL sums
    carry the long memory across the split.

    Returns:
        ``(metrics, signals)``: ``metrics[part][mode]`` with ``mse``, ``rmse``, ``fit``,
        ``error_range`` (a diverged free run has ``None`` there and ``diverged_at_step``), and
        the signals (``prediction``, ``simulation``, each over the whole time axis with NaN
        where not defined) for plotting.
    """
    u, y = model._validated(u, y)
    k0 = model.max_lag
    T = y.shape[1]
    y_pred = torch.full_like(y, math.nan)
    y_pred[:, k0:] = model(u, y)
    metrics: dict[str, dict] = {"train": {}, "test": {}}
    metrics["train"]["prediction"] = report(y[:, k0:n_train], y_pred[:, k0:n_train])
    metrics["test"]["prediction"] = report(y[:, n_train:], y_pred[:, n_train:])
    y_sim = torch.full_like(y, math.nan)
    metrics["train"]["simulation"], s_tr = _simulate_report(
        model, u[:, k0:n_train], y[:, k0:n_train], u[:, :k0], y[:, :k0]
    )
    metrics["test"]["simulation"], s_te = _simulate_report(
        model, u[:, n_train:], y[:, n_train:], u[:, :n_train], y[:, :n_train]
    )
    if s_tr is not None:
        y_sim[:, k0:n_train] = s_tr
    if s_te is not None:
        y_sim[:, n_train:T] = s_te
    return metrics, {"prediction": y_pred, "simulation": y_sim}


def _baselines(
    model: FractionalTSModel,
    u_tr: Tensor,
    y_tr: Tensor,
    u: Tensor,
    y: Tensor,
    n_train: int,
    settings: dict,
) -> dict:
    """The integer-order ARX and the one-rule fractional ARX of the fitted model's orders."""
    orders = {"na": model.na, "nb": model.nb, "nk": model.nk}
    out = {}
    # Integer-order ARX of the same orders: one rule at α = 0, where Δ^0 is the identity.
    arx, _ = identify(
        u_tr,
        y_tr,
        **orders,
        rules=1,
        alpha0=0.0,
        alpha_bounds=(-1.0, 1.0),
        learn_alpha=False,
        focus="prediction",
        max_iter=0,
        progress=False,
        guard=False,  # a plain least-squares ARX, on the raw inputs
        input_features="none",
        output_products=False,
        input_products=False,
        # around the same operating point as the fuzzy model
        operating_point=(model.u_offset, model.y_offset),
    )
    # One-rule fractional ARX: the same pipeline as the fuzzy model, α estimated.
    keep = {
        k: v
        for k, v in settings.items()
        if k not in ("rules", "logger", "progress", "checkpoint", "resume", "callback", *orders)
    }
    # the model's own input features, not a fresh 'auto' choice the fixed orders cannot make
    keep["input_features"] = "none" if model.features is None else model.features.basis
    keep["output_products"] = False  # an ARX: linear consequents
    keep["input_products"] = False
    if model.features is not None and model.features.basis == "partition":
        keep["feature_sets"] = model.features.sets
    # The one-rule fit takes about as long as the fuzzy one: a terminal shows its progress too.
    progress = settings.get("progress")
    if progress is None:
        progress = bool(getattr(sys.stderr, "isatty", bool)())
    if progress:
        print("baselines: integer-order ARX, one-rule fractional ARX", file=sys.stderr)
    farx, farx_hist = identify(u_tr, y_tr, **keep, **orders, rules=1, progress=progress)
    for name, model in (("arx", arx), ("fractional_arx", farx)):
        metrics, _ = evaluate(model, u, y, n_train)
        out[name] = {
            "alpha": float(model.output_alpha.detach()),
            "n_rules": 1,
            "n_parameters": int(  # θ, and the fractional ARX's order(s)
                model.consequent.theta.numel()
                + (model.gl.raw_alpha.numel() if name == "fractional_arx" else 0)
            ),
            **metrics,
        }
    out["fractional_arx"]["stop_reasons"] = farx_hist.stop_reasons
    return out


def _machine() -> str:
    return (
        f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, "
        f"Python {platform.python_version()}"
    )


# What a run writes into its folder; a folder holding anything else is never replaced.
RUN_FILES = (
    "metrics.json",
    "history.json",
    "model.pt",
    "rules.md",
    "rules.csv",
    "io.png",
    "prediction.png",
    "simulation.png",
    "alpha.png",
    "tensorboard",
)


def run_experiment(
    u: Tensor,
    y: Tensor,
    out_dir: str | os.PathLike,
    *,
    name: str,
    train_fraction: float = 0.5,
    settings: dict[str, Any] | None = None,
    baselines: bool = True,
    tensorboard: bool = False,
    input_names: Sequence[str] | None = None,
    output_name: str | None = None,
    extra: dict[str, Any] | None = None,
    plots: bool = True,
    profile: Sequence[float] | None = None,
    overwrite: bool = True,
    signal_names: dict[str, Any] | None = None,
    beside: dict[str, Any] | None = None,
) -> dict:
    """Split, fit, evaluate and write everything about one experiment into ``out_dir``.

    The run is written into a hidden sibling folder and swapped in for ``out_dir`` at the end
    (see :class:`torchfuzzy._rundir.RunDir`): ``out_dir`` holds the earlier run or the whole new
    one, never a mix, even if the process is killed; an error or an interrupt leaves it as it
    was. A second process writing the same ``out_dir`` meanwhile is refused.

    Args:
        u, y: the whole recording; ``(time,)``, ``(time, ch)`` or ``(batch, time, ch)``.
        out_dir: output directory (created with its parents).
        name: a label written into ``metrics.json``.
        train_fraction: the first part trains, the rest tests (SPEC §5: never random).
        settings: keywords for :func:`torchfuzzy.identify` (orders, rules, solver, …).
        baselines: also fit the integer-order ARX and the one-rule fractional ARX.
        tensorboard: log the fit to ``out_dir/tensorboard`` (scalars each iteration, then
            histograms, figures, the rule table and hparams).
        input_names: labels of the input channels for the figures.
        output_name: label of the output for the figures (default ``"y"``).
        extra: more entries for ``metrics.json`` (e.g. the true α of generated data).
        plots: write the PNG figures.
        profile: α values at which to record :func:`alpha_profile` of the fitted rules on the
            training data (``metrics.json["alpha_profile"]``).
        overwrite: replace an earlier run in ``out_dir``; with ``False`` it is refused.
        signal_names: the data's column names and time axis, saved in ``model.pt`` as
            :attr:`FractionalTSModel.signals`.
        beside: settings of a second fit on the same split, scored the same way and reported
            beside the first (``metrics.json["beside"]``, a row of :func:`format_summary`):
            ``{}`` is the library's defaults, which the paper scripts report next to the
            paper's settings. Only the first fit is saved.

    Returns:
        The metrics dictionary written to ``out_dir/metrics.json``: strict JSON (a number that
        is not finite is ``None`` with a reason), with the ``run_id`` that ``history.json`` and
        the figures carry too, and the SHA-256 of every other file of the run (``files``).

    Raises:
        FileExistsError: ``out_dir`` holds a run and ``overwrite`` is false, or holds files that
            a run does not write.
        BlockingIOError: another process is writing ``out_dir``.

    Files:
        ``metrics.json``, ``history.json``, ``model.pt``, ``rules.md``, ``rules.csv``, and with
        ``plots``: ``io.png``, ``prediction.png``, ``simulation.png``, ``alpha.png``.
    """
    settings = dict(settings or {})
    u_t, y_t = as_io(u, y)
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"train_fraction must lie in (0, 1), got {train_fraction!r}")
    T = u_t.shape[1]
    n_train = round(T * train_fraction)
    if n_train < 2 or T - n_train < 1:
        raise ValueError(
            f"the recording has {T} sample(s): too few to split into a training part "
            f"({train_fraction:g} of it: {n_train}) and a test part ({T - n_train}); use a "
            "longer recording"
        )
    u_tr, y_tr = u_t[:, :n_train], y_t[:, :n_train]

    # The logger is closed, even on an error, before the folder is swapped in or removed.
    with (
        RunDir(out_dir, overwrite=overwrite, run_files=RUN_FILES) as run,
        _logger(run.tmp, tensorboard) as logger,
    ):
        model, history, u_t, y_t, signals, result = _fit_and_score(
            u_t, y_t, n_train, name, settings, baselines, profile, extra, logger
        )
        if beside is not None:
            result["beside"] = _beside(u_t, y_t, n_train, beside, settings.get("progress"))
        result = {"run_id": run.run_id, **result}
        model.signals = signal_names  # the columns evaluate/simulate read new files by
        figures = {}
        if plots or logger is not None:
            names = {"inputs": input_names, "output": output_name}
            figures = _figures(
                model,
                history,
                u_t,
                y_t,
                signals,
                n_train,
                names,
                extra,
                result.get("alpha_profile"),
            )
        result = _write_run(run.tmp, run.run_id, model, history, result, figures if plots else {})
        if logger is not None:
            _log_summary(logger, model, history, u_tr, y_tr, figures, result, settings)
    return result


Recording = tuple[Tensor, Tensor]


def run_recordings(
    train: Sequence[Recording],
    out_dir: str | os.PathLike,
    *,
    name: str,
    names: Sequence[str] | None = None,
    validation: Recording | None = None,
    test: Recording | None = None,
    validation_name: str = "validation",
    test_name: str = "test",
    settings: dict[str, Any] | None = None,
    tensorboard: bool = False,
    plots: bool = True,
    overwrite: bool = True,
    signal_names: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> dict | None:
    """Fit on several whole recordings, each its own experiment, and score each one.

    The model is fitted on ``train`` (:func:`torchfuzzy.identify` with a list of recordings;
    each holds out the tail of its own rows for the choices). ``validation`` is logged during
    the fit (monitoring only) and scored; ``test`` is only scored. Each recording is scored on
    its samples ``k >= max_lag``: one step ahead, and run free from its first ``max_lag``
    measured samples (its own past only: no recording is glued to another).

    Under ``torchrun`` (``torch.distributed`` initialised with several processes) each process
    passes its share of ``train`` (:func:`torchfuzzy.distributed.shard`); the fit is one
    distributed fit, rank 0 scores every recording's metrics (gathered) and writes the run, and
    the other ranks return ``None``.

    Returns:
        The ``metrics.json`` dictionary, written like :func:`run_experiment`'s (strict JSON,
        atomically): ``recordings`` holds each recording's metrics (``train``, ``validation``,
        ``test``: lists), and ``train``/``validation``/``test`` the pooled ones, ``None`` where
        there is no such recording. Pooled fit % is 100·(1 − ‖e‖/‖y − ȳ‖) over every scored
        sample of the part, e and y concatenated.

    Raises:
        ValueError: as :func:`torchfuzzy.identify`, naming the recording.
        FileExistsError, BlockingIOError: as :func:`run_experiment`.

    Files:
        ``metrics.json``, ``history.json``, ``model.pt``, ``rules.md``, ``rules.csv`` and, with
        ``plots``, ``alpha.png``.
    """
    settings = dict(settings or {})
    parts = {"train": list(train), "validation": [validation] if validation else [],
             "test": [test] if test else []}
    labels = {
        "train": list(names) if names is not None else [f"train {i}" for i in range(len(train))],
        "validation": [validation_name],
        "test": [test_name],
    }
    # Under torchrun each process brings its share of the training recordings (and names);
    # rank 0 alone holds the run folder, logs, scores validation and test, and writes.
    group = group_of(None)
    lead = group is None or dist.get_rank(group) == 0
    run_dir = RunDir(out_dir, overwrite=overwrite, run_files=RUN_FILES) if lead else None
    with (
        run_dir or contextlib.nullcontext(),
        _logger(run_dir.tmp if run_dir else None, tensorboard and lead) as logger,
    ):
        started = time.perf_counter()
        model, history = identify(
            parts["train"], validation=parts["validation"] or None, logger=logger, **settings
        )
        fit_seconds = time.perf_counter() - started
        model.signals = signal_names
        scored = {
            part: [(label, *_score_recording(model, u, y, label))
                   for label, (u, y) in zip(labels[part], recordings)]
            for part, recordings in parts.items()
        }
        with sharded(group):  # every process's training recordings, in rank order
            scored["train"] = gather_list(scored["train"])
        if not lead:
            return None
        result: dict[str, Any] = {
            "run_id": run_dir.run_id,
            "name": name,
            **_model_summary(model, fit_seconds),
            "recordings": {},
        }
        for part, items in scored.items():
            result["recordings"][part] = [
                {"name": label, "n_samples": n, **metrics} for label, metrics, n, _ in items
            ]
            result[part] = _pooled([pieces for *_, pieces in items]) if items else None
        result.update(_fit_details(model, history, settings), **(extra or {}))
        figures = {}
        if plots:
            from .plots import plot_alpha

            figures["alpha"] = plot_alpha(
                history.records,
                kept_alpha=float(model.output_alpha.detach()),
                alpha_ci95=(history.alpha_uncertainty or {}).get("ci95"),
            )
        result = _write_run(run_dir.tmp, run_dir.run_id, model, history, result, figures)
        if logger is not None:
            logger.close()
    return result


@torch.no_grad()
def _score_recording(
    model: FractionalTSModel, u: Tensor, y: Tensor, label: str
) -> tuple[dict, int, dict]:
    """Metrics of one whole recording on its samples ``k >= max_lag`` (the free run warmed up
    by the first ``max_lag``), its length, and ``(y, ŷ)`` of each mode for pooling (``ŷ``
    ``None`` where the free run diverges)."""
    like = {"dtype": model.dtype, "device": model.device}
    u, y = (t.to(**like) for t in as_io(u, y))
    k0 = model.max_lag
    if y.shape[1] <= k0:
        raise ValueError(
            f"{label} has {y.shape[1]} samples and cannot be scored: the model needs {k0} "
            "samples of warm-up and at least one more"
        )
    y_pred = model(u, y)
    sim, y_sim = _simulate_report(model, u[:, k0:], y[:, k0:], u[:, :k0], y[:, :k0])
    metrics = {"prediction": report(y[:, k0:], y_pred), "simulation": sim}
    pieces = {"prediction": (y[:, k0:], y_pred), "simulation": (y[:, k0:], y_sim)}
    return metrics, y.shape[1], pieces


def _pooled(pieces: list[dict]) -> dict:
    """Each mode's metrics over every recording's scored samples, concatenated."""
    out = {}
    for mode in ("prediction", "simulation"):
        ys = [p[mode][0].reshape(-1) for p in pieces]
        hats = [p[mode][1] for p in pieces]
        if any(h is None for h in hats):
            out[mode] = {"diverged": True, "mse": None, "rmse": None, "fit": None,
                         "error_range": None, "reason": "a recording's free run diverges"}
            continue
        out[mode] = report(torch.cat(ys), torch.cat([h.reshape(-1) for h in hats]))
        if mode == "simulation":
            out[mode]["diverged"] = False
    return out


def _fit_and_score(u_t, y_t, n_train, name, settings, baselines, profile, extra, logger) -> tuple:
    """Fit on the training part; the model, its history, the data in its dtype, the signals
    and the metrics dictionary."""
    T = u_t.shape[1]
    u_tr, y_tr = u_t[:, :n_train], y_t[:, :n_train]
    started = time.perf_counter()
    model, history = identify(u_tr, y_tr, logger=logger, **settings)
    fit_seconds = time.perf_counter() - started
    u_t = u_t.to(dtype=model.dtype, device=model.device)
    y_t = y_t.to(dtype=model.dtype, device=model.device)
    metrics, signals = evaluate(model, u_t, y_t, n_train)

    result: dict[str, Any] = {
        "name": name,
        **_model_summary(model, fit_seconds),
        **metrics,
        "n_train": n_train,
        "n_test": T - n_train,
        **_fit_details(model, history, settings),
        **(extra or {}),
    }
    if baselines:
        result["baselines"] = _baselines(model, u_tr, y_tr, u_t, y_t, n_train, settings)
    if profile is not None:
        result["alpha_profile"] = alpha_profile(
            model,
            u_t[:, :n_train],
            y_t[:, :n_train],
            profile,
            holdout=settings.get("holdout", 0.25),
            ridge=settings.get("ridge", 1e-8),
        )
    return model, history, u_t, y_t, signals, result


def _beside(
    u: Tensor, y: Tensor, n_train: int, settings: dict[str, Any], progress: bool | None
) -> dict[str, Any]:
    """A second fit of the training part with ``settings``, scored like the first: what it
    chose, and its metrics."""
    if progress is None:
        progress = bool(getattr(sys.stderr, "isatty", bool)())
    if progress:
        print("beside: identify with " + (f"{settings}" if settings else "its defaults"),
              file=sys.stderr)
    started = time.perf_counter()
    model, _ = identify(u[:, :n_train], y[:, :n_train], **{"progress": progress, **settings})
    fit_seconds = time.perf_counter() - started
    metrics, _ = evaluate(model, u, y, n_train)
    return {
        "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in settings.items()},
        **_model_summary(model, fit_seconds),
        "structure": {
            "na": model.na,
            "nb": list(model.nb),
            "nk": list(model.nk),
            "bias": model.bias,
            "input_features": None if model.features is None else model.features.basis,
            "output_products": model.output_products,
            "input_products": model.input_products,
        },
        **metrics,
    }


def _model_summary(model: FractionalTSModel, fit_seconds: float) -> dict[str, Any]:
    return {
        # with separate orders, "alpha" is the output's and "orders" gives (α_y, α_u1, …)
        "alpha": float(model.output_alpha.detach()),
        **({"orders": model.alpha.detach().tolist()} if model.separate_orders else {}),
        "n_rules": int(model.n_rules),
        "n_parameters": count_parameters(model),
        "fit_seconds": fit_seconds,
    }


def _fit_details(model: FractionalTSModel, history: FitHistory, settings: dict) -> dict[str, Any]:
    """How the fit went and what it chose (``metrics.json``)."""
    return {
        "stop_reasons": history.stop_reasons,
        "rule_search": [
            {k: v for k, v in r.items() if k in ("n_clusters", "score", "objective", "collapsed")}
            for r in history.rule_search
        ],
        "collapse": history.collapse,
        "structure": {
            "na": model.na,
            "nb": list(model.nb),
            "nk": list(model.nk),
            # the φ columns that schedule the rules, and what antecedent="auto" compared
            "antecedent": [model.regressor_names[i] for i in model.antecedent],
            "antecedent_search": history.antecedents,
            "output_products": model.output_products,
            "input_products": model.input_products,
            "separate_orders": model.separate_orders,
            "operating_point": {
                "u0": model.u_offset.tolist(),
                "y0": float(model.y_offset[0]),
            },
            "search": history.structure,
        },
        "guard": history.guard,
        # how closely the training data determine α̂ (standard error, 95 % interval)
        "alpha_uncertainty": history.alpha_uncertainty,
        "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in settings.items()},
        "machine": _machine(),
    }


def _logger(out: Path, tensorboard: bool) -> Any:
    if not tensorboard:
        return contextlib.nullcontext()
    from .monitoring import TensorBoardLogger

    return TensorBoardLogger(out / "tensorboard")


def _write_run(
    out: Path, run_id: str, model, history: FitHistory, result: dict, figures: dict
) -> dict:
    """Every file of the run; ``metrics.json`` last, with the SHA-256 of the others."""
    from .plots import save_figure

    rules = model.rules()
    write_text_atomic(out / "rules.md", rules.to_markdown())
    write_text_atomic(out / "rules.csv", rules.to_csv())
    model.save(out / "model.pt")
    write_json_atomic(out / "history.json", {"run_id": run_id, **history.to_dict()}, indent=1)
    for fname, fig in figures.items():
        save_figure(fig, out / f"{fname}.png", metadata={"Comment": f"torchfuzzy run {run_id}"})
    files = sorted(p.name for p in out.iterdir() if p.is_file())
    result["files"] = {f: hashlib.sha256((out / f).read_bytes()).hexdigest() for f in files}
    return write_json_atomic(out / "metrics.json", result)


def _figures(
    model, history: FitHistory, u, y, signals, n_train, names, extra, profile=None
) -> dict:
    from .plots import plot_alpha, plot_fit, plot_io

    output = names["output"] or "y"
    # The recording's time column (the CLI records it), when evenly sampled: the figures' axis.
    data = (extra or {}).get("data")
    t = data.get("time") if isinstance(data, dict) else None  # scripts may record a path
    time = None
    if t and t.get("sampling_time"):
        time = (t["start"], t["sampling_time"], t["name"])
    fits = {
        name: plot_fit(
            y[0, :, 0],
            signals[name][0, :, 0],
            split=n_train,
            warmup=model.max_lag,  # the measured past: no estimate there
            output_name=output,
            title=title,
            label=label,
            time=time,
        )
        for name, title, label in (
            ("prediction", "Actual and one-step predicted output", "one-step prediction"),
            ("simulation", "Actual and simulated output (free run)", "simulation"),
        )
    }
    return {
        "io": plot_io(
            u[0],
            y[0],
            input_names=names["inputs"],
            output_names=[output],
            split=n_train,
            time=time,
        ),
        **fits,
        "alpha": plot_alpha(
            history.records,
            true_alpha=(extra or {}).get("true_alpha"),
            kept_alpha=float(model.output_alpha.detach()),
            profile=profile,
            alpha_ci95=(history.alpha_uncertainty or {}).get("ci95"),
        ),
    }


def _log_summary(logger, model, history, u_tr, y_tr, figures, result, settings) -> None:
    step = len(history.records)
    with torch.no_grad():
        _, mu, _ = model.design(u_tr, y_tr)
    logger.histogram("memberships", mu, step)
    logger.histogram("consequents/theta", model.consequent.theta.detach(), step)
    logger.histogram("widths", model.scheduler.widths.detach(), step)
    for fname, fig in figures.items():
        logger.figure(f"figures/{fname}", fig, step)
    logger.text("rules", model.rules().to_markdown(), step)
    hparams = {
        k: (str(v) if isinstance(v, (list, tuple, dict)) or v is None else v)
        for k, v in settings.items()
    }
    final = {"hparam/alpha": result["alpha"], "hparam/n_rules": float(result["n_rules"])}
    se = (result.get("alpha_uncertainty") or {}).get("se")
    final["hparam/alpha_se"] = math.nan if se is None else se
    for part in ("train", "test"):
        for mode in ("prediction", "simulation"):
            fit = result[part][mode]["fit"]
            final[f"hparam/fit_{part}_{mode}"] = math.nan if fit is None else fit
    logger.hparams(hparams, final)
    logger.close()


def format_summary(result: dict) -> str:
    """A short plain-text table of a ``metrics.json`` result and its baselines."""

    def cell(block: dict, part: str, mode: str, key: str) -> str:
        if block.get(part) is None:  # a fit on several recordings without a test recording
            return "n/a"
        value = block[part][mode].get(key)
        if value is None:  # a diverged free run, or a metric beyond float64 (see its reason)
            return "diverged" if block[part][mode].get("diverged") else "n/a"
        return f"{value:.2f}" if key == "fit" else f"{value:.4g}"

    rows = [("fuzzy model", result)]
    if result.get("beside") is not None:  # the defaults (iterations capped at most) or other
        defaults = set(result["beside"]["settings"]) <= set(QUICK_SETTINGS)
        rows.append(("default identify" if defaults else "beside", result["beside"]))
    rows += [(name.replace("_", " "), b) for name, b in result.get("baselines", {}).items()]
    header = (
        f"{'model':<16} {'alpha':>7} {'rules':>5} {'params':>6} | "
        f"{'fit% pred tr':>12} {'te':>7} | {'fit% sim tr':>11} {'te':>8} | {'MSE pred te':>11}"
    )
    lines = [header, "-" * len(header)]
    for label, block in rows:
        lines.append(
            f"{label:<16} {block['alpha']:>7.4f} {block['n_rules']:>5} "
            f"{block['n_parameters']:>6} | "
            f"{cell(block, 'train', 'prediction', 'fit'):>12} "
            f"{cell(block, 'test', 'prediction', 'fit'):>7} | "
            f"{cell(block, 'train', 'simulation', 'fit'):>11} "
            f"{cell(block, 'test', 'simulation', 'fit'):>8} | "
            f"{cell(block, 'test', 'prediction', 'mse'):>11}"
        )
    return "\n".join(lines)


# The paper's settings: α0 = 0.5, the rule count chosen by SKFCM on the one-step error, no
# operating point, no constant term and no input features (φ holds Δ^α of the raw inputs).
# The academic example (section 4.1, SPEC §5.1) has φ = [Δy(k-1..3), Δu(k-1..3)].
PAPER_SETTINGS: dict[str, Any] = {
    "nk": 1,
    "rules": "auto",
    "alpha0": 0.5,
    "rule_score": "one_step",
    "offset": "none",
    "bias": False,
    "antecedent": None,
    "guard": False,
    "input_features": "none",  # the paper's φ
    "output_products": False,  # and its linear consequents
    "input_products": False,
}
ACADEMIC_SETTINGS: dict[str, Any] = {"na": 3, "nb": 3, **PAPER_SETTINGS}
QUICK_SETTINGS: dict[str, Any] = {"max_iter": 2, "sim_max_iter": 1, "max_rules": 4}


def run_academic(
    out_dir: str | os.PathLike,
    *,
    seed: int = 1,
    n: int = 1000,
    noise_var: float = 0.01,
    square_input: bool = False,
    square: str = "inside",
    input_features: str = "none",
    quick: bool = False,
    tensorboard: bool = False,
    progress: bool | None = None,
    plots: bool = True,
    overwrite: bool = True,
    default_beside: bool = False,
) -> dict:
    """The academic example end to end: generate, split 50/50, fit, evaluate, write.

    Args:
        out_dir: where ``metrics.json`` and the rest go.
        seed, n, noise_var: the data generator's settings.
        square_input: also feed u² as a second input channel, so that φ contains the
            Δ^α[u²] lags of the true system (an extension beyond the paper's φ).
        square: the reading of the paper's u² term (:func:`~torchfuzzy.academic_example`):
            ``"inside"`` Δ^α[u²] or ``"outside"`` (Δ^α u)².
        input_features: the ``identify`` setting (``"poly"``: u, u², u³ before Δ^α, the
            library's way to the Δ^α[u²] terms); the paper's pipeline otherwise.
        quick: tiny iteration counts (smoke tests).
        tensorboard, progress, plots, overwrite: as in :func:`run_experiment`.
        default_beside: also fit with ``identify``'s defaults (on the paper's regressor input
            u, whatever ``square_input`` says) and report it beside (``metrics.json["beside"]``).
    """
    from .datasets import academic_example

    u, y, _ = academic_example(n, seed=seed, noise_var=noise_var, square=square)
    inputs = torch.stack([u, u * u], dim=-1) if square_input else u
    settings = {
        **ACADEMIC_SETTINGS,
        "input_features": input_features,
        "progress": progress,
        **(QUICK_SETTINGS if quick else {}),
    }
    name = "academic_example" + ("_u_and_u2" if square_input else "")
    name += "" if square == "inside" else "_square_outside"
    name += "" if input_features == "none" else f"_{input_features}_features"
    if default_beside and square_input:
        raise ValueError(
            "default_beside fits the defaults on the paper's input u; with square_input the "
            "main fit has u and u² as inputs: run the two separately"
        )
    return run_experiment(
        inputs,
        y,
        out_dir,
        name=name,
        settings=settings,
        beside=({**(QUICK_SETTINGS if quick else {})} if default_beside else None),
        tensorboard=tensorboard,
        plots=plots,
        input_names=["u", "u²"] if square_input else ["u"],
        output_name="y",
        overwrite=overwrite,
        profile=[round(0.05 * i, 2) for i in range(1, 29)],
        extra={
            "true_alpha": 0.6,
            "data": {
                "n": n,
                "seed": seed,
                "noise_var": noise_var,
                "square_input": square_input,
                "square": square,
            },
        },
    )
