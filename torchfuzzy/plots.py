"""Figures of the paper: input/output (Figs 3, 6), fit and error (Figs 4, 7, 9), α (Figs 5, 8).

Every function builds a :class:`matplotlib.figure.Figure` directly, with an Agg canvas attached,
and returns it: nothing touches pyplot's global state, so the functions work headless, in threads
and inside TensorBoard logging. Nothing is shown; save with :func:`save_figure` or display the
returned figure in a notebook.

Shape:
    Signals are ``(time,)``, ``(time, channels)`` or ``(1, time, channels)`` (one experiment),
    as tensors (any device, detached here) or numpy arrays. Memberships are ``(time, n_rules)``
    or ``(1, time, n_rules)``. The x axis is the sample index k.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import LogFormatter, MaxNLocator
from torch import Tensor

from ._io import atomic_write

__all__ = ["plot_alpha", "plot_fit", "plot_io", "plot_memberships", "save_figure"]

ArrayLike = Tensor | np.ndarray

_HISTORY_KEYS = ("iteration", "alpha", "cost")


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


class _PowerFormatter(LogFormatter):
    """Log-axis labels in plain text (10⁻², 2×10⁻²) on the ticks matplotlib would label.

    Its default writes them in mathtext, whose parser a process builds on first use; in a cold
    ``torchfuzzy demo`` these tick labels were its only use.
    """

    def __call__(self, x: float, pos: int | None = None) -> str:
        if x <= 0 or not super().__call__(x, pos):
            return ""
        exponent = math.floor(math.log10(x) + 1e-9)
        coefficient = round(x / 10.0**exponent)
        power = f"10{str(exponent).translate(_SUPERSCRIPT)}"
        return power if coefficient == 1 else f"{coefficient}×{power}"


def _log_scale(axis: Any) -> None:
    """A logarithmic y axis labelled by :class:`_PowerFormatter`."""
    axis.set_yscale("log")
    axis.yaxis.set_major_formatter(_PowerFormatter())
    axis.yaxis.set_minor_formatter(_PowerFormatter())


def _new_figure(n_rows: int, *, width: float = 8.0, row_height: float = 2.4) -> Figure:
    fig = Figure(figsize=(width, max(row_height * n_rows, 3.0)), layout="constrained")
    FigureCanvasAgg(fig)  # attaches itself as fig.canvas: savefig and buffer_rgba work headless
    return fig


def _to_numpy(x: object, name: str) -> np.ndarray:
    if isinstance(x, Tensor):
        if x.is_complex():
            raise TypeError(f"{name} must be real, got a complex tensor ({x.dtype})")
        return x.detach().to("cpu", torch.float64).numpy()
    if isinstance(x, np.ndarray):
        if np.iscomplexobj(x):
            raise TypeError(f"{name} must be real, got a complex array ({x.dtype})")
        if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
            raise TypeError(f"{name} must be a numeric array, got dtype {x.dtype}")
        return x.astype(np.float64, copy=False)
    raise TypeError(f"{name} must be a torch.Tensor or a numpy array, got {type(x).__name__}")


def _as_series(x: object, name: str, *, what: str = "channels") -> np.ndarray:
    """One experiment as a ``(time, channels)`` float64 array."""
    a = _to_numpy(x, name)
    if a.ndim == 1:
        a = a[:, None]
    elif a.ndim == 3:
        if a.shape[0] != 1:
            raise ValueError(
                f"{name} must hold one experiment, got shape {a.shape} with batch {a.shape[0]}; "
                f"plot one at a time, e.g. {name}[i]"
            )
        a = a[0]
    elif a.ndim != 2:
        raise ValueError(
            f"{name} must have shape (time,), (time, {what}) or (1, time, {what}), got "
            f"{a.ndim} dimensions {a.shape}"
        )
    if a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{name} is empty (shape {a.shape}): nothing to plot")
    return a


def _check_split(split: int | None, n_time: int) -> int | None:
    if split is None:
        return None
    if isinstance(split, bool) or not isinstance(split, (int, np.integer)):
        raise TypeError(f"split must be an int sample index or None, got {split!r}")
    if not 0 < split < n_time:
        raise ValueError(
            f"split must lie strictly inside the series (0 < split < {n_time}), got {split}"
        )
    return int(split)


def _names(names: Sequence[str] | None, n: int, default: str, arg: str) -> list[str]:
    if names is None:
        return [default] if n == 1 else [f"{default} {i + 1}" for i in range(n)]
    if isinstance(names, str):
        names = [names]
    names = [str(s) for s in names]
    if len(names) != n:
        raise ValueError(f"{arg} must have one name per channel ({n}), got {len(names)}: {names}")
    return names


def _draw_split(ax: Any, split: int | None, axis: _Axis | None = None) -> None:
    if split is not None:
        x = split - 0.5 if axis is None else axis.start + axis.step * (split - 0.5)
        ax.axvline(x, color="0.4", linestyle="--", linewidth=1.0)


class _Axis(NamedTuple):
    """The horizontal axis: sample k, or the recording's time start + step·k."""

    x: np.ndarray
    label: str
    start: float
    step: float


