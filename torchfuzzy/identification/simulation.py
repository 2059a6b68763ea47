"""The simulation stage: α, widths and θ refined on the free-run error, backpropagated through
the simulation (one-step J is biased by output noise; the output error is not, SPEC §4).

On long recordings the stage fits many short free runs in lock-step (``sim_window``): each
window of W steps carries the exact long memory of its whole measured past, and costs O(W),
not O(its past) (:func:`window_free_run`). The measured past enters a window's differences
Δ^α ŷ(k) only as the sum r(k) = Σ_{s < t - na} w_{k-s} y(s), known before the run; one unit
sample placed ``na + W`` steps before the window, with r as that window's own GL weights beyond
that lag, adds exactly r(k) to every difference, and no real sample is ever that far from the
step it enters. So the recursion sees a warm-up of 2 na + W samples instead of the whole past.

Shape:
    ``u`` ``(batch, time, n_inputs)``, ``y`` ``(batch, time, 1)``: the training experiments; a
    window is ``(experiment, first simulated sample)``; ŷ ``(windows, W, 1)``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence

import torch
from torch import Tensor, nn

from ..distributed import all_any, all_int
from ..functional import _gl_difference
from ..model import FractionalTSModel
from ..regressors import lag_regressor
from ..simulate import (
    SimulationDivergedError,
    _divergence_bound,
    _gl_weights,
    _out_of_bound,
    _recursion_run,
    _step_terms,
)
from .objective import DIVERGED_AT_START, FreeRunResidual, Objective, free_run_names
from .run import Run, TrainingData
from .settings import AUTO, Settings
from .solvers import optimise

__all__ = [
    "AUTO_MAX_WINDOWS",
    "AUTO_MIN_ROWS",
    "AUTO_WIDTH",
    "WindowedResidual",
    "auto_window",
    "free_run_objective",
    "held_out_windows",
    "is_long",
    "long_held_out",
    "simulation_stage",
    "whole_runs",
    "window_free_run",
    "window_starts",
]

# sim_window="auto": one free run over the training data while every experiment has at most
# AUTO_MIN_ROWS fitted rows (every DaISy recording, the demo); beyond, windows of AUTO_WIDTH
# steps, at most AUTO_MAX_WINDOWS of them over the fitted rows and as many over the held-out
# rows, so that the stage's cost stops growing with the length.
AUTO_MIN_ROWS = 16384
AUTO_WIDTH = 512
AUTO_MAX_WINDOWS = 32
# Steps per block of a window's recursion: its batch (windows × LM's tangents) makes each
# step's flops, not its op count, the cost, so longer blocks than free_run's √N (fewer FFTs of
# the far past) pay; measured on windows of 512 and 1024 steps.
WINDOW_BLOCK = 128

Window = tuple[int, int]

# Where none of the stage's iterates lowers the held-out free-run error, it starts again with
# Levenberg–Marquardt's damping at this (its default start, 1e-2, after two rejected steps):
# LM's first steps, judged by the fitted rows alone, overshoot what the held-out rows bear
# (the pH recording: the fitted cost 0.78 → 0.60 in one step, the held-out one 0.46 → 0.55).
RETRY_DAMPING = 1.0


def auto_window(s: Settings, data: TrainingData) -> int | None:
    """The window length the stage fits on (``None``: one run over the training data)."""
    if s.sim_window == AUTO:
        return AUTO_WIDTH if is_long(data) else None
    return s.sim_window


def window_starts(first: int, stop: int, width: int, most: int | None = None) -> list[int]:
    """First samples of windows of ``width`` steps inside ``[first, stop)``: every
    ``width // 2`` from ``first``, and one that ends at ``stop``; with ``most``, that many of
    them evenly spread (the first and the last kept), a deterministic subsample."""
    last = stop - width
    starts = list(range(first, last + 1, max(1, width // 2))) or [first]
    if starts[-1] != last and last > first:
        starts.append(last)
    if most is not None and len(starts) > most:
        spread = (len(starts) - 1) / max(most - 1, 1)
        starts = [starts[round(i * spread)] for i in range(most)]
    return starts


def window_free_run(
    model: FractionalTSModel,
    u: Tensor,
    y: Tensor,
    windows: Sequence[Window],
    width: int,
    *,
    divergence_factor: float | None = 100.0,
) -> Tensor:
    """Free runs of ``width`` steps from each window's start, each warmed up by the whole
    measured past of its experiment, in lock-step (module docstring).

    The same runs as :func:`~torchfuzzy.simulate.free_run` of ``u[b, t:t+W]`` after
    ``y[b, :t]``, ``u[b, :t]``, to rounding, in O(time log time + windows · W) time and memory;
    differentiable (reverse and forward mode) with respect to the model's parameters.

    Args:
        model: a model with rules.
        u, y: the measured experiments (trusted: checked by the caller).
        windows: ``(experiment, t)`` with ``max_lag <= t`` and ``t + width <= time``.
        width: steps per window, W >= 1.
        divergence_factor: as for ``free_run``.

    Returns:
        ŷ ``(len(windows), width, 1)``.

    Raises:
        SimulationDivergedError: a window's run left the bound or became non-finite.
    """
    scheduler, consequent = model._require_rules()
    k0, na, W = model.max_lag, model.na, width
    device = u.device
    b = torch.tensor([w[0] for w in windows], device=device)[:, None]
    t = torch.tensor([w[1] for w in windows], device=device)[:, None]
    gl = model.gl

    def difference(x: Tensor, alpha: Tensor) -> Tensor:
        return _gl_difference(x, alpha, dim=1, h=gl.h, memory=gl.memory, method=gl.method)

    # The input part of φ: Δ^α of every whole experiment, then each window's rows and lags.
    lifted, rows = model._lift(u), t + torch.arange(-k0, W, device=device)
    du_win = _of_alpha(lambda a: difference(lifted, a)[b, rows], gl.orders_of(slice(1, None)))
    phi_u = lag_regressor(
        du_win.new_zeros(*du_win.shape[:2], 1), du_win, na, model._channel_nb, model._channel_nk
    )[..., na:]
    step_matrix, offset = _step_terms(model, scheduler, consequent, phi_u)
    bound = _divergence_bound(model.y_range, divergence_factor)
    if not na:  # no feedback: each step is its own softmax
        logit, local = offset.split(scheduler.n_rules, dim=-1)
        y_hat = (torch.softmax(logit, dim=-1) * local).sum(-1)
        _raise_if_diverged(y_hat, *bound)
        return y_hat[..., None]
    lead = t + torch.arange(-na, W, device=device)  # the samples whose differences are read
    measured = y[b, lead]  # (n, na + W, 1)
    # r(k): the whole difference minus the part from t - na on (both of measured samples).
    far = _of_alpha(
        lambda a: (difference(y, a)[b, lead] - difference(measured, a))[..., 0],
        model.output_alpha,
    )
    measured = measured[..., 0]
    w = _gl_weights(model, na + W, u.dtype)
    gap = na + W - 1  # zeros between the unit sample and the window's own samples
    weights = torch.cat([w[: gap + 1].expand(len(windows), -1), far], dim=1)
    y_init = torch.cat([y.new_ones(len(windows), 1), y.new_zeros(len(windows), gap),
                        measured[:, :na]], dim=1)
    return _recursion_run(
        offset,
        step_matrix,
        y_init[..., None],
        weights,
        scheduler.n_rules,
        WINDOW_BLOCK,
        bound,
    )


def _of_alpha(fn: Callable[[Tensor], Tensor], alpha: Tensor) -> Tensor:
    """``fn(alpha)``, differentiable in α through one derivative computed once.

    Under ``jacfwd`` every parameter's tangent runs through ``fn``; Δ^α of a whole recording
    would then be one FFT, and one buffer of its length, per tangent. Only α moves it, so its
    derivative is one column, broadcast over the tangents (:class:`_OfAlpha`).

    ``alpha`` is 0-d, or one order per channel ``(C,)`` where ``fn``'s last dimension is those
    C channels and channel c depends on ``alpha[c]`` alone (Δ^α channel by channel): one
    tangent of ones then gives every channel's own derivative at once.
    """
    return _OfAlpha.apply(alpha, fn)[0]


class _OfAlpha(torch.autograd.Function):
    """``(fn(α), ∂fn/∂α)`` for a 0-d α, or per channel (:func:`_of_alpha`); its derivatives
    scale the second output."""

    generate_vmap_rule = True

    @staticmethod
    def forward(alpha, fn):  # type: ignore[override]
        return torch.func.jvp(fn, (alpha,), (torch.ones_like(alpha),))

    @staticmethod
    def setup_context(ctx, inputs, output):  # type: ignore[override]
        ctx.channels = inputs[0].ndim > 0
        ctx.mark_non_differentiable(output[1])
        ctx.save_for_backward(output[1])
        ctx.save_for_forward(output[1])

    @staticmethod
    def backward(ctx, grad, _):  # type: ignore[override]
        (slope,) = ctx.saved_tensors
        per_channel = grad * slope
        if ctx.channels:  # one order per channel: sum over everything but the channels
            return per_channel.reshape(-1, per_channel.shape[-1]).sum(0), None
        return per_channel.sum(), None

    @staticmethod
    def jvp(ctx, tangent, _):  # type: ignore[override]
        (slope,) = ctx.saved_tensors
        return slope * tangent, None


@torch.no_grad()
def _raise_if_diverged(y_hat: Tensor, centre: float, bound: float) -> None:
    bad = _out_of_bound(y_hat, centre, bound)
    if bool(bad.any()):
        window, step = (int(i) for i in bad.nonzero()[0])
        raise SimulationDivergedError(step, window, float(y_hat[window, step]), bound)


class WindowedResidual(nn.Module):
    """Free-run residuals y - ŷ of the windows ``(windows, W)`` (:func:`window_free_run`); a
    trial point that diverges gives an all-inf residual, which every solver rejects."""

    def __init__(self, model: FractionalTSModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, u: Tensor, y: Tensor, windows: Sequence[Window], width: int) -> Tensor:
        b = torch.tensor([w[0] for w in windows], device=y.device)[:, None]
        t = torch.tensor([w[1] for w in windows], device=y.device)[:, None]
        target = y[b, t + torch.arange(width, device=y.device), 0]
        try:
            return target - window_free_run(self.model, u, y, windows, width)[..., 0]
        except SimulationDivergedError:
            return torch.full_like(target, math.inf)


def simulation_stage(run: Run, data: TrainingData, stage_state: dict | None) -> str:
    """Run the stage on ``data`` (resuming from ``stage_state``); returns its stop reason.

    Skipped, with a warning, when the model from the earlier stages already diverges in free
    run on the training data (on its windows, where it fits windows).
    """
    m, s = run.model, run.s
    objective = free_run_objective(m, s, data)
    with torch.no_grad():
        start = objective.residual(*objective.fit_args)
    if all_any(not bool(torch.isfinite(start).all()), like=start):
        warnings.warn(
            "the prediction-stage model diverges in free run on the training data; "
            "the simulation refinement is skipped",
            RuntimeWarning,
            stacklevel=3,
        )
        return DIVERGED_AT_START
    names = free_run_names(s.learn_alpha, s.learn_centers)
    return optimise(
        run, "simulation", s.sim_solver, objective, names, s.sim_max_iter, stage_state,
        retry_damping=RETRY_DAMPING,
    )


def free_run_objective(m: FractionalTSModel, s: Settings, data: TrainingData) -> Objective:
    """The free-run error on the fitted rows, the held-out rows scoring: one run per
    experiment, or windows of ``sim_window`` steps (:func:`auto_window`)."""
    width = auto_window(s, data)
    if width is not None and width >= all_int(max(data.n_fit), "max", like=data.y):  # alike
        width = None
    if width is None:
        full = whole_runs(data.u, data.y, data.lengths, m.max_lag)
        return Objective(FreeRunResidual(m), full, data.fit, full, data.held)
    return _windowed_objective(m, s, data, width)


def whole_runs(u: Tensor, y: Tensor, lengths: Sequence[int], k0: int) -> tuple:
    """The arguments of :class:`FreeRunResidual` for one free run per experiment after its
    first ``k0`` measured samples, each stopping at its recording's end (``lengths``)."""
    steps = tuple(n - k0 for n in lengths)
    return u[:, k0:], y[:, k0:], u[:, :k0], y[:, :k0], None if len(set(steps)) == 1 else steps


