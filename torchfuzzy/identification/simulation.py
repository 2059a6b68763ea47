"""The simulation stage: α, widths and θ refined on the free-run error, backpropagated through
the simulation (one-step J is biased by output noise; the output error is not, SPEC §4)."""

from __future__ import annotations

import warnings

import torch
from torch import Tensor

from .objective import DIVERGED_AT_START, FreeRunResidual, Objective, nonlinear_names
from .run import Run, TrainingData
from .solvers import optimise

__all__ = ["simulation_stage", "windows"]


def windows(u: Tensor, y: Tensor, k0: int, n_fit: int, width: int) -> tuple[Tensor, ...]:
    """Overlapping free-run windows inside the fitted rows, each with its whole measured past as
    warm-up (zero-padded in front to one length, which is the GL zero history), so the batch of
    short runs keeps the long memory exactly.

    Shape:
        returns ``(u_win, y_win, u_warm, y_warm)``, each ``(batch · n_windows, ·, channels)``.
    """
    last = k0 + n_fit - width
    starts = list(range(k0, last + 1, max(1, width // 2))) or [k0]
    if starts[-1] != last and last > k0:
        starts.append(last)
    width = min(width, n_fit)
    T0 = starts[-1]
    pieces: list[list[Tensor]] = [[], [], [], []]
    for b in range(u.shape[0]):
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
    full = (u[:, k0:], y[:, k0:], u[:, :k0], y[:, :k0])
    residual = FreeRunResidual(m)
    with torch.no_grad():
        if not bool(torch.isfinite(residual(*full)).all()):
            warnings.warn(
                "the prediction-stage model diverges in free run on the training data; "
                "the simulation refinement is skipped",
                RuntimeWarning,
                stacklevel=3,
            )
            return DIVERGED_AT_START
    if s.sim_window is None or s.sim_window >= n_fit:
        objective = Objective(residual, full, slice(0, n_fit), full, slice(n_fit, None))
    else:
        wins = windows(u, y, k0, n_fit, s.sim_window)
        objective = Objective(residual, wins, slice(None), full, slice(n_fit, None))
    names = [
        f"model.{n}"
        for n in (*nonlinear_names(s.learn_alpha, s.learn_centers), "consequent.theta")
    ]
    return optimise(run, "simulation", s.sim_solver, objective, names, s.sim_max_iter, stage_state)