def _time_axis(n: int, time: tuple[float, float, str] | None) -> _Axis:
    if time is None:
        return _Axis(np.arange(n, dtype=float), "k (sample)", 0.0, 1.0)
    try:
        start, step, label = float(time[0]), float(time[1]), str(time[2])
    except (TypeError, ValueError, IndexError):
        raise TypeError(f"time must be (start, step, label), got {time!r}") from None
    if not (math.isfinite(start) and math.isfinite(step) and step > 0):
        raise ValueError(f"time must have a finite start and a positive step, got {time!r}")
    return _Axis(start + step * np.arange(n), label, start, step)


def plot_io(
    u: ArrayLike,
    y: ArrayLike,
    *,
    title: str = "System input and output",
    input_names: Sequence[str] | None = None,
    output_names: Sequence[str] | None = None,
    split: int | None = None,
    time: tuple[float, float, str] | None = None,
) -> Figure:
    """Inputs and output over time, one panel per channel (paper Figs 3 and 6).

    Args:
        u: input ``(time,)``, ``(time, n_inputs)`` or ``(1, time, n_inputs)``.
        y: output of the same length, ``(time,)``, ``(time, n_outputs)`` or
            ``(1, time, n_outputs)``.
        title: figure title.
        input_names: one name per input channel (default ``"u"`` or ``"u 1"``, ``"u 2"``, ...).
        output_names: one name per output channel (default ``"y"``, ...).
        split: optional first test sample; a dashed line is drawn between train and test.
        time: ``(start, step, label)`` of the recording's time column, for the horizontal axis
            (default: the sample index k).

    Returns:
        A figure with ``n_inputs + n_outputs`` axes sharing the x axis (inputs first).

    Raises:
        TypeError: an argument is not a real tensor/array.
        ValueError: wrong dimensions, more than one experiment, lengths differ, the names do not
            match the channels, or ``split`` is outside the series.
    """
    ua = _as_series(u, "u")
    ya = _as_series(y, "y")
    if ua.shape[0] != ya.shape[0]:
        raise ValueError(
            f"u and y must have the same number of samples, got {ua.shape[0]} and {ya.shape[0]}"
        )
    split = _check_split(split, ua.shape[0])
    u_names = _names(input_names, ua.shape[1], "u", "input_names")
    y_names = _names(output_names, ya.shape[1], "y", "output_names")

    n_rows = ua.shape[1] + ya.shape[1]
    fig = _new_figure(n_rows)
    axes = fig.subplots(n_rows, 1, sharex=True, squeeze=False)[:, 0]
    axis = _time_axis(ua.shape[0], time)
    series = [(ua[:, i], n, "C0") for i, n in enumerate(u_names)]
    series += [(ya[:, i], n, "C1") for i, n in enumerate(y_names)]
    for ax, (values, name, color) in zip(axes, series):
        ax.plot(axis.x, values, color=color, linewidth=0.9)
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
        _draw_split(ax, split, axis)
    axes[-1].set_xlabel(axis.label)
    fig.suptitle(title)
    return fig


def _range_text(e: np.ndarray) -> str:
    finite = e[np.isfinite(e)]
    if finite.size == 0:
        return "no finite error"
    text = f"[{finite.min():.3g}, {finite.max():.3g}]"
    if finite.size < e.size:
        text += f" ({e.size - finite.size} non-finite)"
    return text


def _check_warmup(warmup: int, first_test: int) -> int:
    if isinstance(warmup, bool) or not isinstance(warmup, (int, np.integer)):
        raise TypeError(f"warmup must be an int number of samples, got {warmup!r}")
    if not 0 <= warmup < first_test:
        raise ValueError(
            f"warmup must lie in [0, {first_test}) (before the split, or the series' end), "
            f"got {warmup}"
        )
    return int(warmup)


