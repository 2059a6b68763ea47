"""The solvers of the nonlinear stages, by name (``SOLVERS``, torchdiffeq's registry pattern).

:func:`optimise` owns what every solver shares — packing the parameters, the starting record,
keeping the best held-out iterate (:class:`EarlyStop`), resuming a stage that had already ended —
and a solver adds only its iteration:

- ``"lm"``: Levenberg–Marquardt (:func:`torchfuzzy.optim.levenberg_marquardt`) on the flat
  residual, with variable projection in the prediction stage (θ re-solved inside each residual);
- ``"adam"``, ``"lbfgs"``: torch optimisers on the same parameters, θ refreshed by least squares
  every ``ls_every`` steps (``refresh``); a step to a non-finite cost is reverted.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor

from ..distributed import all_sum, sum_gradients, world_size
from ..optim import LMState, levenberg_marquardt
from .objective import (
    CALLBACK,
    COST_TOL,
    HOLDOUT_STAGNATION,
    MAX_ITER,
    REL_TOL,
    EarlyStop,
    Objective,
    Packer,
    _take,
)
from .run import Run

__all__ = ["SOLVERS", "Solver", "optimise"]


@dataclass
class _Stage:
    """What a solver iterates on: the run, the stage's name, its objective and parameters."""

    run: Run
    name: str
    objective: Objective
    packer: Packer
    stopper: EarlyStop
    refresh: Callable[[], None] | None
    # a damped retry (optimise's retry_damping): LM's starting λ, the pass's number, and the
    # iterations the stage recorded before it (its records go on counting from there)
    damping: float | None = None
    attempt: int = 0
    offset: int = 0
    carry: dict | None = None  # the stage's own, saved with every state (optimise's carry)

    def state(self, **solver_state: object) -> dict:
        """What a checkpoint taken now needs to resume this pass."""
        return {**solver_state, "early_stop": self.stopper.state(), "attempt": self.attempt,
                "offset": self.offset, "carry": self.carry}

    def observe(self, p: Tensor, fitted: Tensor | None = None) -> tuple[float, float, bool]:
        """Costs at ``p`` and whether the held-out stop fires (``fitted``: the objective's
        fit residuals at ``p``, when already evaluated)."""
        cost, hold = self.objective.costs(self.packer.unflat(p), fitted)
        return cost, hold, self.stopper.update(p, hold)


class Solver:
    """A solver of :func:`optimise`.

    Attributes:
        variable_projection: θ is solved by least squares inside every residual evaluation
            (the prediction stage then moves only the nonlinear parameters).
    """

    variable_projection = False

    def __call__(self, stage: _Stage, max_iter: int, stage_state: dict | None) -> str:
        raise NotImplementedError


class LevenbergMarquardt(Solver):
    variable_projection = True

    def __call__(self, stage: _Stage, max_iter: int, stage_state: dict | None) -> str:
        s, packer = stage.run.s, stage.packer
        p0 = packer.flat()

        objective = stage.objective

        def fn(p: Tensor) -> Tensor:
            return objective.fit(packer.unflat(p)).reshape(-1)

        # The residuals of LM's last trial point: the accepted one is the point the callback
        # scores, whose fit cost then needs no second evaluation (one per iteration).
        trial: dict[str, Tensor] = {}

        def evaluate(p: Tensor) -> Tensor:
            trial["p"], trial["r"] = p, objective.fit_residuals(packer.unflat(p))
            return _take(trial["r"], objective.fit_rows).reshape(-1)

        def callback(st: LMState) -> bool:
            fitted = trial["r"] if trial.get("p") is st.params else None
            cost, hold, stop = stage.observe(st.params, fitted)
            last = st.history[-1]
            packer.load(st.params)
            stage.run.record(
                stage.name,
                stage.offset + st.iteration,
                cost,
                hold,
                {"lam": last["lam"], "accepted": last["accepted"], "attempt": stage.attempt},
                lambda: stage.state(lm=st.to_dict()),
            )
            return stop

        state = None if stage_state is None else LMState.from_dict(stage_state["lm"], like=p0)
        damping = {} if stage.damping is None else {"lam": stage.damping}
        return levenberg_marquardt(
            fn,
            p0,
            bounds=packer.bounds(p0),
            max_iter=max_iter,
            rel_tol=s.rel_tol,
            cost_tol=s.cost_tol,
            state=state,
            callback=callback,
            evaluate=evaluate,
            **damping,
        ).reason


