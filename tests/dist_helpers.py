"""Run a function on several gloo processes on 127.0.0.1, bounded in time.

Each rank calls ``fn(rank, world, *args)`` inside an initialised process group; what it returns
comes back through a file (``torch.save``), and an exception comes back as its message.
"""

from __future__ import annotations

import datetime
import os
import socket
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
import torch.multiprocessing as mp


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _entry(rank: int, world: int, port: int, out: str, timeout: float, fn: Callable, args: tuple):
    torch.set_num_threads(1)
    dist.init_process_group(
        "gloo",
        init_method=f"tcp://127.0.0.1:{port}",
        rank=rank,
        world_size=world,
        timeout=datetime.timedelta(seconds=timeout),
    )
    try:
        result: Any = ("ok", fn(rank, world, *args))
    except BaseException as err:  # the message goes back to the test
        result = ("error", f"{type(err).__name__}: {err}", traceback.format_exc())
    torch.save(result, Path(out) / f"rank{rank}.pt")
    if result[0] == "error":
        os._exit(1)  # like a crashed process: no orderly goodbye to the group
    dist.destroy_process_group()


def run_ranks(
    fn: Callable, world: int, *args: Any, tmp: Path, timeout: float = 60.0, wall: float = 300.0
) -> tuple[list[tuple], float]:
    """``([(status, value_or_message, …) per rank], seconds)``; the processes are killed after
    ``wall`` seconds (and the test fails)."""
    ctx = mp.get_context("spawn")
    port = free_port()
    started = time.perf_counter()
    procs = [
        ctx.Process(target=_entry, args=(r, world, port, str(tmp), timeout, fn, args))
        for r in range(world)
    ]
    for p in procs:
        p.start()
    for p in procs:
        p.join(max(0.0, wall - (time.perf_counter() - started)))
    hung = [r for r, p in enumerate(procs) if p.is_alive()]
    for p in procs:
        if p.is_alive():
            p.kill()
    seconds = time.perf_counter() - started
    if hung:
        raise AssertionError(f"ranks {hung} still ran after {wall} s: the group hangs")
    results = []
    for r in range(world):
        f = tmp / f"rank{r}.pt"
        results.append(torch.load(f, weights_only=False) if f.exists() else ("died",))
    return results, seconds