def plot_fit(
    y: ArrayLike,
    y_hat: ArrayLike,
    *,
    title: str = "Actual and estimated output",
    label: str = "estimated",
    split: int | None = None,
    warmup: int = 0,
    output_name: str = "y",
    time: tuple[float, float, str] | None = None,
) -> Figure:
    """Measured and estimated output, and the error y − ŷ with its range (paper Figs 4, 7, 9).

    One estimate per call: make one figure for the one-step prediction and another for the free
    simulation. Non-finite estimates (a diverged simulation) leave gaps and are counted in the
    error panel's title instead of breaking the axes; the legend sits above the data.

    Args:
        y: measured output ``(time,)``, ``(time, 1)`` or ``(1, time, 1)``.
        y_hat: the estimate, same number of samples and a single channel.
        title: figure title.
        label: legend entry of the estimate (e.g. ``"prediction"``, ``"simulation"``).
        split: optional first test sample: a dashed line separates train and test, and the error
            range is given for each part.
        warmup: the first samples, which have no estimate (the model's measured past, NaN in
            ``y_hat``): left out of the error range and of the non-finite count.
        output_name: the output's name, for the axis labels.
        time: ``(start, step, label)`` of the recording's time column, for the horizontal axis
            (default: the sample index k).

    Returns:
        A figure with two axes: ``axes[0]`` actual and estimated (two lines), ``axes[1]`` the
        error (one line; its title holds the error range), sharing the x axis.

    Raises:
        TypeError: an argument is not a real tensor/array.
        ValueError: wrong dimensions, several channels or experiments, lengths differ, or
            ``split`` or ``warmup`` is outside the series.
    """
    ya = _as_series(y, "y")
    yh = _as_series(y_hat, "y_hat")
    for a, name in ((ya, "y"), (yh, "y_hat")):
        if a.shape[1] != 1:
            raise ValueError(
                f"{name} must have a single output channel, got shape {a.shape}; "
                f"plot one channel at a time, e.g. {name}[..., i]"
            )
    if ya.shape[0] != yh.shape[0]:
        raise ValueError(
            f"y and y_hat must have the same number of samples, got {ya.shape[0]} and "
            f"{yh.shape[0]}; pad the estimate's warm-up with NaN to keep the time axis aligned"
        )
    split = _check_split(split, ya.shape[0])
    warmup = _check_warmup(warmup, ya.shape[0] if split is None else split)
    ya, yh = ya[:, 0], yh[:, 0]
    with np.errstate(invalid="ignore", over="ignore"):
        e = ya - yh
    # Matplotlib autoscaling chokes on ±inf; NaN just leaves a gap.
    yh_plot = np.where(np.isfinite(yh), yh, np.nan)
    e_plot = np.where(np.isfinite(e), e, np.nan)

    fig = _new_figure(2)
    ax_fit, ax_err = fig.subplots(2, 1, sharex=True)
    axis = _time_axis(ya.shape[0], time)
    k = axis.x
    ax_fit.plot(k, ya, color="C0", linewidth=1.0, label="actual")
    ax_fit.plot(k, yh_plot, color="C1", linewidth=1.0, linestyle="--", label=label)
    ax_fit.set_ylabel(output_name)
    # Above the panel, right of its title: a legend inside the axes hides the data.
    ax_fit.legend(
        loc="lower right", bbox_to_anchor=(1.0, 1.0), ncols=2, frameon=False, borderaxespad=0.1
    )
    ax_fit.set_title("(a) actual and estimated output", fontsize="medium", loc="left")

    ax_err.plot(k, e_plot, color="C3", linewidth=0.9)
    ax_err.axhline(0.0, color="0.5", linewidth=0.6)
    ax_err.set_ylabel(f"{output_name} − ŷ")
    ax_err.set_xlabel(axis.label)
    if split is None:
        note = f"range {_range_text(e[warmup:])}"
    else:
        note = f"range: train {_range_text(e[warmup:split])}, test {_range_text(e[split:])}"
    ax_err.set_title(f"(b) error, {note}", fontsize="medium", loc="left")
    for ax in (ax_fit, ax_err):
        ax.grid(True, alpha=0.3)
        _draw_split(ax, split, axis)
    fig.suptitle(title)
    return fig


class _History(NamedTuple):
    x: np.ndarray  # iterations, continued across stages
    alpha: np.ndarray
    cost: np.ndarray
    holdout: np.ndarray | None  # held-out J, where every record has one
    stages: list[str | None]