class TorchOptimiser(Solver):
    """A ``torch.optim`` optimiser built by ``make(params, settings)``; ``rel_tol`` stops it
    only where its steps are line searches (a stochastic-style step's cost may rise)."""

    def __init__(self, make: Callable, *, rel_tol_stop: bool) -> None:
        self.make = make
        self.rel_tol_stop = rel_tol_stop

    def __call__(self, stage: _Stage, max_iter: int, stage_state: dict | None) -> str:
        s, packer, run = stage.run.s, stage.packer, stage.run
        opt = self.make(packer.parameters(), s)
        start, previous = 0, math.inf
        if stage_state is not None:
            opt.load_state_dict(stage_state["optimizer"])
            start, previous = int(stage_state["iteration"]), float(stage_state["previous"])

        def closure() -> Tensor:
            opt.zero_grad()
            # This process's share of the pooled mean square (the whole of it in one process):
            # the shares' gradients add up to the pooled cost's, the step is the same everywhere.
            e = stage.objective.fit()
            if world_size() == 1:
                share = e.square().mean()
            else:
                share = e.square().sum() / all_sum(e.new_tensor(float(e.numel())))
            loss = all_sum(share.detach())
            if torch.isfinite(loss):
                share.backward()
                sum_gradients(packer.parameters())
            return loss

        for it in range(start, max_iter):
            if stage.refresh is not None and it % s.ls_every == 0:
                stage.refresh()
            saved = packer.flat()
            opt.step(closure)
            cost, hold, stop = stage.observe(packer.flat())
            if not math.isfinite(cost):
                packer.load(saved)
                for group in opt.param_groups:
                    group["lr"] *= 0.5
                cost, hold, stop = stage.observe(saved)
            done = None
            if stop:
                done = CALLBACK
            elif cost <= s.cost_tol:
                done = COST_TOL
            elif (
                self.rel_tol_stop
                and math.isfinite(previous)
                and (previous - cost < s.rel_tol * previous)
            ):
                done = REL_TOL
            previous = cost
            run.record(
                stage.name,
                it + 1,
                cost,
                hold,
                {},
                lambda it=it, done=done, previous=previous: stage.state(
                    optimizer=opt.state_dict(), iteration=it + 1, previous=previous, done=done
                ),
            )
            if done is not None:
                return done
        return MAX_ITER


def _adam(params: list, s) -> torch.optim.Optimizer:
    return torch.optim.Adam(params, lr=s.lr)


def _lbfgs(params: list, s) -> torch.optim.Optimizer:
    # LBFGS's default absolute tolerances (1e-7 on the gradient) would end the stage at once on
    # data of small amplitude (robot-arm costs are ~1e-5): stopping is ours.
    return torch.optim.LBFGS(
        params,
        lr=1.0,
        max_iter=5,
        history_size=20,
        line_search_fn="strong_wolfe",
        tolerance_grad=0.0,
        tolerance_change=0.0,
    )


SOLVERS: dict[str, Solver] = {
    "lm": LevenbergMarquardt(),
    "adam": TorchOptimiser(_adam, rel_tol_stop=False),
    "lbfgs": TorchOptimiser(_lbfgs, rel_tol_stop=True),
}


def optimise(
    run: Run,
    stage: str,
    solver: str,
    objective: Objective,
    names: list[str],
    max_iter: int,
    stage_state: dict | None,
    refresh: Callable[[], None] | None = None,
    *,
    retry_damping: float | None = None,
    carry: dict | None = None,
) -> str:
    """Minimise the mean square of the objective's fit residuals over the named parameters.

    The parameters with the lowest held-out cost are kept (loaded into the model on return),
    and the stage ends after ``patience`` iterations without a new best.

    With ``retry_damping`` (Levenberg–Marquardt only), a stage none of whose iterates lowered
    the held-out cost runs once more from its start, LM's damping λ starting at
    ``retry_damping`` instead of its default: its steps were too long for the held-out rows
    (they lowered the fitted cost and raised the held-out one), and a damped path takes
    shorter ones. The second pass may take ``max_iter`` iterations too; its records go on
    counting.

    ``carry`` is what the stage itself needs after a resumption (the refit: the parameters it
    started from): saved with every checkpoint of the stage, ``stage_state["carry"]`` on resume.

    Returns:
        Why the stage stopped (a constant of :mod:`.objective`, or the solver's own).
    """
    packer = Packer(objective.residual, names)
    p0 = packer.flat()
    cost0, hold0 = objective.costs()
    state = stage_state or {}
    dampings = [None] if retry_damping is None or solver != "lm" else [None, retry_damping]
    attempt, offset = int(state.get("attempt", 0)), int(state.get("offset", 0))
    stopper = EarlyStop(run.s.patience, p0, hold0, state.get("early_stop"))
    reason = None
    if stage_state is None:  # the starting point, so that traces begin at alpha0
        run.record(stage, 0, cost0, hold0, {}, lambda: None)
    else:
        # A checkpoint written on the iteration that ended a pass resumes to the same end.
        reason = (state.get("lm") or {}).get("done") or state.get("done")
        if reason is None and stopper.exhausted:
            reason = CALLBACK
    while True:
        if reason is None:
            reason = SOLVERS[solver](
                _Stage(run, stage, objective, packer, stopper, refresh, dampings[attempt],
                       attempt, offset, carry),
                max_iter,
                stage_state,
            )
        if stopper.improved or attempt + 1 >= len(dampings):
            break
        # every iterate raised the held-out cost: from the start again, damped
        attempt, offset, reason, stage_state = attempt + 1, _last_iteration(run, stage), None, None
        packer.load(stopper.best_params)
        stopper = EarlyStop(run.s.patience, stopper.best_params, stopper.best)
    packer.load(stopper.best_params)
    return HOLDOUT_STAGNATION if reason == CALLBACK else reason


def _last_iteration(run: Run, stage: str) -> int:
    """The last iteration ``stage`` recorded (where a retry's records go on from)."""
    return max(r["iteration"] for r in run.history.records if r["stage"] == stage)