def _windowed_objective(
    m: FractionalTSModel, s: Settings, data: TrainingData, width: int
) -> Objective:
    """Windows of ``width`` steps over every experiment's fitted rows, and windows over its
    held-out rows for the held-out cost (``"auto"``: at most ``AUTO_MAX_WINDOWS`` of each)."""
    most = AUTO_MAX_WINDOWS if s.sim_window == AUTO else None
    width = min(width, all_int(min(data.n_fit), "min", like=data.y))  # every process's
    fit = [
        (b, t)
        for b, n in enumerate(data.n_fit)
        for t in window_starts(m.max_lag, m.max_lag + n, width, most)
    ]
    held, held_width = held_out_windows(data, width, most)
    u, y = data.u, data.y
    return Objective(
        WindowedResidual(m), (u, y, fit, width), slice(None), (u, y, held, held_width), slice(None)
    )


def held_out_windows(
    data: TrainingData, width: int, most: int | None
) -> tuple[list[Window], int]:
    """``(windows, W)``: windows of ``width`` steps (fewer where a held-out tail is shorter)
    over every experiment's held-out rows, at most ``most`` per experiment (``None``: all)."""
    spans = list(zip(data.starts, data.lengths))
    shortest = min(stop - first for first, stop in spans)
    width = min(width, all_int(shortest, "min", like=data.y))  # every process's tails
    held = [
        (b, t)
        for b, (first, stop) in enumerate(spans)
        for t in window_starts(first, stop, width, most)
    ]
    return held, width


def long_held_out(data: TrainingData) -> tuple[list[Window], int] | None:
    """The held-out windows that the pipeline's choices are scored on for long data
    (:func:`is_long`): ``AUTO_MAX_WINDOWS`` of ``AUTO_WIDTH`` steps per experiment, as
    ``sim_window="auto"`` scores them; ``None`` for short data (whole tails)."""
    return held_out_windows(data, AUTO_WIDTH, AUTO_MAX_WINDOWS) if is_long(data) else None


def is_long(data: TrainingData) -> bool:
    """Whether the held-out free runs of the pipeline's choices run on windows
    (:func:`long_held_out`) instead of over whole tails: some experiment has more than
    ``AUTO_MIN_ROWS`` fitted rows."""
    return all_int(max(data.n_fit), "max", like=data.y) > AUTO_MIN_ROWS  # alike everywhere