def _history_arrays(history: Sequence[Mapping[str, Any]]) -> _History:
    if isinstance(history, Mapping) or not isinstance(history, Sequence):
        raise TypeError(
            "history must be a list of dicts with 'iteration', 'alpha' and 'cost', "
            f"got {type(history).__name__}"
        )
    if len(history) == 0:
        raise ValueError("history is empty: nothing to plot")
    its, alphas, costs, holdouts, stages = [], [], [], [], []
    for i, rec in enumerate(history):
        if not isinstance(rec, Mapping):
            raise TypeError(f"history[{i}] must be a dict, got {type(rec).__name__}")
        missing = [key for key in _HISTORY_KEYS if key not in rec]
        if missing:
            raise ValueError(
                f"history[{i}] lacks {missing}; each entry needs 'iteration', "
                f"'alpha' and 'cost' (and optionally 'holdout' and 'stage'), got keys {list(rec)}"
            )
        try:
            its.append(float(rec["iteration"]))
            alphas.append(float(rec["alpha"]))
            # history.json holds a J that is not finite as null
            costs.append(math.nan if rec["cost"] is None else float(rec["cost"]))
            hold = rec.get("holdout", math.nan)
            holdouts.append(math.nan if hold is None else float(hold))
        except (TypeError, ValueError, RuntimeError) as err:
            raise ValueError(f"history[{i}] has a non-scalar entry: {err}") from None
        stage = rec.get("stage")
        stages.append(None if stage is None else str(stage))
    # Iteration counters that restart in a later stage continue from where the last one ended.
    x = np.asarray(its)
    offset = 0.0
    for i in range(1, x.size):
        if its[i] + offset <= x[i - 1]:
            offset = x[i - 1] + 1.0 - its[i]
        x[i] = its[i] + offset
    has_holdout = all("holdout" in rec for rec in history)
    return _History(
        x,
        np.asarray(alphas),
        np.asarray(costs),
        np.asarray(holdouts) if has_holdout else None,
        stages,
    )


def _kept_index(h: _History, kept_alpha: float | None) -> int | None:
    """The record of the kept iterate: the one at ``kept_alpha`` (latest first), else the first
    lowest held-out J of the last stage (what identification keeps), else the last record."""
    if kept_alpha is not None:
        close = np.flatnonzero(np.abs(h.alpha - kept_alpha) <= 1e-12 * max(1.0, abs(kept_alpha)))
        return int(close[-1]) if close.size else None
    if h.holdout is None:
        return len(h.x) - 1
    last = [i for i, stage in enumerate(h.stages) if stage == h.stages[-1]]
    hold = h.holdout[last]
    if not np.isfinite(hold).any():
        return last[-1]
    return last[int(np.nanargmin(np.where(np.isfinite(hold), hold, np.nan)))]


def _positive(values: np.ndarray) -> bool:
    finite = values[np.isfinite(values)]
    return bool(finite.size) and bool((finite > 0).all())


