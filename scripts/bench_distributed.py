"""A fit on several processes against one (issue 14): time, speed-up, equality, traffic.

Several synthetic recordings of one fractional Hammerstein plant (``fractional_hammerstein``:
tanh input nonlinearity, α = 0.5, step input, 1 % output noise, seed 1, 2, …) are fitted by
``torchfuzzy.identify`` with every default, by 1 process and by P processes (gloo on 127.0.0.1,
spawned here; each process generates only its own block of the recordings, in order). Each
process uses one torch thread. The fit time is the slowest rank's ``identify`` call; the
processes start together at a barrier.

The results must agree (α, rule count, every parameter and buffer of the model, the held-out
cost of every iteration: the largest relative difference is printed). The traffic is what each
process sends into collectives (``torchfuzzy.distributed.traffic``), measured between
consecutive Levenberg–Marquardt iterations of each stage (the median; an iteration's count of
rejected trial steps varies) and as the largest payload of one collective during the stages: it
must not depend on the number of samples (only normal equations travel), which ``--samples``
with several values shows.

    python scripts/bench_distributed.py [--recordings 8] [--samples 1e5] [--procs 1 2]
                                        [--timeout 3600] [--out DIR] [--set KEY=VALUE ...]

Writes ``metrics.json`` (strict JSON) under ``--out`` (default ``runs/bench_distributed``) and
prints a table.
"""

from __future__ import annotations

import argparse
import datetime as dt
import itertools
import json
import math
import os
import platform
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path

TRUE_ALPHA = 0.5


def recording(n: int, seed: int):
    from torchfuzzy import fractional_hammerstein

    u, y, _ = fractional_hammerstein(
        n, alpha=TRUE_ALPHA, nonlinearity="tanh", excitation="steps", noise=0.01, seed=seed
    )
    return u, y


def _worker(rank: int, world: int, port: int, n_rec: int, n: int, settings: dict, out: str):
    import torch
    import torch.distributed as dist

    torch.set_num_threads(1)
    from torchfuzzy import distributed as D
    from torchfuzzy import identify

    if world > 1:
        dist.init_process_group(
            "gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world,
            timeout=dt.timedelta(hours=2),
        )
    start, stop = D.shard_bounds(n_rec, world, rank)
    recs = [recording(n, seed=i + 1) for i in range(start, stop)]
    marks: list[tuple[str, int, int]] = []
    before_stages: dict = {}

    def callback(record: dict) -> None:
        if not marks:  # the first record of the first stage: count the stages' traffic apart
            before_stages.update(D.traffic(reset=True))
        marks.append((record["stage"], record["iteration"], D.traffic()["bytes"]))

    if world > 1:
        dist.barrier()
    t = time.perf_counter()
    model, history = identify(recs, progress=False, callback=callback, **settings)
    fit_s = time.perf_counter() - t
    result = {
        "fit_s": fit_s,
        "alpha": float(model.alpha.detach()),
        "rules": int(model.n_rules),
        "state": {k: v.detach().double().reshape(-1).tolist()
                  for k, v in model.state_dict().items() if v.is_floating_point()},
        "holdout": [r["holdout"] for r in history.records],
        "per_iteration_bytes": _per_iteration(marks),
        "stages_largest_payload": D.traffic()["largest"],
        "total_bytes": before_stages.get("bytes", 0) + D.traffic()["bytes"],
        "collectives": before_stages.get("calls", 0) + D.traffic()["calls"],
    }
    Path(out, f"rank{rank}.json").write_text(json.dumps(result))
    if world > 1:
        dist.destroy_process_group()


def _per_iteration(marks: list[tuple[str, int, int]]) -> dict[str, float | None]:
    """Median bytes sent between consecutive iterations of each stage."""
    out: dict[str, float | None] = {}
    for stage in ("prediction", "simulation"):
        steps = [
            b2 - b1
            for (s1, i1, b1), (s2, i2, b2) in itertools.pairwise(marks)
            if s1 == s2 == stage and i2 == i1 + 1
        ]
        out[stage] = statistics.median(steps) if steps else None
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(world: int, n_rec: int, n: int, settings: dict, timeout: float) -> dict:
    import torch.multiprocessing as mp

    ctx = mp.get_context("spawn")
    with tempfile.TemporaryDirectory() as tmp:
        port = _free_port()
        procs = [
            ctx.Process(target=_worker, args=(r, world, port, n_rec, n, settings, tmp))
            for r in range(world)
        ]
        t = time.perf_counter()
        for p in procs:
            p.start()
        for p in procs:
            p.join(max(0.0, timeout - (time.perf_counter() - t)))
        for p in procs:
            if p.is_alive():
                p.kill()
        files = [Path(tmp, f"rank{r}.json") for r in range(world)]
        if not all(f.exists() for f in files):
            return {"status": "failed or timed out", "wall_s": time.perf_counter() - t}
        ranks = [json.loads(f.read_text()) for f in files]
    first = ranks[0]
    return {
        "status": "ok",
        "fit_s": max(r["fit_s"] for r in ranks),
        "alpha": first["alpha"],
        "rules": first["rules"],
        "state": first["state"],
        "holdout": first["holdout"],
        "per_iteration_bytes": first["per_iteration_bytes"],
        "stages_largest_payload": first["stages_largest_payload"],
        "total_bytes": first["total_bytes"],
        "collectives": first["collectives"],
    }


