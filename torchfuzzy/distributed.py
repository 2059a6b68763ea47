"""A fit across processes: recordings sharded over the ranks of a ``torch.distributed`` group.

Inside :func:`sharded` every tensor of samples the fit sees is this rank's share of the data (its
recordings, whole), and every quantity that is a sum over samples is all-reduced: the moments of
the operating point and of the standardisation, the ranges of the signals, the clustering
statistics, the least-squares normal equations, Levenberg–Marquardt's JᵀJ and Jᵀr, the gradients
of the torch optimisers and every cost that a decision is taken on. What travels is a few small
tensors per step, never samples, except the clustering subsample (at most
``clustering.MAX_SAMPLES`` rows, gathered once per rule count). All ranks then hold bit-identical
copies of the results and take the same decisions; a single process is the group of one, and
without a group every function here is the identity.

:func:`all_sum` is differentiable in reverse mode (the cotangents are summed, then each rank's
gradient is its share: :func:`sum_gradients` adds them), in forward mode (the tangents are summed)
and under ``vmap``, so that variable projection's least squares inside ``jacfwd`` stays exact.

The group is the one given to :func:`torchfuzzy.identify` (``process_group=``), or the default
group where ``torch.distributed`` is initialised (``torchrun``). Ranks must call the same
functions in the same order; a rank that fails is noticed by the others at their next collective
(gloo reports the closed connection, or the group's timeout ends the wait), where they raise
:class:`PeerLostError`.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterator, Sequence
from typing import Any, TypeVar

import torch
import torch.distributed as dist
from torch import Tensor

__all__ = [
    "PeerLostError",
    "all_any",
    "all_int",
    "all_max",
    "all_min",
    "all_sum",
    "gather_list",
    "gather_objects",
    "gather_rows",
    "group_of",
    "mean_square",
    "rank",
    "row_mean",
    "row_offset",
    "shard",
    "shard_bounds",
    "sharded",
    "sum_gradients",
    "traffic",
    "world_size",
]

T = TypeVar("T")

_GROUP: contextvars.ContextVar[Any] = contextvars.ContextVar("torchfuzzy_group", default=None)


def group_of(process_group: Any = None) -> Any:
    """The group a fit runs on: ``process_group``, else the default group where
    ``torch.distributed`` is initialised with more than one process, else ``None``."""
    if process_group is not None:
        return process_group
    if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        return dist.group.WORLD
    return None


@contextlib.contextmanager
def sharded(process_group: Any) -> Iterator[None]:
    """Within this block the samples are sharded over ``process_group`` (``None``: one
    process, nothing changes)."""
    token = _GROUP.set(process_group)
    try:
        yield
    finally:
        _GROUP.reset(token)


def _group() -> Any:
    return _GROUP.get()


def world_size() -> int:
    """Processes sharing the fit (1 outside :func:`sharded`)."""
    g = _group()
    return 1 if g is None else dist.get_world_size(g)


def rank() -> int:
    """This process's rank in the fit's group (0 outside :func:`sharded`)."""
    g = _group()
    return 0 if g is None else dist.get_rank(g)


def shard(items: Sequence[T], process_group: Any = None) -> list[T]:
    """This process's block of ``items`` (recordings, in the same order on every process):
    what it gives :func:`torchfuzzy.identify`; all of them without a group."""
    g = group_of(process_group)
    if g is None:
        return list(items)
    start, stop = shard_bounds(len(items), dist.get_world_size(g), dist.get_rank(g))
    return list(items[start:stop])


def shard_bounds(n_items: int, n_ranks: int, this_rank: int) -> tuple[int, int]:
    """``[start, stop)`` of the contiguous block of ``n_items`` (recordings, in file order)
    that rank ``this_rank`` of ``n_ranks`` holds; blocks differ in size by at most one.

    Raises:
        ValueError: fewer items than ranks (a rank would have nothing to fit).
    """
    if n_items < n_ranks:
        raise ValueError(
            f"{n_items} recording(s) for {n_ranks} processes: each process needs at least one "
            "whole recording; run fewer processes or split the data into more recordings"
        )
    return this_rank * n_items // n_ranks, (this_rank + 1) * n_items // n_ranks


# Bytes this process has sent into all-reduces and gathers (what bench_distributed reports).
_TRAFFIC = {"bytes": 0, "calls": 0, "largest": 0}


def traffic(reset: bool = False) -> dict[str, int]:
    """``{"bytes", "calls", "largest"}``: the payload of this process's collectives since the
    start or the last reset (``largest``: of one call); ``reset`` starts counting anew."""
    out = dict(_TRAFFIC)
    if reset:
        _TRAFFIC.update(bytes=0, calls=0, largest=0)
    return out


def _count(t: Tensor) -> None:
    size = t.numel() * t.element_size()
    _TRAFFIC["bytes"] += size
    _TRAFFIC["calls"] += 1
    _TRAFFIC["largest"] = max(_TRAFFIC["largest"], size)


class PeerLostError(RuntimeError):
    """Another process of a sharded fit failed, died or did not answer within the group's
    timeout: this one stops too (its own error says what went wrong there)."""


def _collective(call: Any, *args: Any, **kwargs: Any) -> None:
    try:
        call(*args, **kwargs)
    except RuntimeError as err:  # gloo and NCCL report a lost peer as a RuntimeError
        g = kwargs.get("group")
        raise PeerLostError(
            f"process {dist.get_rank(g)} of {dist.get_world_size(g)} stops: another process "
            f"of the fit failed, died or did not answer in time (see its own error; "
            f"torch.distributed said: {str(err).splitlines()[0][:200]})"
        ) from None


def _reduce(x: Tensor, op: Any, group: Any) -> Tensor:
    out = x.detach().clone().contiguous()
    _count(out)
    _collective(dist.all_reduce, out, op=op, group=group)
    return out


class _AllSum(torch.autograd.Function):
    """Σ over ranks, replicated; its cotangents (reverse) and tangents (forward) are summed."""

    @staticmethod
    def forward(x: Tensor, group: Any) -> Tensor:  # type: ignore[override]
        return _reduce(x, dist.ReduceOp.SUM, group)

    @staticmethod
    def setup_context(ctx: Any, inputs: tuple, output: Tensor) -> None:  # type: ignore[override]
        ctx.group = inputs[1]

    @staticmethod
    def backward(ctx: Any, g: Tensor) -> tuple[Tensor, None]:  # type: ignore[override]
        return _AllSum.apply(g, ctx.group), None

    @staticmethod
    def jvp(ctx: Any, t: Tensor, _: Any) -> Tensor:  # type: ignore[override]
        return _AllSum.apply(t, ctx.group)

    @staticmethod
    def vmap(info: Any, in_dims: tuple, x: Tensor, group: Any) -> tuple[Tensor, int | None]:  # type: ignore[override]
        # Every rank vmaps over as many entries (one per parameter), so the batched tensors
        # line up; the batch dimension is summed over elementwise like any other.
        return _AllSum.apply(x, group), in_dims[0]


def all_sum(x: Tensor) -> Tensor:
    """``x`` summed over the ranks (differentiable; ``x`` itself with one process)."""
    g = _group()
    return x if g is None else _AllSum.apply(x, g)


def all_max(x: Tensor) -> Tensor:
    """Elementwise maximum over the ranks (not differentiable)."""
    g = _group()
    return x if g is None else _reduce(x, dist.ReduceOp.MAX, g)


def all_min(x: Tensor) -> Tensor:
    """Elementwise minimum over the ranks (not differentiable)."""
    g = _group()
    return x if g is None else _reduce(x, dist.ReduceOp.MIN, g)


def all_any(flag: bool, like: Tensor | None = None) -> bool:
    """Whether ``flag`` holds on any rank (a decision every rank must take alike)."""
    return all_int(int(bool(flag)), "max", like=like) > 0


def all_int(value: int, op: str = "sum", like: Tensor | None = None) -> int:
    """An integer (a count, a length) summed, or its ``"max"``/``"min"``, over the ranks."""
    g = _group()
    if g is None:
        return int(value)
    device = like.device if like is not None else _device(g)
    ops = {"sum": dist.ReduceOp.SUM, "max": dist.ReduceOp.MAX, "min": dist.ReduceOp.MIN}
    t = torch.tensor([int(value)], dtype=torch.int64, device=device)
    return int(_reduce(t, ops[op], g))


def _device(group: Any) -> torch.device:
    # NCCL reduces CUDA tensors only; gloo CPU ones.
    if dist.get_backend(group) == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def mean_square(e: Tensor) -> Tensor:
    """Σ e² / (number of entries), both over every rank: a pooled MSE."""
    g = _group()
    if g is None:
        return e.square().mean()
    total = all_sum(torch.stack([e.square().sum(), e.new_tensor(float(e.numel()))]))
    return total[0] / total[1]


def row_mean(x: Tensor) -> Tensor:
    """The mean of the rows of ``x`` ``(n, ...)`` over every process's rows, ``(...)``; exactly
    ``x.mean(0)`` with one process."""
    if _group() is None:
        return x.mean(0)
    return all_sum(x.sum(0)) / all_int(x.shape[0], like=x)


def gather_rows(x: Tensor) -> Tensor:
    """The rows of every rank's ``x`` ``(n_r, d)``, concatenated in rank order (the same
    tensor on every rank; ``x`` itself with one process)."""
    g = _group()
    if g is None:
        return x
    sizes = _row_counts(x.shape[0], x.device, g)
    longest = max(sizes)
    padded = x.new_zeros(longest, *x.shape[1:])
    padded[: x.shape[0]] = x
    _count(padded)
    parts = [torch.empty_like(padded) for _ in sizes]
    _collective(dist.all_gather, parts, padded.contiguous(), group=g)
    return torch.cat([p[:s] for p, s in zip(parts, sizes)])


def _row_counts(n_rows: int, device: torch.device, group: Any) -> list[int]:
    """Every rank's ``n_rows``, in rank order."""
    n = torch.tensor([int(n_rows)], dtype=torch.int64, device=device)
    counts = [torch.zeros_like(n) for _ in range(dist.get_world_size(group))]
    _collective(dist.all_gather, counts, n, group=group)
    return [int(c) for c in counts]


