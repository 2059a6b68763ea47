"""End-to-end time of the paper's two examples (fit, baselines, metrics, figures, files).

Runs each example ``--repeats`` times in this process after one warm-up run (which pays torch's
one-off start-up costs, e.g. registering forward-mode decompositions) and prints the medians of
the whole ``run_experiment`` call and of the fuzzy model's fit alone.

    python scripts/bench_identification.py [--repeats 3] [--data PATH] [--out DIR]
    python scripts/bench_identification.py --compare-loop   # also with the free run's loop

``--compare-loop`` times each example a second time with the free run on the traceable
autograd-recorded loop instead of the recursion kernel, and prints the ratio.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import torch

from torchfuzzy import load_daisy
from torchfuzzy import simulate as sim
from torchfuzzy.experiment import run_academic, run_experiment

DEFAULT_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "daisy" / (
    "robot_arm.txt")


def _time(fn, repeats: int) -> tuple[float, float, dict]:
    fn()  # warm-up
    totals, fits, result = [], [], {}
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        totals.append(time.perf_counter() - t0)
        fits.append(result["fit_seconds"])
    return statistics.median(totals), statistics.median(fits), result


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_identification"))
    parser.add_argument("--compare-loop", action="store_true",
                        help="also time the fits with the free run's autograd-recorded loop")
    args = parser.parse_args(argv)
    lines = [f"machine: {platform.machine()}, {torch.get_num_threads()} torch threads, "
             f"torch {torch.__version__}, Python {platform.python_version()}; medians of "
             f"{args.repeats} after one warm-up run",
             f"{'example':<28} {'end to end s':>13} {'fit s':>8} {'alpha':>7} {'rules':>5}"]
    with tempfile.TemporaryDirectory() as tmp:
        cases = [("academic (paper φ)", lambda: run_academic(Path(tmp) / "ac", progress=False))]
        if args.data.is_file():
            u, y = load_daisy(args.data)
            cases.append(("robot arm (na=3, nb=5)", lambda: run_experiment(
                u, y, Path(tmp) / "ra", name="robot_arm",
                settings={"na": 3, "nb": 5, "progress": False})))
        for label, fn in cases:
            total, fit, result = _time(fn, args.repeats)
            lines.append(f"{label:<28} {total:>13.2f} {fit:>8.2f} {result['alpha']:>7.4f} "
                         f"{result['n_rules']:>5}")
            if args.compare_loop:
                sim._RECURSION = False
                try:
                    total_l, fit_l, result_l = _time(fn, args.repeats)
                finally:
                    sim._RECURSION = True
                lines.append(f"{'  with the loop':<28} {total_l:>13.2f} {fit_l:>8.2f} "
                             f"{result_l['alpha']:>7.4f} {result_l['n_rules']:>5}   "
                             f"fit loop/kernel {fit_l / fit:.2f}")
    if not args.data.is_file():
        lines.append(f"(robot arm skipped: no data at {args.data})")
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.txt").write_text(text + "\n")
    return text


if __name__ == "__main__":
    main()
