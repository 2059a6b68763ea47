"""The mutable state of one identification: the model, its history, and what watches it
(checkpoints, a logger, a progress bar, a user callback)."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from ..distributed import all_int
from ..model import FractionalTSModel
from .checkpoint import save_checkpoint
from .history import FitHistory
from .recordings import held_out_free_run
from .settings import Resolved, Settings

__all__ = ["Run", "TrainingData"]


class TrainingData:
    """The training signals of a fit and the split of their regression rows.

    Each experiment (a recording) has its own zero initial history; recordings of different
    lengths are padded at the end (:mod:`.recordings`), ``lengths`` giving their real samples.
    Of experiment b's regression rows (samples ``max_lag … lengths[b] - 1``) the first
    ``n_fit[b]`` are fitted (``fit``) and the rest, its tail, are held out for every selection
    (``held``); padded rows are in neither.

    Shape:
        ``u``: ``(batch, time, n_inputs)``; ``y``: ``(batch, time, 1)``; ``fit``, ``held``:
        ``(batch, time - max_lag)`` booleans.
    """

    def __init__(
        self,
        u: Tensor,
        y: Tensor,
        n_fit: int | Sequence[int],
        max_lag: int,
        lengths: Sequence[int] | None = None,
    ) -> None:
        batch, n_samples = y.shape[:2]
        self.u = u
        self.y = y
        self.max_lag = max_lag
        self.lengths = tuple(lengths) if lengths is not None else (n_samples,) * batch
        self.n_fit = (n_fit,) * batch if isinstance(n_fit, int) else tuple(n_fit)
        row = torch.arange(n_samples - max_lag, device=y.device)[None, :]
        n_head = torch.tensor(self.n_fit, device=y.device)[:, None]
        rows = torch.tensor(self.lengths, device=y.device)[:, None] - max_lag
        self.fit = row < n_head
        self.held = (row >= n_head) & (row < rows)

    @property
    def real(self) -> Tensor:
        """The regression rows that are not padding, ``(batch, time - max_lag)``."""
        return self.fit | self.held

    @property
    def starts(self) -> tuple[int, ...]:
        """Each experiment's first held-out sample."""
        return tuple(self.max_lag + n for n in self.n_fit)

    def earlier(self) -> TrainingData | None:
        """The same split one tail earlier (rolling origin): each experiment cut at its held-out
        start, its last rows as long as its tail held out and the rows before them fitted;
        ``None`` where some experiment then keeps fewer fitted rows than it holds out."""
        held = [m - self.max_lag - n for n, m in zip(self.n_fit, self.lengths)]
        n_fit = [n - h for n, h in zip(self.n_fit, held)]
        if all_int(min(n_fit), "min", like=self.y) < 1:  # alike on every process
            return None
        T = max(self.starts)
        return TrainingData(self.u[:, :T], self.y[:, :T], n_fit, self.max_lag, self.starts)

    def held_out_free_run(self, simulate: Callable[[Tensor, Tensor, Tensor], Tensor]) -> Tensor:
        """MSE of each experiment's held-out tail run free after its measured past, pooled
        (``simulate(u_future, y_init, u_init) -> ŷ``, which may raise)."""
        return held_out_free_run(self.u, self.y, self.starts, self.lengths, simulate)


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
        validation: tuple[Tensor, Tensor, Tensor | None] | None = None,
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
        alpha = float(self.model.output_alpha.detach())  # with separate orders, α_y
        rec = {
            "stage": stage,
            "iteration": iteration,
            "cost": cost,
            "holdout": holdout,
            "alpha": alpha,
            **({"orders": self.model.alpha.detach().tolist()} if self.model.separate_orders
               else {}),
            **extra,
        }
        self.history.records.append(rec)
        self.step += 1
        if self.logger is not None:
            self._log(stage, cost, holdout, alpha, extra, rec.get("orders"))
        if self.progress is not None:
            self.progress.set_postfix_str(f"{stage} J={cost:.4g} α={alpha:.4f}")
            self.progress.update(1)
        if self.checkpoint is not None and iteration % self.checkpoint_every == 0:
            state = stage_state()
            if state is not None:
                self.save(stage, state)
        if self.callback is not None:
            self.callback(rec)

    def _log(self, stage: str, cost: float, holdout: float, alpha: float, extra: dict,
             orders: list[float] | None) -> None:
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
        if orders is not None:  # separate orders: "alpha" is α_y; every order beside it
            names = ["y"] + [f"u{j}" for j in range(1, len(orders))]
            scalars.update({f"alpha/{n}": a for n, a in zip(names, orders)})
        if self.validation is not None:
            scalars["J/validation"] = self.validation_cost()
        self.logger.scalars(self.step, scalars)

    @torch.no_grad()
    def validation_cost(self) -> float:
        """One-step J of the current model on the monitoring-only validation data (``(u, y,
        rows)``: ``rows`` masks the padding of recordings of different lengths, or is None)."""
        u_v, y_v, rows = self.validation
        e = y_v[:, self.model.max_lag :] - self.model(u_v, y_v)
        return float((e if rows is None else e[rows]).square().mean())