def max_rel_diff(a: dict, b: dict) -> float:
    """Largest relative difference over the model's tensors and the held-out costs."""
    worst = 0.0
    pairs = [(a["state"][k], b["state"][k]) for k in a["state"]] + [(a["holdout"], b["holdout"])]
    for x, y in pairs:
        if len(x) != len(y):
            return math.inf
        scale = max([abs(v) for v in x if math.isfinite(v)] or [1.0]) or 1.0
        for v, w in zip(x, y):
            if math.isfinite(v) or math.isfinite(w):
                worst = max(worst, abs(v - w) / scale)
    return worst


def _setting(text: str) -> tuple[str, object]:
    """``KEY=VALUE``: a JSON value (3, false, [2, 2]), or else the text (none, lm)."""
    key, sep, value = text.partition("=")
    if not sep:
        raise SystemExit(f"--set {text!r}: expected KEY=VALUE")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recordings", type=int, default=8)
    p.add_argument("--samples", type=float, nargs="+", default=[1e5])
    p.add_argument("--procs", type=int, nargs="+", default=[1, 2])
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds per run")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                   help="identify settings, e.g. max_order=3 input_features=none (a JSON "
                   "value, or else the text itself)")
    p.add_argument("--out", type=Path, default=Path("runs/bench_distributed"))
    args = p.parse_args(argv)
    settings = dict(_setting(kv) for kv in args.set)
    started = dt.datetime.now(dt.timezone.utc)
    rows = []
    print(f"started {started:%Y-%m-%d %H:%M:%S} UTC; {args.recordings} recordings; settings "
          f"{settings or 'defaults'}; load average {os.getloadavg()[0]:.2f}")
    print(f"{'samples':>9} {'procs':>5} {'status':>8} {'fit s':>8} {'speed-up':>8} "
          f"{'alpha':>7} {'rules':>5} {'max rel diff':>12} {'B/LM it pred':>12} "
          f"{'B/LM it sim':>11} {'max B/call':>10}")
    for n in [int(v) for v in args.samples]:
        base = None
        for world in args.procs:
            r = run(world, args.recordings, n, settings, args.timeout)
            r.update(samples=n, procs=world)
            if r["status"] == "ok":
                base = base or r
                r["speed_up"] = base["fit_s"] / r["fit_s"]
                r["max_rel_diff_vs_first"] = max_rel_diff(base, r)
                pib = r["per_iteration_bytes"]
                print(f"{n:>9} {world:>5} {'ok':>8} {r['fit_s']:>8.1f} {r['speed_up']:>8.2f} "
                      f"{r['alpha']:>7.4f} {r['rules']:>5} {r['max_rel_diff_vs_first']:>12.1e} "
                      f"{_fmt(pib['prediction']):>12} {_fmt(pib['simulation']):>11} "
                      f"{r['stages_largest_payload']:>10}")
            else:
                print(f"{n:>9} {world:>5} {r['status']}")
            rows.append({k: None if isinstance(v, float) and not math.isfinite(v) else v
                         for k, v in r.items() if k not in ("state", "holdout")})
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {
        "started": started.isoformat(),
        "ended": dt.datetime.now(dt.timezone.utc).isoformat(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                    "python": sys.version.split()[0], "torch": _torch_version()},
        "recordings": args.recordings,
        "settings": settings,
        "rows": rows,
    }
    (args.out / "metrics.json").write_text(json.dumps(meta, indent=1, allow_nan=False,
                                                      default=str))
    return 0


def _torch_version() -> str:
    import torch

    return torch.__version__


def _fmt(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f}"


if __name__ == "__main__":
    sys.exit(main())
