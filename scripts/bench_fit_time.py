"""Fit time of the benchmark's cases against another checkout, run by run.

Every run is a fresh subprocess that imports torchfuzzy from one tree (this one, or the
``--baseline`` checkout), warms the method up on a short known system (``bench_accuracy.warm_up``)
and then times one fit of one case of ``scripts/bench_accuracy.py`` under its protocol (first
half trains; one torch thread). The baseline's run and this tree's run of a case follow each
other, round after round, so that the shared machine's drift falls on both alike; the table gives
both medians, their ratio, and whether the two trees returned the same model (test fit and α̂
equal to the last digit: a speed change that should not change results must show ``same``).

    python scripts/bench_fit_time.py --only 'academic_s*' --rounds 3
    python scripts/bench_fit_time.py --baseline ../old --only robot_arm 'hammerstein*'

With ``--baseline DIR`` (a checkout of another commit, e.g. ``git worktree add ../old main``).
Writes OUT/metrics.json (strict JSON: every run) and OUT/results.md (the printed table).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

import torchfuzzy  # in a --child run, from PYTHONPATH's tree (bench_accuracy's too)

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_accuracy as ba

HERE = Path(__file__).resolve()

FUZZY = tuple(m for m in ba.METHODS if m.startswith("fuzzy"))


def child(case_name: str, method: str, data: Path, quick: bool) -> dict[str, Any]:
    """One timed fit in this process (run under ``--child``): what the parent reads back."""
    torch.set_num_threads(ba.THREADS)
    grid = ba.QUICK if quick else ba.FULL
    case = next(c for c in ba.benchmark_cases(data, ba.SEEDS, grid["synthetic_n"])
                if c.name == case_name)
    ba.warm_up([method])
    out = ba.run_method(method, case, grid)
    return {"seconds": out.get("fit_seconds"), "fit": out.get("fit"), "alpha": out.get("alpha"),
            "rules": out.get("rules"), "status": out.get("status"),
            "data_sum": float(abs(case.y).sum()),
            "torchfuzzy": str(Path(torchfuzzy.__file__).resolve().parents[1])}


def timed_run(tree: Path, case: str, method: str, data: Path, quick: bool) -> dict[str, Any]:
    """A fresh process importing torchfuzzy from ``tree``; a failing run is an error."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(tree), *filter(None, [os.environ.get("PYTHONPATH")])]),
        "OPENBLAS_NUM_THREADS": "1"}
    # From a neutral folder, so that the working directory does not shadow PYTHONPATH.
    done = subprocess.run(
        [sys.executable, str(HERE), "--child", case, method, "--data", str(data.resolve()),
         *(["--quick"] if quick else [])],
        capture_output=True, text=True, check=False, env=env, cwd=tempfile.gettempdir())
    if done.returncode != 0:
        raise RuntimeError(f"{case} ({method}) from {tree} exited {done.returncode}:\n"
                           f"{done.stderr[-2000:]}")
    row = json.loads(done.stdout.strip().splitlines()[-1])
    if Path(row["torchfuzzy"]) != tree.resolve():
        raise RuntimeError(f"the run meant for {tree} imported torchfuzzy from {row['torchfuzzy']}")
    return row


def case_names(data: Path, patterns: list[str] | None, grid: dict[str, Any]) -> list[str]:
    found = ba.benchmark_cases(data, ba.SEEDS, grid["synthetic_n"])
    return [c.name for c in (ba.matching(found, patterns) if patterns else found)]


def summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    seconds = [r["seconds"] for r in runs]
    return {"median_seconds": statistics.median(seconds), "min_seconds": min(seconds),
            "max_seconds": max(seconds), "fit": runs[0]["fit"], "alpha": runs[0]["alpha"],
            "rules": runs[0]["rules"],
            "repeats_agree": all((r["fit"], r["alpha"]) == (runs[0]["fit"], runs[0]["alpha"])
                                 for r in runs)}


