"""Time of the structure search alone, three ways run by run on the same data: the default
(the α grid scored in one batch per candidate, its least squares from one QR factor per α),
the grid scored α by α from the same factors (before the batch), and each candidate building
and solving its own (what short recordings took before the factor).

The search is ``identify``'s whole structure phase (``pipeline._structure_and_offset``: the
search without and with a constant term, and with ``--features`` each input basis too) on the
first half of every DaISy recording, with the default settings. The ways alternate, one
after the other, ``--repeats`` times, so that the machine's drift falls on all alike; the
table gives each one's median, each one's ratio to the default, and checks that all chose the
same structure and α, and scored it the same, to 1e-9.

    python scripts/bench_structure.py [--repeats 5] [--features] [--data DIR] [--out DIR]

Writes OUT/results.txt (the printed table) and OUT/results.json (every run's time).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import platform
import statistics
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import torch

import torchfuzzy
from torchfuzzy.identification import pipeline, structure
from torchfuzzy.identification.settings import Settings

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_accuracy import DEFAULT_DATA, recording_cases, split_half


@contextlib.contextmanager
def own_least_squares():
    """Every candidate builds its φ and solves its own least squares (no QR factor, and so no
    batch over the grid)."""
    factor = structure.LinearFreeRun._factor
    structure.LinearFreeRun._factor = lambda self, na, lags: None
    try:
        yield
    finally:
        structure.LinearFreeRun._factor = factor


@contextlib.contextmanager
def alpha_by_alpha():
    """The grid scored α by α, each run from its own factor (no batch)."""
    batched = structure._GridRuns.rmse
    structure._GridRuns.rmse = lambda self, na, nb, nk: None
    try:
        yield
    finally:
        structure._GridRuns.rmse = batched


WAYS = {"batched": contextlib.nullcontext, "per_alpha": alpha_by_alpha, "own": own_least_squares}


def search(u: torch.Tensor, y: torch.Tensor, features: bool) -> tuple[float, tuple]:
    """Seconds of one structure phase and what it chose."""
    s = Settings(input_features="auto" if features else "none")
    t0 = time.perf_counter()
    _, _, st, _, _ = pipeline._structure_and_offset(s, u, y, None, None, None)
    seconds = time.perf_counter() - t0
    return seconds, (st.na, st.nb, st.nk, st.alpha0, st.features, st.bias,
                     st.report["best"]["rmse"])


def same(a: tuple, b: tuple) -> bool:
    return a[:3] == b[:3] and a[4:6] == b[4:6] and math.isclose(a[3], b[3], rel_tol=1e-9) and (
        math.isclose(a[6], b[6], rel_tol=1e-9))


def _cell(times: list[float]) -> str:
    return f"{statistics.median(times):.2f} s ({min(times):.2f} … {max(times):.2f})"


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--features", action="store_true", help="input_features='auto' (4 searches)")
    p.add_argument("--data", type=Path, default=DEFAULT_DATA)
    p.add_argument("--out", type=Path, default=Path("runs/bench_structure"))
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    if not args.data.is_dir():
        p.error(f"no recordings: {args.data} is not a folder")
    torch.set_num_threads(1)
    results: dict = {}
    lines = [f"structure search, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, torchfuzzy "
             f"{torchfuzzy.__version__}, torch {torch.__version__}, {platform.machine()}, "
             f"1 thread; input_features={'auto' if args.features else 'none'}; median of "
             f"{args.repeats} (min … max); ratios: the way's median over the batch's", "",
             f"{'recording':<18} {'batched grid':>22} {'α by α':>22} {'ratio':>6} "
             f"{'own solves':>22} {'ratio':>6}  same"]
    for case in recording_cases(args.data):
        n = split_half(len(case.y))
        u = torch.from_numpy(case.u[:n])[None]
        y = torch.from_numpy(case.y[:n])[None, :, None]
        times: dict[str, list[float]] = {way: [] for way in WAYS}
        chosen: dict[str, tuple] = {}
        search(u, y, args.features)  # warm-up: first calls pay one-off costs
        for _ in range(args.repeats):
            for way, context in WAYS.items():
                with context():
                    seconds, chosen[way] = search(u, y, args.features)
                times[way].append(seconds)
        med = {k: statistics.median(v) for k, v in times.items()}
        ratio = {k: med[k] / med["batched"] for k in WAYS}
        agree = all(same(chosen["batched"], chosen[way]) for way in WAYS)
        results[case.name] = {**times, "median": med, "ratio": ratio, "same_choice": agree,
                              "choice": list(map(str, chosen["batched"]))}
        lines.append(f"{case.name:<18} {_cell(times['batched']):>22} "
                     f"{_cell(times['per_alpha']):>22} {ratio['per_alpha']:>6.2f} "
                     f"{_cell(times['own']):>22} {ratio['own']:>6.2f}  {'yes' if agree else 'NO'}")
    table = "\n".join(lines)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.txt").write_text(table + "\n")
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    return results


if __name__ == "__main__":
    main()
