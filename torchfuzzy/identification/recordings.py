"""Several recordings of one system, each its own experiment.

Recordings of different lengths are padded at the end to the longest and stacked into the batch
dimension. The model is causal, so the regressors and free runs of a recording's real samples
do not see its padding; the padding only has to be left out of every sum over rows, which the
row masks of :class:`~torchfuzzy.identification.run.TrainingData` do. It repeats each
recording's last sample, so that a free run over it stays at a level the recording reached.

Shape:
    each recording ``(time, n_inputs)``/``(time,)`` or ``(1, time, ·)``; stacked
    ``(n_recordings, longest, ·)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from torch import Tensor

from .._checks import as_io
from ..distributed import mean_square
from ..simulate import SimulationDivergedError

__all__ = ["pooled_mse", "split_groups", "stack_recordings"]


def stack_recordings(
    recordings: Sequence[tuple[object, object]], name: str = "recording", first: int = 0
) -> tuple[Tensor, Tensor, tuple[int, ...]]:
    """Check ``[(u, y), …]`` and stack it, padded at the end, into one batch.

    Returns:
        ``(u, y, lengths)``: ``(n, longest, n_inputs)``, ``(n, longest, 1)`` and each
        recording's number of samples.

    Errors count the recordings from ``first`` (this process's first in a sharded fit).

    Raises:
        TypeError, ValueError: naming the recording (from 0): not a ``(u, y)`` pair, a batch of
            several experiments, NaN, mismatched lengths, another number of input columns.
    """
    if isinstance(recordings, Tensor) or not len(recordings):
        raise ValueError(f"give the {name}s as a non-empty list of (u, y) pairs")
    us, ys = [], []
    for i, pair in enumerate(recordings, start=first):
        if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
            raise TypeError(f"{name} {i} must be a (u, y) pair, got {type(pair).__name__}")
        u, y = as_io(*pair, u_name=f"{name} {i} u", y_name=f"{name} {i} y")
        if u.shape[0] != 1:
            raise ValueError(
                f"{name} {i} holds a batch of {u.shape[0]} experiments: give each recording as "
                "(time, n_inputs) or (1, time, n_inputs), one list entry per experiment"
            )
        if us and u.shape[-1] != us[0].shape[-1]:
            raise ValueError(
                f"{name} {i} has {u.shape[-1]} input column(s) but {name} {first} has "
                f"{us[0].shape[-1]}: every recording must have the same inputs"
            )
        us.append(u[0])
        ys.append(y[0])
    lengths = tuple(len(y) for y in ys)
    dtype = torch.promote_types(us[0].dtype, ys[0].dtype)
    for t in us + ys:
        dtype = torch.promote_types(dtype, t.dtype)
    longest = max(lengths)

    def pad(x: Tensor) -> Tensor:
        return torch.cat([x, x[-1:].expand(longest - len(x), -1)]).to(dtype)

    return torch.stack([pad(u) for u in us]), torch.stack([pad(y) for y in ys]), lengths


def sample_mask(lengths: Sequence[int], n_samples: int, device: torch.device) -> Tensor:
    """``(batch, n_samples)``: which samples are real (not end padding)."""
    k = torch.arange(n_samples, device=device)
    return k[None, :] < torch.tensor(lengths, device=device)[:, None]


def split_groups(
    starts: Sequence[int], lengths: Sequence[int]
) -> list[tuple[slice | list[int], int, int]]:
    """Experiments that share a split sample ``t0`` and a length ``T``, to be free-run together:
    ``[(experiments, t0, T), …]``; one group of every experiment (``slice(None)``) when they
    all agree."""
    keys = list(zip(starts, lengths))
    if len(set(keys)) == 1:
        return [(slice(None), *keys[0])]
    groups: dict[tuple[int, int], list[int]] = {}
    for b, key in enumerate(keys):
        groups.setdefault(key, []).append(b)
    return [(idx, t0, T) for (t0, T), idx in groups.items()]


def pooled_mse(errors: list[Tensor]) -> Tensor:
    """Mean square over every entry of the tensors (one sum over all samples, not a mean of
    per-experiment means), and over every process's recordings in a sharded fit."""
    if len(errors) == 1:
        return mean_square(errors[0])
    return mean_square(torch.cat([e.reshape(-1) for e in errors]))


def held_out_free_run(
    u: Tensor,
    y: Tensor,
    starts: Sequence[int],
    lengths: Sequence[int],
    simulate: Callable[[Tensor, Tensor, Tensor], Tensor],
) -> Tensor:
    """MSE of the free runs of every experiment's samples ``t0 … T-1`` after its own measured
    past, pooled; ``simulate(u_future, y_init, u_init)`` returns ŷ, or raises
    :class:`~torchfuzzy.simulate.SimulationDivergedError`, which makes the MSE ``inf`` (every
    process of a sharded fit reaches the same pooled sum, whichever of them diverged)."""
    errors = []
    for idx, t0, T in split_groups(starts, lengths):
        u_g, y_g = u[idx, :T], y[idx, :T]
        try:
            errors.append(y_g[:, t0:] - simulate(u_g[:, t0:], y_g[:, :t0], u_g[:, :t0]))
        except SimulationDivergedError:
            errors.append(torch.full_like(y_g[:, t0:], math.inf))
    return pooled_mse(errors)
