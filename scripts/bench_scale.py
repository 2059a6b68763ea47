"""How the default fit's time and memory grow with the recording length (issue 12).

For each length N a synthetic fractional Hammerstein recording (``fractional_hammerstein``:
tanh input nonlinearity, α = 0.5, step input, 1 % output noise, seed 1) is split in half; the
first half trains ``torchfuzzy.identify`` with the library defaults, the second is the test free
run, warmed up by the measured training data (SPEC §5.3). Each N runs in a fresh subprocess, so
its peak resident memory (``os.wait4``'s ``ru_maxrss``, this one child only) and its start-up are
its own; a run past ``--timeout`` is killed and reported as such.

    python scripts/bench_scale.py [--lengths 1e4 1e5] [--large] [--timeout 900]
                                  [--memory-limit 8] [--out DIR]

``--large`` adds N = 1e6; ``--memory-limit`` caps each run's address space (GiB, 0 for none).
Writes ``metrics.json`` (strict JSON) and ``results.txt`` under ``--out``, and prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import signal
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

TRUE_ALPHA = 0.5
DEFAULT_LENGTHS = (1e4, 1e5)
LARGE = 1e6
# Targets of issue 12 (this 2-core machine): seconds at 1e5 and 1e6, GiB at 1e6, and the ratio.
TARGETS = {"s_1e5": 60.0, "s_1e6": 600.0, "gib_1e6": 2.0, "ratio": 12.0}


def recording(n: int, seed: int = 1):
    """``(u, y)`` of length ``n``: the synthetic fractional system this benchmark fits."""
    from torchfuzzy import fractional_hammerstein

    u, y, _ = fractional_hammerstein(
        n, alpha=TRUE_ALPHA, nonlinearity="tanh", excitation="steps", noise=0.01, seed=seed
    )
    return u, y


def child(n: int, seed: int, out: Path) -> None:
    """One length, in this (fresh) process: generate, fit, free-run the test half, write JSON."""
    import torch

    torch.set_num_threads(1)
    from torchfuzzy import fit_percent, identify, rmse

    t = time.perf_counter()
    u, y = recording(n, seed)
    generate_s = time.perf_counter() - t
    h = n // 2
    t = time.perf_counter()
    model, history = identify(u[:h], y[:h], progress=False)
    fit_s = time.perf_counter() - t
    t = time.perf_counter()
    with torch.no_grad():
        y_sim = model.simulate(u[h:, None][None], y[:h, None][None], u[:h, None][None])[0, :, 0]
    test_s = time.perf_counter() - t
    best = (history.structure or {}).get("best") or {}
    result = {
        "n": n,
        "generate_s": generate_s,
        "fit_s": fit_s,
        "test_free_run_s": test_s,
        "alpha": float(model.alpha.detach()),
        "rules": int(model.n_rules),
        "structure": {k: best.get(k) for k in ("na", "nb", "nk")},
        "test_fit_percent": float(fit_percent(y[h:], y_sim)),
        "test_rmse": float(rmse(y[h:], y_sim)),
        "stop_reasons": dict(history.stop_reasons),
    }
    out.write_text(json.dumps(result, allow_nan=True))


def run_one(n: int, seed: int, timeout: float, memory_gib: float | None = None) -> dict:
    """Run :func:`child` for ``n`` in a subprocess; adds its wall time, peak RSS and status.

    ``memory_gib`` caps the child's address space (``RLIMIT_AS``), so that a run that needs far
    more than the target fails on its own instead of pushing a shared machine into swap.
    """

    def limit() -> None:
        if memory_gib is not None:
            cap = int(memory_gib * 2**30)
            resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        cmd = [sys.executable, __file__, "--child", str(n), "--seed", str(seed), "--json", str(out)]
        t = time.perf_counter()
        err = open(Path(tmp) / "stderr.txt", "w+")
        proc = subprocess.Popen(cmd, start_new_session=True, preexec_fn=limit, stderr=err)
        status = "ok"
        while True:
            pid, code, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t > timeout:
                os.killpg(proc.pid, signal.SIGKILL)
                pid, code, usage = os.wait4(proc.pid, 0)
                status = f"killed after {timeout:g} s"
                break
            time.sleep(0.2)
        proc.returncode = code  # reaped here: keep Popen from waiting again
        wall = time.perf_counter() - t
        row = json.loads(out.read_text()) if out.is_file() else {"n": n}
        if status == "ok" and code != 0:
            err.seek(0)
            last = [line for line in err.read().splitlines() if line.strip()][-1:]
            code = os.waitstatus_to_exitcode(code)
            status = f"failed (exit {code}): {last[0] if last else 'no message'}"
        err.close()
    row.update(
        {
            "status": status,
            "process_s": wall,
            # Linux reports ru_maxrss in KiB.
            "peak_rss_mib": usage.ru_maxrss / 1024.0,
        }
    )
    return row


def _cell(row: dict, key: str, fmt: str) -> str:
    value = row.get(key)
    return "-" if value is None else format(value, fmt)


def table(rows: list[dict]) -> str:
    head = (
        f"{'N':>9} {'status':>8} {'fit s':>8} {'process s':>10} {'peak RSS MiB':>13} "
        f"{'alpha':>7} {'rules':>5} {'test fit %':>10}  structure"
    )
    lines = [head]
    for r in rows:
        s = r.get("structure") or {}
        lines.append(
            f"{r['n']:>9} {r['status'].split()[0]:>8} "
            f"{_cell(r, 'fit_s', '.1f'):>8} {_cell(r, 'process_s', '.1f'):>10} "
            f"{_cell(r, 'peak_rss_mib', '.0f'):>13} {_cell(r, 'alpha', '.3f'):>7} "
            f"{_cell(r, 'rules', 'd'):>5} {_cell(r, 'test_fit_percent', '.1f'):>10}  "
            + (f"na={s.get('na')} nb={s.get('nb')} nk={s.get('nk')}" if s else r["status"])
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lengths", type=float, nargs="+", default=list(DEFAULT_LENGTHS))
    parser.add_argument("--large", action="store_true", help=f"also N = {LARGE:g}")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per length")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--memory-limit", type=float, default=8.0, help="GiB of address space per run (0: none)"
    )
    parser.add_argument("--out", type=Path, default=Path("runs/bench_scale"))
    parser.add_argument("--child", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--json", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child is not None:
        child(args.child, args.seed, args.json)
        return {}
    from torchfuzzy._io import write_json_atomic

    lengths = sorted({int(n) for n in args.lengths} | ({int(LARGE)} if args.large else set()))
    started = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    rows = []
    for n in lengths:
        rows.append(run_one(n, args.seed, args.timeout, args.memory_limit or None))
        print(table(rows[-1:]).splitlines()[-1], flush=True)
    by_n = {r["n"]: r for r in rows if r["status"] == "ok"}
    ratio = None
    if 10**5 in by_n and 10**6 in by_n:
        ratio = by_n[10**6]["fit_s"] / by_n[10**5]["fit_s"]
    doc = {
        "started": started,
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}, one torch thread per run",
        "system": f"fractional_hammerstein(tanh, steps, alpha={TRUE_ALPHA}, noise=0.01)",
        "timeout_s": args.timeout,
        "memory_limit_gib": args.memory_limit or None,
        "targets": TARGETS,
        "time_ratio_1e6_1e5": ratio,
        "runs": rows,
    }
    text = table(rows)
    if ratio is not None:
        text += f"\nfit time 1e6 / 1e5: {ratio:.2f}"
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.out / "metrics.json", doc)
    (args.out / "results.txt").write_text(f"started {started}\n{text}\n")
    return doc


if __name__ == "__main__":
    main()
