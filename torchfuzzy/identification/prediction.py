"""The prediction stage: α and the widths (optionally the centres) on the one-step cost J
(paper eqs 21–24), θ by least squares — inside every residual with Levenberg–Marquardt
(variable projection), every ``ls_every`` steps with a torch optimiser."""

from __future__ import annotations

import torch

from ..consequent import _solve_consequents
from .objective import NOTHING_TO_OPTIMISE, Objective, OneStepResidual, nonlinear_names
from .run import Run, TrainingData
from .solvers import SOLVERS, optimise

__all__ = ["prediction_stage"]


def prediction_stage(run: Run, data: TrainingData, stage_state: dict | None) -> str:
    """Run the stage on ``data`` (resuming from ``stage_state``); returns its stop reason."""
    m, s = run.model, run.s
    u, y, fit = data.u, data.y, data.fit
    names = [f"model.{n}" for n in nonlinear_names(s.learn_alpha, s.learn_centers)]
    varpro = SOLVERS[s.solver].variable_projection
    residual = OneStepResidual(m, s.ridge, varpro=varpro, fit=fit)
    if not names:
        return NOTHING_TO_OPTIMISE

    def refit_head() -> None:  # the LS step of the alternating (torch optimiser) scheme
        with torch.no_grad():
            phi, mu, target = m.design(u, y)
            theta = _solve_consequents(
                phi[fit], mu[fit], target[..., 0][fit], ridge=s.ridge, bias=m.bias
            )
            m.consequent.load_solution(theta)

    if not varpro and stage_state is None:
        refit_head()
    args = (u, y)
    objective = Objective(residual, args, fit, args, data.held)
    reason = optimise(
        run,
        "prediction",
        s.solver,
        objective,
        names,
        s.max_iter,
        stage_state,
        refresh=None if varpro else refit_head,
    )
    m.fit_consequents(u, y, ridge=s.ridge, rows=data.real)
    return reason