def plot_alpha(
    history: Sequence[Mapping[str, Any]],
    *,
    title: str = "Estimated fractional order α",
    true_alpha: float | None = None,
    kept_alpha: float | None = None,
    profile: Sequence[Mapping[str, Any]] | None = None,
    alpha_ci95: Sequence[float] | None = None,
) -> Figure:
    """α over the iterations, with the cost J on a second, logarithmic axis (paper Figs 5, 8),
    and optionally the α profiles below.

    The title gives the kept iterate (a fit returns the iterate with the best held-out J, not
    the last one), marked with a star; J on the training rows is drawn solid and, where the
    records have it, J on the held-out rows dashed.

    Args:
        history: one dict per iteration with ``"iteration"``, ``"alpha"`` and ``"cost"``
            (scalars or 0-d tensors), optionally ``"holdout"`` (held-out J) and ``"stage"``
            (e.g. ``"prediction"``, ``"simulation"``): a dotted line and the stage's name mark
            each change. Iteration counters that restart in a new stage are continued from the
            previous stage.
        title: figure title.
        true_alpha: optional known α (the academic example's 0.6), drawn as a horizontal line.
        kept_alpha: the fitted model's α (``model.alpha.item()``); default: the record with
            the lowest held-out J in the last stage, or the last record without held-out J.
        profile: rows of :func:`~torchfuzzy.identification.alpha_profile` (``"alpha"``,
            ``"holdout"`` one-step J, ``"free_run"`` MSE, ``None`` where it diverged): drawn
            side by side on a third axis, because the one-step minimum is biased by output
            noise and the free-run one is not.
        alpha_ci95: ``(lower, upper)``, the kept α's 95 % interval
            (``history.alpha_uncertainty["ci95"]``), drawn as a band behind the trace.

    Returns:
        A figure with two axes: ``axes[0]`` α (one line, two with ``true_alpha``) and ``axes[1]``
        its twin on the right with J (one line, two with held-out J; log scale when every J is
        positive); with ``profile``, ``axes[2]`` the held-out one-step and free-run costs
        against α.

    Raises:
        TypeError: ``history`` is not a list of dicts.
        ValueError: it is empty, or an entry lacks a key or holds a non-scalar.
    """
    h = _history_arrays(history)
    x, alpha, cost = h.x, h.alpha, h.cost
    fig = _new_figure(1 if profile is None else 2, row_height=3.6)
    ax = fig.subplots() if profile is None else fig.subplots(2, 1)[0]
    ax.plot(x, alpha, color="C0", marker="o", markersize=3, linewidth=1.2, label="α")
    if true_alpha is not None:
        ax.axhline(
            float(true_alpha),
            color="C0",
            linestyle=":",
            linewidth=1.0,
            label=f"true α = {float(true_alpha):g}",
        )
    if alpha_ci95 is not None:
        lo, hi = (float(v) for v in alpha_ci95)
        ax.axhspan(lo, hi, color="C3", alpha=0.12, linewidth=0,
                   label=f"95 % interval of the kept α [{lo:.4g}, {hi:.4g}]")
    ax.set_xlabel("iteration")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("α", color="C0")
    ax.grid(True, alpha=0.3)

    ax_cost = ax.twinx()
    ax_cost.plot(
        x,
        np.where(np.isfinite(cost), cost, np.nan),
        color="C1",
        linewidth=1.0,
        label="J, training rows",
    )
    series = [cost]
    if h.holdout is not None:
        ax_cost.plot(
            x,
            np.where(np.isfinite(h.holdout), h.holdout, np.nan),
            color="C2",
            linestyle="--",
            linewidth=1.0,
            label="J, held-out rows",
        )
        series.append(h.holdout)
    if all(_positive(v) for v in series):
        _log_scale(ax_cost)
    ax_cost.set_ylabel("J (mean squared error)")

    previous = None
    for i, stage in enumerate(h.stages):
        if stage is not None and stage != previous:
            if previous is not None:
                ax.axvline(x[i] - 0.5, color="0.4", linestyle=":", linewidth=1.0)
            ax.text(
                x[i],
                1.0,
                f" {stage}",
                transform=ax.get_xaxis_transform(),
                va="top",
                ha="left",
                fontsize="small",
                color="0.3",
            )
        previous = stage

    kept = _kept_index(h, kept_alpha)
    shown = alpha[kept] if kept_alpha is None else kept_alpha
    if kept is not None:
        ax.scatter(
            [x[kept]], [alpha[kept]], marker="*", s=120, color="C3", zorder=3, label="kept iterate"
        )
        at = f" at iteration {x[kept]:g}: J = {cost[kept]:.4g}"
        if h.holdout is not None:
            at += f", held-out J = {h.holdout[kept]:.4g}"
    else:
        at = " (not an iterate of this history)"
    handles, labels = ax.get_legend_handles_labels()
    handles_cost, labels_cost = ax_cost.get_legend_handles_labels()
    # Below the axes: inside, the legend hides the traces.
    fig.legend(
        handles + handles_cost,
        labels + labels_cost,
        loc="outside lower center",
        ncols=5,
        frameon=False,
        fontsize="small",
    )
    ax.set_title(f"kept α = {shown:.6g}{at}", fontsize="medium")
    if profile is not None:
        _plot_profiles(fig.axes[1], profile, shown, true_alpha)
    fig.suptitle(title)
    return fig