def row_offset(n_rows: int, like: Tensor | None = None) -> tuple[int, int]:
    """``(first, total)``: the global index of this rank's first row and the rows of all ranks
    (rows numbered in rank order)."""
    g = _group()
    if g is None:
        return 0, int(n_rows)
    sizes = _row_counts(n_rows, like.device if like is not None else _device(g), g)
    return sum(sizes[: dist.get_rank(g)]), sum(sizes)


def gather_list(items: Sequence[T]) -> list[T]:
    """Every rank's ``items`` (small, picklable), concatenated in rank order."""
    return [item for part in gather_objects(list(items)) for item in part]


def sum_gradients(params: Sequence[Tensor]) -> None:
    """Add up the ranks' gradients of ``params`` in place (each rank's loss is its share of the
    global one), as DistributedDataParallel does."""
    g = _group()
    if g is None:
        return
    for p in params:
        if p.grad is not None:
            _count(p.grad)
            _collective(dist.all_reduce, p.grad, group=g)


def gather_objects(obj: T) -> list[T]:
    """Every rank's ``obj`` (small, picklable: per-recording metrics), in rank order."""
    g = _group()
    if g is None:
        return [obj]
    out: list[Any] = [None] * dist.get_world_size(g)
    _collective(dist.all_gather_object, out, obj, group=g)
    return out