def markdown(rows: list[dict[str, Any]], baseline: bool) -> str:
    if not baseline:
        lines = ["| case | median s (min … max) | test fit % | α̂ |", "|---|---:|---:|---:|"]
        for r in rows:
            t = r["tree"]
            lines.append(f"| {r['case']} | {t['median_seconds']:.2f} ({t['min_seconds']:.2f} … "
                         f"{t['max_seconds']:.2f}) | {_num(t['fit'])} | {_num(t['alpha'], 3)} |")
        return "\n".join(lines)
    lines = ["| case | baseline median s | this tree median s | ratio | same model |",
             "|---|---:|---:|---:|---|"]
    for r in rows:
        b, t = r["baseline"], r["tree"]
        lines.append(f"| {r['case']} | {b['median_seconds']:.2f} | {t['median_seconds']:.2f} | "
                     f"{r['ratio']:.2f} | {'same' if r['same'] else 'differs'} |")
    ratios = [r["ratio"] for r in rows]
    lines.append(f"| median of the ratios | | | {statistics.median(ratios):.2f} | "
                 f"{sum(r['same'] for r in rows)}/{len(rows)} same |")
    return "\n".join(lines)


def _num(x: float | None, digits: int = 1) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--baseline", type=Path, help="a checkout to time run by run beside this one")
    p.add_argument("--only", nargs="+", metavar="NAME",
                   help="bench_accuracy cases, by name or glob (default: all)")
    p.add_argument("--method", choices=FUZZY, default="fuzzy")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--data", type=Path, default=ba.DEFAULT_DATA, help="folder of DaISy recordings")
    p.add_argument("--out", type=Path, default=Path("runs/bench_fit_time"))
    p.add_argument("--quick", action="store_true",
                   help="bench_accuracy's tiny grids, short records and iteration counts")
    p.add_argument("--child", nargs=2, metavar=("CASE", "METHOD"), help=argparse.SUPPRESS)
    argv = sys.argv[1:] if argv is None else list(argv)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(child(*args.child, args.data, args.quick)))
        return {}
    if args.rounds < 1:
        p.error(f"--rounds must be >= 1, got {args.rounds}")
    if args.baseline is not None and not (args.baseline / "torchfuzzy" / "__init__.py").is_file():
        p.error(f"--baseline {args.baseline} is not a checkout (no torchfuzzy/__init__.py there)")
    names = case_names(args.data, args.only, ba.QUICK if args.quick else ba.FULL)
    if not names:
        p.error(f"--only {' '.join(args.only or [])} matches no case")
    meta = ba.environment(argv, "scripts/bench_fit_time.py")
    meta["baseline"] = None if args.baseline is None else str(args.baseline.resolve())
    tree = HERE.parents[1]
    trees = {"tree": tree} if args.baseline is None else {"baseline": args.baseline,
                                                           "tree": tree}
    started = time.perf_counter()
    rows = []
    for name in names:
        runs: dict[str, list[dict[str, Any]]] = {k: [] for k in trees}
        for i in range(args.rounds):
            for key, path in trees.items():
                runs[key].append(timed_run(path, name, args.method, args.data, args.quick))
                print(f"{name:<32} {key:<8} {runs[key][-1]['seconds']:.2f} s "
                      f"(round {i + 1}/{args.rounds})", file=sys.stderr, flush=True)
        row: dict[str, Any] = {"case": name, "runs": runs,
                               **{k: summary(v) for k, v in runs.items()}}
        if args.baseline is not None:
            b, t = row["baseline"], row["tree"]
            if runs["baseline"][0]["data_sum"] != runs["tree"][0]["data_sum"]:
                raise RuntimeError(f"{name}: the two trees generated different data")
            row["ratio"] = t["median_seconds"] / b["median_seconds"]
            row["same"] = (b["fit"], b["alpha"]) == (t["fit"], t["alpha"])
        rows.append(row)
    meta["wall_seconds"] = time.perf_counter() - started
    document = ba._strict({"meta": meta, "method": args.method, "rounds": args.rounds,
                           "results": rows})
    table = markdown(rows, args.baseline is not None)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "metrics.json").write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")
    (args.out / "results.md").write_text(table + "\n")
    print(table)
    return document


if __name__ == "__main__":
    main()