def _plot_profiles(
    ax: Any, profile: Sequence[Mapping[str, Any]], kept: float, true_alpha: float | None
) -> None:
    """The held-out one-step J and free-run MSE against α, each minimum marked."""
    a = np.array([float(r["alpha"]) for r in profile])
    for key, label, colour in (("holdout", "one-step J", "C1"), ("free_run", "free-run MSE", "C2")):
        v = np.array([np.nan if r.get(key) is None else float(r[key]) for r in profile])
        ax.plot(a, v, marker="o", markersize=3, color=colour, label=f"held-out {label}")
        if np.isfinite(v).any():
            i = int(np.nanargmin(v))
            ax.scatter([a[i]], [v[i]], marker="v", s=50, color=colour, zorder=3)
    ax.axvline(float(kept), color="C3", linewidth=1.0, label=f"kept α = {float(kept):.4g}")
    if true_alpha is not None:
        ax.axvline(float(true_alpha), color="C0", linestyle=":", label=f"true α = {true_alpha:g}")
    values = [r.get(k) for r in profile for k in ("holdout", "free_run")]
    if all(v is not None and v > 0 for v in values):
        _log_scale(ax)
    ax.set_xlabel("α (rules fixed, θ re-solved by least squares at each α)")
    ax.set_ylabel("cost (mean squared error)")
    ax.set_title("α profiles: ▼ marks each minimum", fontsize="medium")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="best")


def plot_memberships(
    memberships: ArrayLike,
    *,
    title: str = "Rule memberships",
    rule_names: Sequence[str] | None = None,
    split: int | None = None,
) -> Figure:
    """Membership (or normalised weight) of each rule over time, one line per rule.

    Args:
        memberships: ``(time, n_rules)`` or ``(1, time, n_rules)``.
        title: figure title.
        rule_names: one name per rule (default ``"rule 1"``, ``"rule 2"``, ...).
        split: optional first test sample, drawn as a dashed line.

    Returns:
        A figure with one axes holding ``n_rules`` lines.

    Raises:
        TypeError: not a real tensor/array.
        ValueError: 1-D input (the rule axis would be ambiguous), wrong dimensions, more than
            one experiment, names that do not match the rules, or ``split`` outside the series.
    """
    m = _to_numpy(memberships, "memberships")
    if m.ndim == 1:
        raise ValueError(
            f"memberships must have shape (time, n_rules) or (1, time, n_rules), "
            f"got 1 dimension {m.shape}; for a single rule pass m[:, None]"
        )
    m = _as_series(m, "memberships", what="n_rules")
    split = _check_split(split, m.shape[0])
    n_rules = m.shape[1]
    names = (
        _names(rule_names, n_rules, "rule", "rule_names")
        if rule_names is not None
        else [f"rule {i + 1}" for i in range(n_rules)]
    )

    fig = _new_figure(1, row_height=3.6)
    ax = fig.subplots()
    k = np.arange(m.shape[0])
    for i, name in enumerate(names):
        ax.plot(k, m[:, i], linewidth=0.9, label=name)
    finite = m[np.isfinite(m)]
    if finite.size and finite.min() >= 0.0 and finite.max() <= 1.0:
        ax.set_ylim(-0.02, 1.05)
    ax.set_xlabel("k (sample)")
    ax.set_ylabel("membership")
    ax.grid(True, alpha=0.3)
    _draw_split(ax, split)
    ax.legend(loc="upper right", fontsize="small", ncol=max(1, math.ceil(n_rules / 8)))
    fig.suptitle(title)
    return fig


def save_figure(
    fig: Figure,
    path: str | os.PathLike[str],
    *,
    dpi: int = 150,
    metadata: Mapping[str, str] | None = None,
) -> Path:
    """Write ``fig`` as a PNG, atomically: a temporary file beside ``path``, then a rename.

    A reader never sees a half-written file, and a failure leaves any earlier file in place.
    Parent directories are created. The figure stays open (nothing global is touched).

    Args:
        fig: the figure (any canvas: its own is left in place).
        path: destination, ending in ``.png``.
        dpi: resolution in dots per inch.
        metadata: PNG text chunks (e.g. ``{"Comment": "torchfuzzy run …"}``).

    Returns:
        The path written.

    Raises:
        TypeError: ``fig`` is not a matplotlib Figure.
        ValueError: ``path`` does not end in ``.png`` or ``dpi`` is not positive.
    """
    if not isinstance(fig, Figure):
        raise TypeError(f"fig must be a matplotlib.figure.Figure, got {type(fig).__name__}")
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"save_figure writes PNG; give a path ending in .png, got {str(path)!r}")
    if not dpi > 0:
        raise ValueError(f"dpi must be positive, got {dpi!r}")
    meta = dict(metadata or {})
    # zlib level 3 instead of Pillow's 6: the PNG stays lossless and ~20 % larger, and encoding
    # four figures takes ~0.15 s less, a tenth of a cold `torchfuzzy demo`'s own work.
    png = {"compress_level": 3}
    return atomic_write(
        path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi, metadata=meta, pil_kwargs=png)
    )
