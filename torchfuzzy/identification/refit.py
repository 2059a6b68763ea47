"""The refit stage (``refit=True``): α, widths and θ on the free-run error of every training row.

Every stage before it moves the parameters on the fitted rows and keeps the iterate with the
best held-out cost, and the structure search profiles α on the held-out tail: on a quarter of
the training rows. That protects the choices (the held-out tail is what refuses a larger rule
base or a stage that overfits) but leaves α where that tail put it: on a fractional FIR with a
known structure α̂ spread 2.3 times as wide as the least-squares estimate on all rows
(BENCHMARKS.md). Once every choice is made, this stage minimises the output error over all of
the training rows, fitted and held out, until Levenberg–Marquardt converges: the output-error
estimate, whose spread the standard error of :mod:`.uncertainty` describes.

Nothing is held out from it, so nothing can tell whether it generalises: it is off by default
(on the DaISy recordings it cost the robot arm 1.0 points of test fit and the heating system
0.5, and gained pH 3.2: ``runs/bench_rep3_se``, BENCHMARKS.md), for a user who knows the
structure and wants the order. The guard cannot judge it (it fits the guard's rows and moves α
off their optimum by design: on the fractional FIR the guard reverted it on every seed tried,
so it is not guarded, ``Stage.guarded``), and it refuses itself where it leaves a local model
unstable (the heating system's, refitted for 50 iterations without that check: a slow unstable
mode, 98.8 % on the training rows and −361 % on the test part). Where the guard returns the
one-rule reference instead of the rule base, that reference is returned as it is.

On long recordings (``simulation.is_long``) it fits the windows of :mod:`.simulation`, spread
over every training row.
"""

from __future__ import annotations

import torch

from ..distributed import all_any, all_int
from .guard import local_models_stable
from .objective import (
    DIVERGED_AT_START,
    FreeRunResidual,
    Objective,
    Packer,
    free_run_names,
)
from .run import Run, TrainingData
from .simulation import (
    AUTO_MAX_WINDOWS,
    WindowedResidual,
    auto_window,
    whole_runs,
    window_starts,
)
from .solvers import optimise

__all__ = ["UNSTABLE", "refit_stage"]

# Why the stage's result was refused (FitHistory.stop_reasons["refit"]).
UNSTABLE = "unstable_local_model"


def refit_stage(run: Run, data: TrainingData, stage_state: dict | None) -> str:
    """Run the stage on ``data`` (resuming from ``stage_state``); returns its stop reason, or
    ``UNSTABLE`` where its result was refused and the model left as it came."""
    m, s = run.model, run.s
    objective = _objective(run, data)
    with torch.no_grad():
        start = objective.residual(*objective.fit_args)
    if all_any(not bool(torch.isfinite(start).all()), like=start):
        return DIVERGED_AT_START
    names = free_run_names(s.learn_alpha, s.learn_centers)
    packer = Packer(objective.residual, names)
    # where a refusal returns to: the parameters the stage started from, kept in its
    # checkpoints, so that a resumed refit is refused to the same model
    start_params = packer.flat() if stage_state is None else stage_state["carry"]["start"]
    reason = optimise(run, "refit", s.sim_solver, objective, names, s.sim_max_iter, stage_state,
                      carry={"start": start_params.cpu()})
    if not local_models_stable(m):
        packer.load(start_params.to(packer.flat()))
        return UNSTABLE
    return reason


def _objective(run: Run, data: TrainingData) -> Objective:
    """The free-run residual of every real training row, fitted and scored alike: one run per
    recording, or windows spread over all of its rows on long data."""
    m, s = run.model, run.s
    k0 = m.max_lag
    width = auto_window(s, data)
    shortest = all_int(min(data.lengths) - k0, "min", like=data.y)  # alike on every process
    if width is None or width >= shortest:
        args = whole_runs(data.u, data.y, data.lengths, k0)
        return Objective(FreeRunResidual(m), args, data.real, args, data.real)
    most = AUTO_MAX_WINDOWS if s.sim_window == "auto" else None
    windows = [
        (b, t)
        for b, n in enumerate(data.lengths)
        for t in window_starts(k0, n, width, None if most is None else 2 * most)
    ]
    args = (data.u, data.y, windows, width)
    rows = slice(None)
    return Objective(WindowedResidual(m), args, rows, args, rows)

