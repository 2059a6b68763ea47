"""Identification checkpoints: the one place that writes, reads and restores them.

A checkpoint holds the settings, the model (settings and state), the :class:`FitHistory` so far,
and where the fit stands: the stage to run next (or the one interrupted, with its solver state).
It is written atomically, so a kill at any moment leaves the previous checkpoint or the new one.

Stage state schema (``stage_state``), by solver:

- Levenberg–Marquardt: ``{"lm": LMState.to_dict(), "early_stop": EarlyStop.state()}``;
- torch optimisers: ``{"optimizer": state_dict, "iteration", "previous", "early_stop", "done"}``;
- both with ``"attempt"`` and ``"offset"``: the pass of a stage that retried damped
  (``solvers.optimise``) and the iterations recorded before it;
- ``None``: the stage has not started.
"""

from __future__ import annotations

import os
from typing import Any

import torch
from torch import Tensor

from .._io import load_envelope, save_envelope
from ..model import FractionalTSModel
from .history import FitHistory
from .settings import Settings

__all__ = ["DONE", "load_checkpoint", "restore", "save_checkpoint"]

FORMAT = "torchfuzzy.identify-checkpoint"
VERSION = 1
DONE = "done"  # the stage name of a checkpoint written after the last stage


def save_checkpoint(
    path: str | os.PathLike,
    settings: Settings,
    model: FractionalTSModel,
    history: FitHistory,
    stage: str,
    stage_state: dict | None,
    *,
    operating_point: tuple[Tensor, Tensor] | None = None,
    guard_state: dict | None = None,
) -> None:
    """Write the whole state of a fit to ``path`` (atomically). The model's offsets are zero
    while it is fitted (the data are deviations), so the operating point travels apart."""
    if operating_point is None:
        operating_point = (model.u_offset, model.y_offset)
    save_envelope(
        {
            "operating_point": [t.detach().cpu() for t in operating_point],
            "guard": guard_state,
            "settings": settings.to_dict(),
            "model_settings": model.settings(),
            "model_state": model.state_dict(),
            "history": history.to_dict(),
            "stage": stage,
            "stage_state": stage_state,
        },
        path,
        format=FORMAT,
        version=VERSION,
    )


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Raises:
        FileNotFoundError: no such file.
        ValueError: not a readable identification checkpoint, or another format version.
    """
    return load_envelope(
        path,
        format=FORMAT,
        version=VERSION,
        what="an identification checkpoint",
        hint="write one with identify(checkpoint=...)",
        map_location="cpu",
    )


def restore(
    model: FractionalTSModel, ckpt: dict[str, Any], n_inputs: int, path: str | os.PathLike
) -> tuple[FitHistory, str, dict | None]:
    """Load a checkpoint's model state into ``model`` (built from the same settings).

    Returns:
        ``(history, stage, stage_state)``: where the interrupted fit stood.

    Raises:
        ValueError: the checkpoint was written for other data or its model does not match.
    """
    written = ckpt["model_settings"]["n_inputs"]
    if written != n_inputs:
        raise ValueError(
            f"{path}: the checkpoint was written for {written} input(s) but the data have "
            f"{n_inputs}; resume with the data of the interrupted fit"
        )
    ref = next(model.parameters())
    try:
        model.set_rules(
            torch.zeros(
                ckpt["model_settings"]["n_rules"],
                model.n_antecedents,
                dtype=ref.dtype,
                device=ref.device,
            )
        )
        if ckpt["model_settings"].get("separate_orders") and not model.separate_orders:
            model.split_orders()  # interrupted in or after the separate-orders stage
        model.load_state_dict(ckpt["model_state"])
    except (RuntimeError, KeyError) as err:
        raise ValueError(
            f"{path}: the checkpoint's model does not match its settings or these data: {err}"
        ) from err
    return FitHistory(**ckpt["history"]), ckpt["stage"], ckpt["stage_state"]
