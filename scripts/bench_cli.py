"""Wall time of the command line in a cold process: ``torchfuzzy --help`` and ``demo``.

Every run is a fresh ``python -m torchfuzzy …`` subprocess timed from outside, start-up and
imports included: what a user waits for. ``import torch`` alone is timed the same way, as the
floor any command that computes pays. The demo writes into a temporary directory.

    python scripts/bench_cli.py                       # 5 runs of --help and torch, 3 of the demo
    python scripts/bench_cli.py --demo-runs 1 --quick # the demo's smoke-test settings

Writes runs/bench_cli/results.txt (the printed table) and results.json (every run's time).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path


def wall_time(argv: list[str]) -> float:
    """Seconds from start to exit of ``python argv…``; a failing command is an error."""
    started = time.perf_counter()
    done = subprocess.run([sys.executable, *argv], capture_output=True, text=True, check=False)
    elapsed = time.perf_counter() - started
    if done.returncode != 0:
        raise RuntimeError(f"python {' '.join(argv)} exited {done.returncode}:\n{done.stderr}")
    return elapsed


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--help-runs", type=int, default=5, help="runs of --help and of import torch")
    p.add_argument("--demo-runs", type=int, default=3, help="runs of the demo (0: skip it)")
    p.add_argument("--quick", action="store_true", help="time 'demo --quick'")
    p.add_argument("--out", type=Path, default=Path("runs/bench_cli"))
    args = p.parse_args(argv)

    scratch = tempfile.TemporaryDirectory()
    quick = ["--quick"] if args.quick else []
    # Each command as a function of the run's number: every demo writes a new directory.
    commands = {
        "torchfuzzy --help": (lambda i: ["-m", "torchfuzzy", "--help"], args.help_runs),
        "import torch": (lambda i: ["-c", "import torch"], args.help_runs),
        " ".join(["torchfuzzy demo", *quick]): (
            lambda i: ["-m", "torchfuzzy", "demo", "--out", f"{scratch.name}/{i}", *quick],
            args.demo_runs,
        ),
    }
    lines = [
        f"command-line wall time, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC",
        f"machine: {platform.machine()}, {os.cpu_count()} cores, Python "
        f"{platform.python_version()}; fresh subprocess per run, median (min … max)",
        "",
    ]
    print("\n".join(lines), flush=True)
    results = {}
    with scratch:
        for name, (command, runs) in commands.items():
            if not runs:
                continue
            times = [wall_time(command(i)) for i in range(runs)]
            results[name] = times
            row = (f"{name:<24} {statistics.median(times):7.2f} s  ({min(times):.2f} … "
                   f"{max(times):.2f}, {runs} runs)")
            print(row, flush=True)
            lines.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.txt").write_text("\n".join(lines) + "\n")
    (args.out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    print(f"\nwritten to {args.out / 'results.txt'}")
    return results


if __name__ == "__main__":
    main()
