"""What a test fit target asks of a recording: the linear ceiling and the excitation of each half.

Not a method, and never a way to choose one: for each recording of the DaISy folder (SPEC §5.3's
split: the first half trains, the second tests), every ARX structure of a grid far wider than the
benchmark's (na 1..15, one nb 1..15 and one delay nk 0..3 for every input, with and without a
constant) is fitted by least squares on the training half and free-run over the test half from
the measured past, and the structure with the best **test** fit is reported: the fit that no
choice of linear ARX orders, however made, can exceed on that test part. Beside it, the
benchmark's ARX peer (orders chosen on the held-out tail of the training half, as
``bench_accuracy.py`` runs it) shows what an honest choice gets.

Per input, the excitation of the two halves: the range, the number of distinct levels (to 1e-3
of the input's range) and the share of the signal's power above ``HIGH_FREQUENCY`` cycles per
sample. A test half that excites what the training half never did (pH's base flow: three levels
in training, broadband in the test) is beyond any criterion computed on the training half.

    python scripts/arx_ceiling.py [--data DIR] [--only NAME ...] [--max-order 15]
                                  [--out runs/arx_ceiling]

Writes OUT/metrics.json (strict JSON) and OUT/results.md (the table printed on stdout).
"""

from __future__ import annotations

import os

if __name__ == "__main__":  # one BLAS thread, as bench_accuracy (before numpy is imported)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import itertools
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_accuracy as ba

MAX_DELAY = 3
# Spectral share above this frequency (cycles per sample; 0.5 is Nyquist).
HIGH_FREQUENCY = 0.1


def ceiling(case: ba.Case, max_order: int) -> dict[str, Any]:
    """The best test fit over the grid, its structure, and how many structures diverged."""
    n_train = ba.split_half(len(case.y))
    best: dict[str, Any] = {"fit": -math.inf}
    tried = n_div = 0
    orders = range(1, max_order + 1)
    for constant, nk, na, nb in itertools.product((False, True), range(MAX_DELAY + 1), orders,
                                                  orders):
        if max(na, nk + nb - 1) >= n_train // 2:
            continue
        tried += 1
        cand = {"na": na, "nb": nb, "nk": nk, "constant": constant}
        y_hat = ba.arx_fit(case.u[:n_train], case.y[:n_train], cand)(
            case.u[:n_train], case.y[:n_train], case.u[n_train:])
        if ba.diverged(y_hat, case.y[:n_train]):
            n_div += 1
            continue
        fit, rmse = ba.scores(case.y[n_train:], y_hat)
        if fit > best["fit"]:
            best = {"fit": fit, "rmse": rmse, **cand}
    if tried == n_div:
        raise RuntimeError(f"{case.name}: every ARX structure of the grid diverged on the test")
    return {**best, "structures": tried, "diverged": n_div}


def excitation(x: np.ndarray) -> dict[str, Any]:
    """Range, distinct levels and high-frequency power share of one input on one half."""
    lo, hi = float(np.min(x)), float(np.max(x))
    step = 1e-3 * (hi - lo) if hi > lo else 1.0
    power = np.abs(np.fft.rfft(x - np.mean(x))) ** 2
    freq = np.fft.rfftfreq(len(x))
    total = float(power.sum())
    share = float(power[freq > HIGH_FREQUENCY].sum()) / total if total > 0 else 0.0
    return {"min": lo, "max": hi, "levels": int(np.unique(np.round((x - lo) / step)).size),
            "high_frequency_share": share}


def honest_arx(case: ba.Case) -> dict[str, Any]:
    """The benchmark's ARX peer on this case (held-out choice), for comparison."""
    out = ba.run_method("arx", case, ba.FULL)
    return {k: out[k] for k in ("fit", "choice", "status", "diverged") if k in out}


def run(args: argparse.Namespace, argv: list[str]) -> dict[str, Any]:
    cases = ba.selected_recordings(args.data, args.only, "this study")
    meta = ba.environment(argv, "scripts/arx_ceiling.py")
    meta["grid"] = {"na": [1, args.max_order], "nb": [1, args.max_order], "nk": [0, MAX_DELAY],
                    "constant": [False, True]}
    t_start = time.perf_counter()
    results = []
    for case in cases:
        n_train = ba.split_half(len(case.y))
        row = {"case": case.name, "ceiling": ceiling(case, args.max_order),
               "arx_peer": honest_arx(case),
               "excitation": [{"train": excitation(case.u[:n_train, j]),
                               "test": excitation(case.u[n_train:, j])}
                              for j in range(case.u.shape[1])]}
        print(f"{case.name:<18} ceiling {row['ceiling']['fit']:.2f} %", file=sys.stderr,
              flush=True)
        results.append(row)
    meta["wall_seconds"] = time.perf_counter() - t_start
    document = ba._strict({"meta": meta, "results": results})
    table = markdown(results)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "metrics.json").write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")
    (args.out / "results.md").write_text(table + "\n")
    print(table)
    return document


def markdown(results: list[dict[str, Any]]) -> str:
    lines = ["| recording | ARX ceiling (test-chosen) | its structure | ARX peer (held-out) "
             "| input: levels train / test | HF share train / test |",
             "|---|---:|---|---:|---|---|"]
    for row in results:
        c, peer = row["ceiling"], row["arx_peer"]
        structure = f"na {c['na']}, nb {c['nb']}, nk {c['nk']}" + (", const" if c["constant"]
                                                                   else "")
        shown = "diverged" if peer.get("fit") is None else f"{peer['fit']:.1f}"
        levels = "; ".join(f"u{j + 1} {e['train']['levels']} / {e['test']['levels']}"
                           for j, e in enumerate(row["excitation"]))
        share = "; ".join(f"u{j + 1} {e['train']['high_frequency_share']:.2f} / "
                          f"{e['test']['high_frequency_share']:.2f}"
                          for j, e in enumerate(row["excitation"]))
        lines.append(f"| {row['case']} | {c['fit']:.2f} | {structure} | {shown} | {levels} "
                     f"| {share} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = ba.recordings_parser(__doc__, "runs/arx_ceiling")
    parser.add_argument("--max-order", type=int, default=15,
                        help="largest na and nb of the grid (default 15)")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    if args.max_order < 1:
        parser.error(f"--max-order must be >= 1, got {args.max_order}")
    return run(args, argv)


if __name__ == "__main__":
    main()
