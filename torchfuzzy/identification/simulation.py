"""The simulation stage: α, widths and θ refined on the free-run error, backpropagated through
the simulation (one-step J is biased by output noise; the output error is not, SPEC §4)."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import torch
from torch import Tensor

from ..distributed import all_any, all_int
from .objective import DIVERGED_AT_START, FreeRunResidual, Objective, nonlinear_names
from .run import Run, TrainingData
from .solvers import optimise

__all__ = ["simulation_stage", "windows"]


def windows(
    u: Tensor, y: Tensor, k0: int, n_fit: int | Sequence[int], width: int
) -> tuple[Tensor, ...]:
    """Overlapping free-run windows inside the fitted rows (``n_fit``: of every experiment, or
    one count per experiment), each with its whole measured past as warm-up (zero-padded in
    front to one length, which is the GL zero history), so the batch of short runs keeps the
    long memory exactly.

    Shape:
        returns ``(u_win, y_win, u_warm, y_warm)``, each ``(Σ_b n_windows(b), ·, channels)``.
    """
    n_fit = [n_fit] * u.shape[0] if isinstance(n_fit, int) else list(n_fit)
    width = min(width, all_int(min(n_fit), "min", like=y))  # alike on every process

    def starts_of(n: int) -> list[int]:
        last = k0 + n - width
        starts = list(range(k0, last + 1, max(1, width // 2))) or [k0]
        if starts[-1] != last and last > k0:
            starts.append(last)
        return starts

    per_experiment = [starts_of(n) for n in n_fit]
    T0 = max(starts[-1] for starts in per_experiment)
    pieces: list[list[Tensor]] = [[], [], [], []]
    for b, starts in enumerate(per_experiment):
        for t in starts:
            pad = T0 - t
            pieces[0].append(u[b, t : t + width])
            pieces[1].append(y[b, t : t + width])
            pieces[2].append(torch.nn.functional.pad(u[b, :t], (0, 0, pad, 0)))
            pieces[3].append(torch.nn.functional.pad(y[b, :t], (0, 0, pad, 0)))
    return tuple(torch.stack(p) for p in pieces)


def simulation_stage(run: Run, data: TrainingData, stage_state: dict | None) -> str:
    """Run the stage on ``data`` (resuming from ``stage_state``); returns its stop reason.

    Skipped, with a warning, when the model from the earlier stages already diverges in free
    run on the training data.
    """
    m, s = run.model, run.s
    u, y, n_fit = data.u, data.y, data.n_fit
    k0 = m.max_lag
    steps = tuple(n - k0 for n in data.lengths)  # each run stops at its recording's end
    full = (u[:, k0:], y[:, k0:], u[:, :k0], y[:, :k0], None if len(set(steps)) == 1 else steps)
    residual = FreeRunResidual(m)
    with torch.no_grad():
        if all_any(not bool(torch.isfinite(residual(*full)).all()), like=y):
            warnings.warn(
                "the prediction-stage model diverges in free run on the training data; "
                "the simulation refinement is skipped",
                RuntimeWarning,
                stacklevel=3,
            )
            return DIVERGED_AT_START
    if s.sim_window is None or s.sim_window >= all_int(max(n_fit), "max", like=y):
        objective = Objective(residual, full, data.fit, full, data.held)
    else:
        wins = windows(u, y, k0, n_fit, s.sim_window)
        objective = Objective(residual, wins, slice(None), full, data.held)
    names = [
        f"model.{n}"
        for n in (*nonlinear_names(s.learn_alpha, s.learn_centers), "consequent.theta")
    ]
    return optimise(run, "simulation", s.sim_solver, objective, names, s.sim_max_iter, stage_state)
