"""The mutable state of one identification: the model, its history, and what watches it
(checkpoints, a logger, a progress bar, a user callback)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from ..model import FractionalTSModel
from .checkpoint import save_checkpoint
from .history import FitHistory
from .settings import Resolved, Settings

__all__ = ["Run", "TrainingData"]


class TrainingData:
    """The training signals of a fit and the split of their regression rows: the first
    ``n_fit`` rows are fitted, the rest are held out for every selection.

    Shape:
        ``u``: ``(batch, time, n_inputs)``; ``y``: ``(batch, time, 1)``.
    """

    def __init__(self, u: Tensor, y: Tensor, n_fit: int) -> None:
        self.u = u
        self.y = y
        self.n_fit = n_fit


class Run:
    """One identification in progress.

    :meth:`record` is called once per iteration of every stage: it appends to the history,
    logs, updates the progress bar, writes a checkpoint every ``checkpoint_every`` iterations
    and calls the user's callback (which may raise to interrupt the fit).
    """

    def __init__(
        self,
        model: FractionalTSModel,
        history: FitHistory,
        settings: Settings,
        resolved: Resolved,
        *,
        checkpoint: str | os.PathLike | None = None,
        checkpoint_every: int = 1,
        logger: Any = None,
        callback: Callable[[dict], None] | None = None,
        progress: Any = None,
        validation: tuple[Tensor, Tensor] | None = None,
        operating_point: tuple[Tensor, Tensor] | None = None,
    ) -> None:
        self.model = model
        self.history = history
        self.s = settings
        self.resolved = resolved
        self.checkpoint = None if checkpoint is None else Path(checkpoint)
        self.checkpoint_every = max(1, int(checkpoint_every))
        self.logger = logger
        self.callback = callback
        self.progress = progress
        self.validation = validation
        self.operating_point = operating_point
        self.guard: Any = None  # the pipeline's Guard, whose state checkpoints carry
        self.step = len(history.records)
        self.started = time.perf_counter()
        self.elapsed_before = history.fit_seconds

    def elapsed(self) -> float:
        """Wall time of the whole fit so far, earlier resumptions included."""
        return self.elapsed_before + time.perf_counter() - self.started

    def save(self, stage: str, stage_state: dict | None) -> None:
        """Checkpoint the fit (no-op without a checkpoint path)."""
        if self.checkpoint is None:
            return
        self.history.fit_seconds = self.elapsed()
        save_checkpoint(
            self.checkpoint,
            self.s,
            self.model,
            self.history,
            stage,
            stage_state,
            operating_point=self.operating_point,
            guard_state=None if self.guard is None else self.guard.state(),
        )

    def record(
        self,
        stage: str,
        iteration: int,
        cost: float,
        holdout: float,
        extra: dict,
        stage_state: Callable[[], dict | None],
    ) -> None:
        """One iteration of ``stage``: J on the fitted rows (``cost``) and the held-out rows;
        ``stage_state`` builds what a checkpoint needs to resume after this iteration."""
        alpha = float(self.model.alpha.detach())
        rec = {
            "stage": stage,
            "iteration": iteration,
            "cost": cost,
            "holdout": holdout,
            "alpha": alpha,
            **extra,
        }
        self.history.records.append(rec)
        self.step += 1
        if self.logger is not None:
            self._log(stage, cost, holdout, alpha, extra)
        if self.progress is not None:
            self.progress.set_postfix_str(f"{stage} J={cost:.4g} α={alpha:.4f}")
            self.progress.update(1)
        if self.checkpoint is not None and iteration % self.checkpoint_every == 0:
            state = stage_state()
            if state is not None:
                self.save(stage, state)
        if self.callback is not None:
            self.callback(rec)

    def _log(self, stage: str, cost: float, holdout: float, alpha: float, extra: dict) -> None:
        widths = self.model.scheduler.widths.detach()
        scalars = {
            f"J/{stage}": cost,
            f"J_holdout/{stage}": holdout,
            "alpha": alpha,
            "widths/mean": float(widths.mean()),
            "widths/min": float(widths.min()),
            "rules": float(self.model.n_rules),
        }
        if "lam" in extra:
            scalars["lambda"] = extra["lam"]
        if self.validation is not None:
            scalars["J/validation"] = self.validation_cost()
        self.logger.scalars(self.step, scalars)

    @torch.no_grad()
    def validation_cost(self) -> float:
        """One-step J of the current model on the monitoring-only validation data."""
        u_v, y_v = self.validation
        return float((y_v[:, self.model.max_lag :] - self.model(u_v, y_v)).square().mean())
