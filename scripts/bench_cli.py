"""Wall time of the command line in a cold process: ``torchfuzzy --help`` and ``demo``.

Every run is a fresh ``python -m torchfuzzy …`` subprocess timed from outside, start-up and
imports included: what a user waits for. ``import torch`` alone is timed the same way, as the
floor any command that computes pays. The demo writes into a temporary directory.

    python scripts/bench_cli.py                       # 5 runs of --help and torch, 3 of the demo
    python scripts/bench_cli.py --demo-runs 1 --quick # the demo's smoke-test settings
    python scripts/bench_cli.py --baseline ../old     # also another checkout, run by run

With ``--baseline DIR`` (a checkout of another commit, e.g. ``git worktree add ../old main``)
every run of a command is timed twice in a row, once importing the package from DIR and once
from this tree, so that the machine's drift falls on both alike; the table gives both medians
and their ratio.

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


def wall_time(argv: list[str], package: Path | None = None) -> float:
    """Seconds from start to exit of ``python argv…`` (importing torchfuzzy from ``package``,
    a checkout, instead of the installed one); a failing command is an error."""
    env = None
    if package is not None:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(
            [str(package), *filter(None, [os.environ.get("PYTHONPATH")])])}
    started = time.perf_counter()
    # From a neutral folder: `python -m` puts the working directory first on sys.path, so a run
    # started in a checkout would import that checkout whatever PYTHONPATH says.
    done = subprocess.run([sys.executable, *argv], capture_output=True, text=True, check=False,
                          env=env, cwd=tempfile.gettempdir())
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
    p.add_argument("--baseline", type=Path, help="a checkout to time run by run beside this one")
    args = p.parse_args(argv)
    if args.baseline is not None and not (args.baseline / "torchfuzzy" / "__init__.py").is_file():
        p.error(f"--baseline {args.baseline} is not a checkout (no torchfuzzy/__init__.py there)")
    here = Path(__file__).resolve().parents[1]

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
        f"{platform.python_version()}; fresh subprocess per run, median (min … max)"
        + (f"; baseline {args.baseline.resolve()}" if args.baseline else ""),
        "",
    ]
    print("\n".join(lines), flush=True)
    results = {}
    with scratch:
        for name, (command, runs) in commands.items():
            if not runs:
                continue
            if args.baseline is None:
                times = [wall_time(command(i)) for i in range(runs)]
                results[name] = times
                row = _row(name, times)
            else:  # alternate, so that both see the same machine
                pairs = [(wall_time(command(2 * i), args.baseline),
                          wall_time(command(2 * i + 1), here)) for i in range(runs)]
                base, times = [b for b, _ in pairs], [t for _, t in pairs]
                results[name] = {"baseline": base, "this": times}
                ratio = statistics.median(times) / statistics.median(base)
                row = (f"{_row(name, times)}   baseline {_row('', base).strip()}   "
                       f"ratio {ratio:.2f}")
            print(row, flush=True)
            lines.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.txt").write_text("\n".join(lines) + "\n")
    (args.out / "results.json").write_text(json.dumps(results, indent=1) + "\n")
    print(f"\nwritten to {args.out / 'results.txt'}")
    return results


def _row(name: str, times: list[float]) -> str:
    return (f"{name:<24} {statistics.median(times):7.2f} s  ({min(times):.2f} … "
            f"{max(times):.2f}, {len(times)} runs)")


if __name__ == "__main__":
    main()
