"""The separate-orders stage (``separate_orders=True``): an order for the output and one per input.

The paper's model, and every stage before this one, shares one commensurate order α by all of
φ's channels. A plant whose output and inputs are differenced to different orders (FOMCON's
non-commensurate models: Δ^{α_y} y and Δ^{α_j} u_j) can only be approached by a compromise α.
Once every choice is made, this stage gives each channel its own order, each starting at the
fitted α (:meth:`~torchfuzzy.FractionalTSModel.split_orders`: the same model), and refines
them, the widths and θ on the free-run error of the fitted rows, as the simulation stage does.
It keeps the separate orders only where that lowers the held-out free-run error by
``SEPARATE_MARGIN`` (the margin a larger rule base must beat) and leaves every local model
stable; otherwise the model returns, unchanged, to its commensurate order.

It judges itself: the guard's snapshot of the model, taken before a stage, has one order, so
the stage is not guarded (``Stage.guarded``) and makes the guard's comparison on its own.
Off by default. On the benchmark (``runs/bench_separate``, BENCHMARKS.md) it was kept only on the
robot arm (α_u 0.045 beside α_y 0.008), whose test fit fell from 96.9 to 96.0 %; everywhere else
it was refused and the model is the default's to the last digit. It recovers both orders of a
plant with a strong output feedback at its own structure (tests/identification/test_separate.py);
where the feedback is weak the held-out free run barely sees the output's order (ad hoc: a
Hammerstein with a = (-0.35, 0.1), α_y = 0.3, α_u = 0.7, its held-out RMSE within 0.1 % for
every α_y from 0.2 to 1), and the commensurate α settles near the input's.
"""

from __future__ import annotations

import torch

from ..distributed import all_any
from .guard import local_models_stable
from .objective import DIVERGED_AT_START, Packer, free_run_names
from .rules import GROWTH_MARGIN
from .run import Run, TrainingData
from .simulation import RETRY_DAMPING, free_run_objective
from .solvers import optimise

__all__ = ["NOT_BETTER", "SEPARATE_MARGIN", "UNSTABLE", "separate_orders_stage"]

# The separate orders must lower the commensurate model's held-out free-run error by this
# fraction: they add n_inputs parameters, as a larger rule base adds its rules'.
SEPARATE_MARGIN = GROWTH_MARGIN
# Why the stage's result was refused (FitHistory.stop_reasons["separate_orders"]).
NOT_BETTER = "commensurate_kept"
UNSTABLE = "unstable_local_model"


def separate_orders_stage(run: Run, data: TrainingData, stage_state: dict | None) -> str:
    """Run the stage on ``data`` (resuming from ``stage_state``); returns its stop reason, or
    why the separate orders were refused and the model left as it came."""
    m, s = run.model, run.s
    if stage_state is None:
        m.split_orders()
    objective = free_run_objective(m, s, data)
    names = free_run_names(s.learn_alpha, s.learn_centers)
    packer = Packer(objective.residual, names)
    if stage_state is None:
        with torch.no_grad():
            start = objective.residual(*objective.fit_args)
        if all_any(not bool(torch.isfinite(start).all()), like=start):
            m.join_orders()
            return DIVERGED_AT_START
        # where a refusal returns to, kept in the stage's checkpoints for a resumed stage
        carry = {"start": packer.flat().cpu(), "holdout": objective.costs()[1]}
    else:
        carry = stage_state["carry"]
    reason = optimise(
        run, "separate_orders", s.sim_solver, objective, names, s.sim_max_iter, stage_state,
        retry_damping=RETRY_DAMPING, carry=carry,
    )
    held = objective.costs()[1]
    refusal = None
    if not held < (1.0 - SEPARATE_MARGIN) * carry["holdout"]:
        refusal = NOT_BETTER
    elif not local_models_stable(m):
        refusal = UNSTABLE
    if refusal is not None:
        packer.load(carry["start"].to(packer.flat()))  # every order at the commensurate α
        m.join_orders()
        return refusal
    return reason
